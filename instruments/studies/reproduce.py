"""Seed 2 reproduced: Table 2 from Table 1, then the simulated intake air path.

The cycle's steady points are reached with the engine speed free (dynamometer in absorption
mode, :meth:`IntakeAirPath.free_speed`), as on an engine whose speed follows its torque;
system probing holds speed with the dynamometer, as in the paper.

The diagnostic model relates the sensor voltages, as the paper's eq. 16 does (V_MAF against
V_TPS and V_RPM, raw, neither centred nor scaled): ``signals="voltage"``. E = S(H − F) is not
invariant to an offset of an input or to a nonlinear output transfer, so the convention is part
of the reproduction. The plotted online chain uses ``signals="engineering"`` (throttle angle
and speed centred on the envelope, flow in g/s), the one in which the partially adapted RLS
coefficients give a steady E; the paper's convention is run over every seed too, and every
case reports the batch-fit isolation (an exact adaptation) under each convention
(:data:`CONVENTIONS`).

:func:`intake_study` runs the whole chain on :mod:`studies.intake`:
system probing (PSDs, identified structure), five healthy calibrations (H, τ), and online
adaptation under a 10 % MAF bias, a leak after the throttle and a leak before it
(E, ‖E‖, projections, isolation, δ over time), for the main seed and again for each of
``seeds``. :func:`instruments.studies.reproduce_report.write_study_outputs` writes the PNGs
and a JSON + Markdown summary. No plant import: the engine cases take a steady map (see
:mod:`supervisor.coefficients.engine`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bus.errors import UserError
from instruments.studies.intake import IntakeAirPath
from instruments.studies.intake_parts import IntakeFaults, IntakeParams, Sensors, SteadyState
from instruments.studies.paper import EQ17, LEAK_AFTER, LEAK_BEFORE
from supervisor.coefficients.diagnosis import (
    BIAS,
    error_vector,
    isolate,
    projections,
    structure_directions,
    unit,
)
from supervisor.coefficients.model import Powers, Structure, fit_least_squares
from supervisor.coefficients.monitor import (
    Calibration,
    CoefficientMonitor,
    MonitorConfig,
    calibrate,
)
from supervisor.coefficients.probing import ProbingConfig, ProbingResult, probe
from supervisor.coefficients.rls import AdapterConfig

Progress = Callable[[str], None]
INPUTS = ("tps", "rpm")
#: Signal conventions of the diagnostic model: inputs (offsets and scales applied to the
#: throttle angle in rad and the speed in krpm) and output (V_MAF or the flow in g/s).
#: ``voltage`` is the paper's (eq. 16) with :class:`Sensors` (0.9 V at the closed throttle);
#: ``voltage_tps_0.5V`` and ``voltage_tps_0V`` the same with a throttle signal offset of 0.5 V
#: and none (a signal proportional to the plate angle from closed); ``engineering`` centred
#: angle and speed with the flow in g/s; ``flow_raw`` raw angle and speed with the flow.
CONVENTIONS = ("voltage", "voltage_tps_0.5V", "voltage_tps_0V", "engineering", "flow_raw")


def _default_cases(signals: str) -> dict[str, IntakeFaults]:
    """The faults of the study. The 10 % bias is on the modelled output: the MAF voltage
    (as in the paper) or, with ``engineering`` signals, the flow reading."""
    bias = (
        IntakeFaults(maf_voltage_bias=0.10) if signals == "voltage" else IntakeFaults(maf_bias=0.10)
    )
    return {
        "maf_bias_10pct": bias,
        "leak_after_0.5in": IntakeFaults(leak_after_m2=1.27e-4),
        "leak_after_0.375in": IntakeFaults(leak_after_m2=7.1e-5),
        "leak_before_0.75in": IntakeFaults(leak_before_m2=2.85e-4),
        "leak_before_0.5in": IntakeFaults(leak_before_m2=1.27e-4),
    }


@dataclass(frozen=True)
class IntakeStudy:
    """Settings of the intake reproduction (defaults used by ``--reproduce``).

    - ``tps_rad``, ``rpm_krpm``: envelope of steady points (part load, mostly subsonic
      throttle: P_m/P_atm about 0.5–0.99).
    - ``probe_*``: operating point and sinusoid amplitudes of the probing (paper: throttle at
      10 rad/s, speed at 6 rad/s).
    - ``maf_noise_g_s``: MAF noise per sample (as flow, seen through the sensor's transfer
      function); ``samples_per_point``: ensemble average size.
    - ``calibrations``, ``calibration_points``: five runs of 106 points, as in the paper.
    - ``kappa``, ``min_tau``: τ = max(κ‖σ‖₂, min_tau) (paper: ‖σ‖ = 0.06 rounded to 0.1).
    - ``points_per_case``: steady points visited after each fault.
    - ``faults``: the cases; ``None``: a 10 % MAF bias, leaks after the throttle of a
      half-inch and a 3/8-inch hole, leaks before it of a 3/4-inch and a half-inch hole.
    - ``seed``: the run whose history is plotted; ``seeds``: every seed run (online
      adaptation and batch fits) for the table over seeds.
    - ``speed_mode``: ``absorption`` (default): a cycle point is a throttle angle and a
      dynamometer load setting (the one that holds the healthy engine at the point's speed),
      so a fault that changes the torque changes the speed; ``held``: the dynamometer holds
      the point's speed whatever the fault.
    - ``signals``: the convention of the online chain that is plotted: ``engineering``
      (default: angle and speed centred on ``probe_offsets``, flow in g/s; a well-conditioned
      basis, in which the RLS's partial adaptation does not throw E about) or ``voltage``
      (the paper's eq. 16: V_MAF against V_TPS, V_RPM of :class:`Sensors`, raw).
      ``seed_signals``: further conventions whose online chain is run over ``seeds`` too
      (default the paper's ``voltage``).
    - ``model``: ``eq17`` (default: the paper's structure, so that E and the directions
      compare with Table 2 entry by entry) or ``probed`` (the structure probing identifies).
    """

    tps_rad: tuple[float, float] = (0.30, 0.80)
    rpm_krpm: tuple[float, float] = (1.5, 3.5)
    probe_offsets: tuple[float, float] = (0.55, 2.5)
    probe_amplitudes: tuple[float, float] = (0.10, 0.40)
    probe_duration_s: float = 20 * np.pi
    maf_noise_g_s: float = 0.3
    samples_per_point: int = 100
    calibrations: int = 5
    calibration_points: int = 106
    kappa: float = 1.0
    min_tau: float = 0.1
    points_per_case: int = 300
    faults: dict[str, IntakeFaults] | None = None
    seed: int = 2
    seeds: tuple[int, ...] = (2, 3, 4, 5, 6)
    speed_mode: str = "absorption"
    signals: str = "engineering"
    seed_signals: tuple[str, ...] = ("voltage",)
    model: str = "eq17"

    def __post_init__(self) -> None:
        if self.speed_mode not in ("absorption", "held"):
            raise UserError(f"speed_mode must be 'absorption' or 'held', got {self.speed_mode!r}")
        for sig in (self.signals, *self.seed_signals):
            if sig not in ("voltage", "engineering"):
                raise UserError(f"signals must be 'voltage' or 'engineering', got {sig!r}")
        if self.model not in ("eq17", "probed"):
            raise UserError(f"model must be 'eq17' or 'probed', got {self.model!r}")

    def cases(self) -> dict[str, IntakeFaults]:
        return dict(self.faults) if self.faults is not None else _default_cases(self.signals)


def monitor_config() -> MonitorConfig:
    """Adapt when the model is off by more than 1 %; the prior weighs as two calibrations
    (212 steady points): lighter, and the first pass over the cycle throws a healthy model's
    coefficients about (‖E‖ up to 0.4 at 30 points); heavier, and a fault is followed slowly.
    """
    return MonitorConfig(
        adapter=AdapterConfig(tolerance=0.01, prior_points=212.0, min_move=0.02),
        tolerance_factor=0.0,
        delta_window=100,
    )


def paper_style_directions(structure: Structure) -> dict[str, NDArray[np.float64]]:
    """Eqs. 25–27 generalised: bias = all ones; the throttle path (leak before the throttle)
    marks the constant and the TPS-only terms; the speed path (leak after) every term with
    RPM. That is the pattern of the paper's Dir2/Dir3 for eq. 17."""
    before = [1.0 if p[1] == 0 else 0.0 for p in structure.regressors]
    after = [1.0 if p[1] > 0 else 0.0 for p in structure.regressors]
    return {BIAS: unit(np.ones(len(structure))), LEAK_BEFORE: unit(before), LEAK_AFTER: unit(after)}


def convention_structure(
    study: IntakeStudy, regressors: tuple[Powers, ...], convention: str
) -> Structure:
    """The model's inputs under a signal convention (see :data:`CONVENTIONS`).

    ``voltage``: ``z = (u - offset) / scale`` is the sensor voltage itself, V_TPS =
    V_closed + k α and V_RPM = k_N N (eq. 16, raw). ``engineering``: centred on the probing
    point, the throttle scaled by its probing swing. ``flow_raw``: angle and speed raw.
    """
    tps_closed = {"voltage": Sensors().tps_closed_v, "voltage_tps_0.5V": 0.5, "voltage_tps_0V": 0.0}
    if convention in tps_closed:
        s = Sensors()
        k = s.tps_gain_v_per_rad(IntakeParams().alpha0_rad)
        return Structure(
            INPUTS,
            regressors,
            (1.0 / k, 1.0 / s.rpm_v_per_krpm),
            (-tps_closed[convention] / k, 0.0),
        )
    if convention == "engineering":
        return Structure(
            INPUTS, regressors, (study.probe_amplitudes[0] * 2.5, 1.0), study.probe_offsets
        )
    if convention == "flow_raw":
        return Structure(INPUTS, regressors)
    raise UserError(f"unknown signal convention {convention!r} (known: {CONVENTIONS})")


def convention_output(st: SteadyState, convention: str) -> NDArray[np.float64]:
    """The modelled output: V_MAF, or the flow reading in g/s."""
    return st.reading_g_s if convention in ("engineering", "flow_raw") else st.reading_v


def cycle_points(study: IntakeStudy) -> NDArray[np.float64]:
    """The fixed set of steady (throttle, speed) points of the drive cycle.

    Like the paper's 106 FTP speed/load points: calibrations run over all of them, and online
    operation dwells at points of the same cycle, so the healthy model's approximation error
    is the same pattern at calibration and in use.
    """
    rng = np.random.default_rng([study.seed, 106])
    lo = np.array([study.tps_rad[0], study.rpm_krpm[0]])
    hi = np.array([study.tps_rad[1], study.rpm_krpm[1]])
    return lo + (hi - lo) * rng.random((study.calibration_points, 2))


def probe_intake(study: IntakeStudy) -> ProbingResult:
    """System probing of the output the model relates: V_MAF (``voltage``) or the flow.

    The lines a regressor puts in the PSD do not depend on an affine map of the inputs, so
    the inputs are excited in rad and krpm; the output is the sensor's, through its
    transfer function, whose square root adds harmonics of its own.
    """
    noise = study.maf_noise_g_s
    sim = IntakeAirPath().simulate
    if study.signals == "voltage":
        sensors = Sensors()
        mean_flow = float(IntakeAirPath().steady_maf_g_s([study.probe_offsets])[0])
        # Flow noise through the transfer function's slope at the probing point.
        noise *= float(sensors.maf_volts(mean_flow + 0.5) - sensors.maf_volts(mean_flow - 0.5))

        def simulate(t: NDArray[np.float64], u: NDArray[np.float64]) -> NDArray[np.float64]:
            return sensors.maf_volts(sim(t, u))
    else:
        simulate = sim
    cfg = ProbingConfig(
        offsets=study.probe_offsets,
        amplitudes=study.probe_amplitudes,
        omegas_rad_s=(10.0, 6.0),
        duration_s=study.probe_duration_s,
        settle_s=3.0,
        fs_hz=50.0,
        noise_sd=noise,
        snr_db=15.0,
        range_db=30.0,
        seed=study.seed,
    )
    scales = (study.probe_amplitudes[0] * 2.5, 1.0)
    return probe(simulate, INPUTS, cfg, scales, study.probe_offsets)


def cycle_steady(study: IntakeStudy, faults: IntakeFaults) -> SteadyState:
    """Steady states of an air path with ``faults`` at the cycle's points.

    A cycle point is a throttle angle and a dynamometer load setting, the setting that holds
    the *healthy* engine at the point's speed (``absorption`` mode: a fault moves the speed),
    or the point's speed itself (``held`` mode: the dynamometer holds speed).
    """
    u = cycle_points(study)
    if study.speed_mode == "held":
        return IntakeAirPath(faults=faults).held_speed(u)
    settings = IntakeAirPath().load_setting_nm(u)
    return IntakeAirPath(faults=faults).free_speed(u[:, 0], settings)


def _measured(st: SteadyState) -> NDArray[np.float64]:
    return np.column_stack([st.tps_rad, st.rpm_krpm])


def _noisy_output(
    study: IntakeStudy, st: SteadyState, idx: NDArray[np.int_], rng: np.random.Generator
) -> NDArray[np.float64]:
    """Ensemble-averaged measurements at points ``idx``: flow noise, then the transfer."""
    sd = study.maf_noise_g_s / np.sqrt(study.samples_per_point)
    q = st.reading_g_s[idx] + rng.normal(0.0, sd, len(idx))
    return Sensors().maf_volts(q) if study.signals == "voltage" else q


def calibrate_intake(
    study: IntakeStudy,
    structure: Structure,
    rng: np.random.Generator,
    healthy: SteadyState | None = None,
) -> Calibration:
    """Five healthy calibrations over the cycle's points (eq. 10)."""
    st = healthy if healthy is not None else cycle_steady(study, IntakeFaults())
    u = _measured(st)
    idx = np.arange(len(u))
    runs = [(u, _noisy_output(study, st, idx, rng)) for _ in range(study.calibrations)]
    return calibrate("maf", structure, runs, study.kappa, study.min_tau)


def batch_calls(
    study: IntakeStudy, regressors: tuple[Powers, ...], healthy: SteadyState, faulty: SteadyState
) -> dict[str, dict[str, Any]]:
    """What an exact adaptation would give under each signal convention: E of the batch
    fit of the noise-free faulty map against that of the healthy map, its projections on
    the paper-style directions, and the largest."""
    out: dict[str, dict[str, Any]] = {}
    for conv in CONVENTIONS:
        s = convention_structure(study, regressors, conv)
        h = fit_least_squares(s, _measured(healthy), convention_output(healthy, conv)).vector
        f = fit_least_squares(s, _measured(faulty), convention_output(faulty, conv)).vector
        e = error_vector(h, f)
        proj = projections(e, paper_style_directions(s))
        out[conv] = {
            "H": h.tolist(),
            "E": e.tolist(),
            "norm_E": float(np.linalg.norm(e)),
            "projections": proj,
            "isolated": isolate(proj),
        }
    return out


def run_intake_case(
    study: IntakeStudy,
    cal: Calibration,
    faults: IntakeFaults,
    rng: np.random.Generator,
    directions: dict[str, NDArray[np.float64]],
    healthy: SteadyState | None = None,
) -> dict[str, Any]:
    """Visit ``points_per_case`` steady points of a faulty air path; history and final.

    ``healthy``: the healthy engine's :func:`cycle_steady` (computed when not given)."""
    no_fault = faults == IntakeFaults()
    st = healthy if healthy is not None and no_fault else cycle_steady(study, faults)
    if not np.all(np.isfinite(st.rpm_krpm)):
        raise UserError(f"faults {faults}: the engine cannot hold every cycle point")
    mon = CoefficientMonitor([cal], monitor_config(), directions={"maf": directions})
    # The cycle repeated in order from a random start: every point weighs alike, as in
    # the calibrations, so the healthy approximation error does not move the coefficients.
    start = int(rng.integers(0, len(st.rpm_krpm)))
    idx = (start + np.arange(study.points_per_case)) % len(st.rpm_krpm)
    u = _measured(st)[idx]
    y = _noisy_output(study, st, idx, rng)
    hist: dict[str, list[float]] = {"norm_E": [], "delta": [], "delta_mean": []}
    res: dict[str, Any] = {}
    for (a, n), yy in zip(u, y, strict=True):
        res = mon.update({"tps": float(a), "rpm": float(n), "maf": float(yy)})
        m = res["models"]["maf"]
        hist["norm_E"].append(m["norm_E"])
        hist["delta"].append(m["delta"])
        hist["delta_mean"].append(m["delta_mean"])
    m = res["models"]["maf"]
    if healthy is None:
        healthy = cycle_steady(study, IntakeFaults())
    u_all = _measured(st)
    # How the fault's fractional effect on the MAF map varies across the envelope: δ
    # against the healthy map at the same (tps, rpm), regressed on tps and rpm, each
    # scaled to the envelope's span (so a slope is the change of δ across the envelope).
    ref = IntakeAirPath().held_speed(u_all)
    dl = st.reading_g_s / ref.reading_g_s - 1.0
    dv = st.reading_v / ref.reading_v - 1.0
    span = np.array([np.ptp(study.tps_rad), np.ptp(study.rpm_krpm)])
    z = np.column_stack([np.ones(len(dl)), (u_all - u_all.mean(axis=0)) / span])
    slopes, *_ = np.linalg.lstsq(z, dl, rcond=None)
    return {
        "final": m,
        "history": hist,
        "adapted": list(mon.adapted("maf").coefficients),
        "physics": {
            "speed_change_krpm": _span(st.rpm_krpm - healthy.rpm_krpm),
            "trim": _span(st.trim),
            "pm_ratio": _span(st.pm_pa / IntakeParams().p_atm_pa),
            "leak_before_share": _span(st.leak_before_kg_s / st.throttle_kg_s),
            "leak_after_share": _span(st.leak_after_kg_s / st.cylinders_kg_s),
            "maf_change": _span(st.reading_g_s / healthy.reading_g_s - 1.0),
            "delta_vs_healthy_map": _span(dl),
            "delta_v_vs_healthy_map": _span(dv),
            "delta_slope_tps": float(slopes[1]),
            "delta_slope_rpm": float(slopes[2]),
            "points": {
                "tps": u_all[:, 0].tolist(),
                "rpm": u_all[:, 1].tolist(),
                "delta": dl.tolist(),
                "leak_before_share": (st.leak_before_kg_s / st.throttle_kg_s).tolist(),
                "flow_g_s": (1000.0 * st.throttle_kg_s).tolist(),
            },
        },
        "batch": batch_calls(study, cal.model.structure.regressors, healthy, st),
    }


def _span(v: NDArray[np.float64]) -> list[float]:
    return [float(np.min(v)), float(np.max(v))]


def _run_seed(st: IntakeStudy, structure: Structure, say: Progress) -> dict[str, Any]:
    """Calibrate on this seed's cycle and run every case (healthy first)."""
    rng = np.random.default_rng(st.seed)
    say(
        f"seed {st.seed}: calibrating ({st.calibrations} runs of {st.calibration_points} "
        "steady points)"
    )
    healthy = cycle_steady(st, IntakeFaults())
    cal = calibrate_intake(st, structure, rng, healthy)
    dir_sets = {
        "paper_style": paper_style_directions(structure),
        "eq11": structure_directions(structure),
    }
    cases: dict[str, Any] = {}
    for i, (name, faults) in enumerate({"healthy": IntakeFaults(), **st.cases()}.items()):
        say(f"seed {st.seed}, case {name}: {st.points_per_case} steady points")
        r = run_intake_case(
            st, cal, faults, np.random.default_rng([st.seed, i]), dir_sets["paper_style"], healthy
        )
        # The same adapted coefficients judged with the eq. 11 directions.
        e = r["final"]["E"]
        proj = projections(e, dir_sets["eq11"])
        r["eq11"] = {
            "projections": proj,
            "isolated": isolate(proj) if r["final"]["detected"] else None,
        }
        cases[name] = r
    return {
        "calibration": cal.as_dict(),
        "cases": cases,
        "directions": {
            k: {n: list(map(float, v)) for n, v in d.items()} for k, d in dir_sets.items()
        },
    }


def _seed_row(r: dict[str, Any]) -> dict[str, Any]:
    f = r["final"]
    return {
        "norm_E": f["norm_E"],
        "detected": f["detected"],
        "projections": f["projections"],
        "isolated": f["isolated"],
        "delta_mean": f["delta_mean"],
        "max_norm_E": max(r["history"]["norm_E"]),
        "batch": {c: b["isolated"] for c, b in r["batch"].items()},
    }


def intake_study(
    study: IntakeStudy | None = None, progress: Progress | None = None
) -> dict[str, Any]:
    """The whole intake chain; a JSON-ready dict (plus PSD arrays under ``_psd``)."""
    st = study or IntakeStudy()
    say = progress or (lambda _msg: None)
    say(f"probing the intake air path (throttle 10 rad/s, speed 6 rad/s; {st.signals} signals)")
    pr = probe_intake(st)
    regs = EQ17.regressors if st.model == "eq17" else pr.structure.regressors
    structure = convention_structure(st, regs, st.signals)
    say(f"structure found: {', '.join(pr.structure.names)}; model: {', '.join(structure.names)}")
    main = _run_seed(st, structure, say)
    seeds: dict[str, Any] = {}
    for sig in dict.fromkeys((st.signals, *st.seed_signals)):
        sst = replace(st, signals=sig)
        sstruct = structure if sig == st.signals else convention_structure(sst, regs, sig)
        rows: dict[str, Any] = {}
        for s in st.seeds:
            other = (
                main
                if (s == st.seed and sig == st.signals)
                else _run_seed(replace(sst, seed=s), sstruct, say)
            )
            rows[str(s)] = {
                "tau": other["calibration"]["tau"],
                "fit_error": other["calibration"]["fit_error"],
                "cases": {c: _seed_row(r) for c, r in other["cases"].items()},
            }
        seeds[sig] = rows
    return {
        "probing": {
            "structure": list(pr.structure.names),
            "eq17": list(EQ17.names),
            "model": list(structure.names),
            "rounds": pr.rounds,
            "runs": [
                {
                    "label": r.label,
                    "floor_db": r.floor_db,
                    "peaks": [
                        {
                            "regressor": p.regressor,
                            "omega_rad_s": p.freq_rad_s,
                            "above_floor_db": p.above_floor_db,
                            "below_max_db": p.below_max_db,
                            "kept": bool(p.kept),
                        }
                        for p in r.peaks
                    ],
                }
                for r in pr.runs
            ],
        },
        "calibration": main["calibration"],
        "speed_mode": st.speed_mode,
        "signals": st.signals,
        "directions": main["directions"],
        "cases": main["cases"],
        "seeds": seeds,
        "_psd": [(r.label, r.omega, r.psd) for r in pr.runs],
    }



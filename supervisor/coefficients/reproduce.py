"""Seed 2 reproduced: Table 2 from Table 1, then the simulated intake air path.

The cycle's steady points are reached with the engine speed free (dynamometer in absorption
mode, :meth:`IntakeAirPath.free_speed`), as on an engine whose speed follows its torque;
system probing holds speed with the dynamometer, as in the paper.

:func:`intake_study` runs the whole chain on :mod:`supervisor.coefficients.intake`:
system probing (PSDs, identified structure), five healthy calibrations (H, τ), and online
adaptation under a 10 % MAF bias, a leak after the throttle and a leak before it
(E, ‖E‖, projections, isolation, δ over time). :func:`write_outputs` writes the PNGs and a
JSON + Markdown summary. No plant import: the engine cases take a steady map (see
:mod:`supervisor.coefficients.engine`).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bus.errors import UserError
from supervisor.coefficients.diagnosis import (
    BIAS,
    error_vector,
    isolate,
    projections,
    structure_directions,
    unit,
)
from supervisor.coefficients.intake import IntakeAirPath, IntakeFaults, SteadyState
from supervisor.coefficients.model import Structure, fit_least_squares
from supervisor.coefficients.monitor import (
    Calibration,
    CoefficientMonitor,
    MonitorConfig,
    calibrate,
)
from supervisor.coefficients.paper import EQ17, LEAK_AFTER, LEAK_BEFORE, table2
from supervisor.coefficients.probing import ProbingConfig, ProbingResult, probe
from supervisor.coefficients.rls import AdapterConfig

Progress = Callable[[str], None]
INPUTS = ("tps", "rpm")


@dataclass(frozen=True)
class IntakeStudy:
    """Settings of the intake reproduction (defaults used by ``--reproduce``).

    - ``tps_rad``, ``rpm_krpm``: envelope of steady points (part load, mostly subsonic
      throttle: P_m/P_atm about 0.5–0.99).
    - ``probe_*``: operating point and sinusoid amplitudes of the probing (paper: throttle at
      10 rad/s, speed at 6 rad/s).
    - ``maf_noise_g_s``: MAF noise per sample; ``samples_per_point``: ensemble average size.
    - ``calibrations``, ``calibration_points``: five runs of 106 points, as in the paper.
    - ``kappa``, ``min_tau``: τ = max(κ‖σ‖₂, min_tau) (paper: ‖σ‖ = 0.06 rounded to 0.1).
    - ``points_per_case``: steady points visited after each fault.
    - ``faults``: the cases (a 10 % MAF bias; leaks after the throttle of a half-inch and a
      3/8-inch hole; leaks before it of a 3/4-inch and a half-inch hole).
    - ``speed_mode``: ``absorption`` (default): a cycle point is a throttle angle and a
      dynamometer load setting (the one that holds the healthy engine at the point's speed),
      so a fault that changes the torque changes the speed; ``held``: the dynamometer holds
      the point's speed whatever the fault.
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
    faults: dict[str, IntakeFaults] = field(default_factory=lambda: {
        "maf_bias_10pct": IntakeFaults(maf_bias=0.10),
        "leak_after_0.5in": IntakeFaults(leak_after_m2=1.27e-4),
        "leak_after_0.375in": IntakeFaults(leak_after_m2=7.1e-5),
        "leak_before_0.75in": IntakeFaults(leak_before_m2=2.85e-4),
        "leak_before_0.5in": IntakeFaults(leak_before_m2=1.27e-4),
    })
    seed: int = 2
    speed_mode: str = "absorption"

    def __post_init__(self) -> None:
        if self.speed_mode not in ("absorption", "held"):
            raise UserError(f"speed_mode must be 'absorption' or 'held', got {self.speed_mode!r}")


def monitor_config() -> MonitorConfig:
    """Adapt when the model is off by more than 1 %; the prior weighs as two calibrations
    (212 steady points): lighter, and the first pass over the cycle throws a healthy model's
    coefficients about (‖E‖ up to 0.4 at 30 points); heavier, and a fault is followed slowly.
    """
    return MonitorConfig(adapter=AdapterConfig(tolerance=0.01, prior_points=212.0,
                                               min_move=0.02),
                         tolerance_factor=0.0, delta_window=100)


def paper_style_directions(structure: Structure) -> dict[str, NDArray[np.float64]]:
    """Eqs. 25–27 generalised: bias = all ones; the throttle path (leak before the throttle)
    marks the constant and the TPS-only terms; the speed path (leak after) every term with
    RPM. That is the pattern of the paper's Dir2/Dir3 for eq. 17."""
    before = [1.0 if p[1] == 0 else 0.0 for p in structure.regressors]
    after = [1.0 if p[1] > 0 else 0.0 for p in structure.regressors]
    return {BIAS: unit(np.ones(len(structure))), LEAK_BEFORE: unit(before),
            LEAK_AFTER: unit(after)}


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
    cfg = ProbingConfig(offsets=study.probe_offsets, amplitudes=study.probe_amplitudes,
                        omegas_rad_s=(10.0, 6.0), duration_s=study.probe_duration_s,
                        settle_s=3.0, fs_hz=50.0, noise_sd=study.maf_noise_g_s,
                        snr_db=15.0, range_db=30.0, seed=study.seed)
    scales = (study.probe_amplitudes[0] * 2.5, 1.0)
    return probe(IntakeAirPath().simulate, INPUTS, cfg, scales, study.probe_offsets)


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


def calibrate_intake(study: IntakeStudy, structure: Structure, rng: np.random.Generator,
                     healthy: SteadyState | None = None) -> Calibration:
    """Five healthy calibrations over the cycle's points (eq. 10)."""
    st = healthy if healthy is not None else cycle_steady(study, IntakeFaults())
    sd = study.maf_noise_g_s / np.sqrt(study.samples_per_point)
    u = _measured(st)
    runs = [(u, st.reading_g_s + rng.normal(0.0, sd, len(u)))
            for _ in range(study.calibrations)]
    return calibrate("maf", structure, runs, study.kappa, study.min_tau)


def run_intake_case(
    study: IntakeStudy, cal: Calibration, faults: IntakeFaults, rng: np.random.Generator,
    directions: dict[str, NDArray[np.float64]], healthy: SteadyState | None = None,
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
    sd = study.maf_noise_g_s / np.sqrt(study.samples_per_point)
    y = st.reading_g_s[idx] + rng.normal(0.0, sd, len(idx))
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
    # What an exact adaptation would give: the batch fit of the noise-free faulty map.
    u_all = _measured(st)
    batch = error_vector(cal.model.vector,
                         fit_least_squares(cal.model.structure, u_all, st.reading_g_s).vector)
    # The same batch fit with uncentred inputs (rad, krpm; no offsets): E is not invariant
    # to input offsets, and there the healthy rpm coefficient nearly cancels against tps·rpm.
    raw = Structure(cal.model.structure.inputs, cal.model.structure.regressors)
    healthy_u = _measured(healthy)
    h_raw = fit_least_squares(raw, healthy_u, healthy.reading_g_s).vector
    e_raw = error_vector(h_raw, fit_least_squares(raw, u_all, st.reading_g_s).vector)
    raw_dirs = paper_style_directions(raw)
    # How the fault's fractional effect on the MAF map varies across the envelope: δ
    # against the healthy map at the same (tps, rpm), regressed on tps and rpm, each
    # scaled to the envelope's span (so a slope is the change of δ across the envelope).
    dl = st.reading_g_s / IntakeAirPath().held_speed(u_all).reading_g_s - 1.0
    span = np.array([np.ptp(study.tps_rad), np.ptp(study.rpm_krpm)])
    z = np.column_stack([np.ones(len(dl)), (u_all - u_all.mean(axis=0)) / span])
    slopes, *_ = np.linalg.lstsq(z, dl, rcond=None)
    return {"final": m, "history": hist,
            "adapted": list(mon.adapted("maf").coefficients),
            "physics": {
                "speed_change_krpm": _span(st.rpm_krpm - healthy.rpm_krpm),
                "trim": _span(st.trim),
                "leak_before_share": _span(st.leak_before_kg_s / st.maf_kg_s),
                "leak_after_share": _span(st.leak_after_kg_s / st.cylinders_kg_s),
                "maf_change": _span(st.reading_g_s / healthy.reading_g_s - 1.0),
                "delta_vs_healthy_map": _span(dl),
                "delta_slope_tps": float(slopes[1]),
                "delta_slope_rpm": float(slopes[2]),
                "points": {"tps": u_all[:, 0].tolist(), "rpm": u_all[:, 1].tolist(),
                           "delta": dl.tolist()},
            },
            "batch": {"E": batch.tolist(), "projections": projections(batch, directions),
                      "isolated": isolate(projections(batch, directions))},
            "batch_uncentred": {"H": h_raw.tolist(), "E": e_raw.tolist(),
                                "projections": projections(e_raw, raw_dirs),
                                "isolated": isolate(projections(e_raw, raw_dirs))}}


def _span(v: NDArray[np.float64]) -> list[float]:
    return [float(np.min(v)), float(np.max(v))]


def intake_study(study: IntakeStudy | None = None,
                 progress: Progress | None = None) -> dict[str, Any]:
    """The whole intake chain; a JSON-ready dict (plus PSD arrays under ``_psd``)."""
    st = study or IntakeStudy()
    say = progress or (lambda _msg: None)
    rng = np.random.default_rng(st.seed)
    say("probing the intake air path (throttle 10 rad/s, speed 6 rad/s)")
    pr = probe_intake(st)
    structure = pr.structure
    say(f"structure: {', '.join(structure.names)}")
    say(f"calibrating: {st.calibrations} runs of {st.calibration_points} steady points")
    healthy = cycle_steady(st, IntakeFaults())
    cal = calibrate_intake(st, structure, rng, healthy)
    dir_sets = {"paper_style": paper_style_directions(structure),
                "eq11": structure_directions(structure)}
    cases: dict[str, Any] = {}
    for i, (name, faults) in enumerate({"healthy": IntakeFaults(), **st.faults}.items()):
        say(f"case {name}: {st.points_per_case} steady points")
        r = run_intake_case(st, cal, faults, np.random.default_rng([st.seed, i]),
                            dir_sets["paper_style"], healthy)
        # The same adapted coefficients judged with the eq. 11 directions.
        e = r["final"]["E"]
        proj = projections(e, dir_sets["eq11"])
        r["eq11"] = {"projections": proj,
                     "isolated": isolate(proj) if r["final"]["detected"] else None}
        cases[name] = r
    return {
        "probing": {
            "structure": list(structure.names),
            "eq17": list(EQ17.names),
            "rounds": pr.rounds,
            "runs": [{"label": r.label, "floor_db": r.floor_db,
                      "peaks": [{"regressor": p.regressor, "omega_rad_s": p.freq_rad_s,
                                 "above_floor_db": p.above_floor_db,
                                 "below_max_db": p.below_max_db, "kept": bool(p.kept)}
                                for p in r.peaks]} for r in pr.runs],
        },
        "calibration": cal.as_dict(),
        "speed_mode": st.speed_mode,
        "directions": {k: {n: list(map(float, v)) for n, v in d.items()}
                       for k, d in dir_sets.items()},
        "cases": cases,
        "_psd": [(r.label, r.omega, r.psd) for r in pr.runs],
    }


def _summary_md(table: dict[str, Any], intake: dict[str, Any] | None,
                engine: dict[str, Any] | None) -> str:
    lines = ["# Coefficient diagnostics (seed 2): reproduction", "",
             "## Table 2 from Table 1", "",
             "| vector | ‖E‖ | bias (Dir1) | leak before (Dir2) | leak after (Dir3) | isolated |",
             "| --- | --- | --- | --- | --- | --- |"]
    for name, r in table.items():
        p = r["projections"]
        lines.append(f"| {name} | {r['norm_E']:.2f} | {p[BIAS]:.2f} | {p[LEAK_BEFORE]:.2f} | "
                     f"{p[LEAK_AFTER]:.2f} | {r['isolated']} |")
    if intake:
        pr = intake["probing"]
        lines += ["", "## Simulated intake air path", "",
                  f"Identified structure: `{', '.join(pr['structure'])}` "
                  f"(eq. 17: `{', '.join(pr['eq17'])}`).", "",
                  f"Healthy fit error (RMS): {100 * intake['calibration']['fit_error']:.2f} %; "
                  f"τ = {intake['calibration']['tau']:.3f}.", "",
                  f"Speed mode: {intake.get('speed_mode', 'absorption')}.", "",
                  "| case | ‖E‖ | detected | projections (bias / before / after) | isolated "
                  "| isolated, eq. 11 directions | batch fit isolated "
                  "| batch fit, uncentred inputs | δ (mean, last 100) |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        for case, r in intake["cases"].items():
            f = r["final"]
            p = f["projections"]
            iso = r["batch"]["isolated"] if f["detected"] else "–"
            raw = r["batch_uncentred"]["isolated"] if f["detected"] else "–"
            lines.append(f"| {case} | {f['norm_E']:.3f} | {f['detected']} | "
                         f"{p[BIAS]:.3f} / {p[LEAK_BEFORE]:.3f} / {p[LEAK_AFTER]:.3f} | "
                         f"{f['isolated'] or '–'} | {r['eq11']['isolated'] or '–'} | "
                         f"{iso} | {raw} | "
                         f"{f['delta_mean']:+.4f} |")
        lines += ["", "Physics at the cycle's points (min … max):", "",
                  "| case | speed change [rpm] | fuel trim | bypass share (before) "
                  "| leak / cylinder air (after) | δ vs healthy map | δ slope across tps / rpm |",
                  "| --- | --- | --- | --- | --- | --- | --- |"]

        def rng_(v: list[float], k: float = 1.0, fmt: str = ".3f") -> str:
            return f"{k * v[0]:{fmt}} … {k * v[1]:{fmt}}"

        for case, r in intake["cases"].items():
            ph = r["physics"]
            lines.append(f"| {case} | {rng_(ph['speed_change_krpm'], 1000.0, '.0f')} | "
                         f"{rng_(ph['trim'])} | {rng_(ph['leak_before_share'])} | "
                         f"{rng_(ph['leak_after_share'])} | {rng_(ph['delta_vs_healthy_map'])} | "
                         f"{ph['delta_slope_tps']:+.3f} / {ph['delta_slope_rpm']:+.3f} |")
    if engine:
        lines += ["", "## Engine cases", "",
                  "| case | call | component | signal | δ of signal | models detected |",
                  "| --- | --- | --- | --- | --- | --- |"]
        for case, r in engine["cases"].items():
            d = r["delta"]
            lines.append(f"| {case} | {r['call']} | {r['component'] or ''} | "
                         f"{r['signal'] or ''} | {'' if d is None else f'{d:+.4f}'} | "
                         f"{', '.join(r['detected'])} |")
    return "\n".join(lines) + "\n"


def write_outputs(out: Path, intake: dict[str, Any] | None,
                  engine: dict[str, Any] | None = None) -> list[Path]:
    """PNGs + summary.json + summary.md under ``out``; returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []
    table = table2()
    summary: dict[str, Any] = {"table2": table}
    if intake:
        psd = intake.pop("_psd", [])
        summary["intake"] = intake
        fig, axes = plt.subplots(len(psd), 1, figsize=(8, 2.4 * len(psd)), sharex=True)
        for ax, (label, w, p) in zip(np.atleast_1d(axes), psd, strict=True):
            ax.semilogy(w, np.maximum(p, 1e-12), lw=0.8)
            ax.set_xlim(0, 40)
            ax.set_title(f"MAF PSD: {label}", fontsize=9)
            ax.set_ylabel("PSD")
        np.atleast_1d(axes)[-1].set_xlabel("ω [rad/s]")
        fig.tight_layout()
        files.append(out / "probing_psd.png")
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)
        names = intake["probing"]["structure"]
        fig, ax = plt.subplots(figsize=(8, 3.5))
        cases = [c for c in intake["cases"] if c != "healthy"]
        width = 0.8 / max(len(cases), 1)
        for i, c in enumerate(cases):
            e = intake["cases"][c]["final"]["E"]
            ax.bar(np.arange(len(names)) + i * width, e, width, label=c)
        ax.set_xticks(np.arange(len(names)) + 0.4 - width / 2, names, rotation=30)
        ax.set_ylabel("E = S(H − F)")
        ax.legend(fontsize=8)
        ax.set_title("Coefficient changes after adaptation", fontsize=9)
        fig.tight_layout()
        files.append(out / "coefficient_changes.png")
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)
        fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
        for c, per in intake["cases"].items():
            h = per["history"]
            axes[0].plot(h["delta_mean"], label=c)
            axes[1].plot(h["norm_E"], label=c)
        axes[0].set_ylabel("δ (running mean)")
        axes[1].set_ylabel("‖E‖₂")
        axes[1].axhline(intake["calibration"]["tau"], color="k", ls="--", lw=0.8)
        axes[1].set_xlabel("steady point")
        axes[0].legend(fontsize=8)
        fig.tight_layout()
        files.append(out / "delta_over_time.png")
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)
        leaks = [c for c in intake["cases"] if c.startswith("leak")]
        if leaks:
            fig, axes = plt.subplots(1, len(leaks), figsize=(3.2 * len(leaks), 3.2),
                                     sharey=True, squeeze=False)
            for ax, c in zip(axes[0], leaks, strict=True):
                pts = intake["cases"][c]["physics"]["points"]
                sc = ax.scatter(pts["tps"], pts["delta"], c=pts["rpm"], s=8, cmap="viridis")
                ax.set_title(c, fontsize=8)
                ax.set_xlabel("tps [rad]")
            axes[0][0].set_ylabel("δ against the healthy map")
            fig.subplots_adjust(bottom=0.17, left=0.08, right=0.86, wspace=0.08)
            fig.colorbar(sc, ax=axes[0].tolist(), label="rpm [krpm]")
            files.append(out / "leak_maps.png")
            fig.savefig(files[-1], dpi=110)
            plt.close(fig)
    if engine:
        summary["engine"] = engine
        fig, ax = plt.subplots(figsize=(8, 3.5))
        cases = list(engine["cases"])
        outs = list(engine["outputs"])
        width = 0.8 / len(outs)
        for i, o in enumerate(outs):
            vals = [engine["cases"][c]["models"][o]["delta_mean"] for c in cases]
            ax.bar(np.arange(len(cases)) + i * width, vals, width, label=o)
        ax.set_xticks(np.arange(len(cases)) + 0.4 - width / 2, cases, rotation=20, fontsize=8)
        ax.set_ylabel("δ per model")
        ax.legend(fontsize=8)
        fig.tight_layout()
        files.append(out / "engine_delta.png")
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)
    files.append(out / "summary.json")
    files[-1].write_text(json.dumps(summary, indent=1, default=_json_default))
    files.append(out / "summary.md")
    files[-1].write_text(_summary_md(table, summary.get("intake"), engine))
    return files


def _json_default(o: object) -> object:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.floating | np.integer | np.bool_):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")

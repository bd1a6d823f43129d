"""``duallane calibrate``: measure fault-free residuals and write the thresholds file.

The analytical residual's spread sigma_a is not a sensor property: it is noise plus the model
error of the tuned real-time model (seed 1 eq. 6, y = y_mdl + Delta y + epsilon), and model
error is not white: it grows in transients and with the operating point. So it is measured.
The campaign runs the in-process rig (plant, lanes, virtual sensor; no supervisor, so nothing
reconfigures the tuner) fault-free over several cases, each with its own recorded seeds:

- ``manoeuvre``: seed 1's block load rejection (100 % -> 10 %) and acceptance (-> 100 %);
- ``ramps``: ramps and steps between 30 % and 90 % load;
- ``deteriorated``: the manoeuvre on an engine a few points down in every health parameter
  (inside the tuner's range).

For every signal it computes, over both channels and all cases, the residual e = z - z_v:
sigma_a = RMS(e) (bias, model error and noise together); the largest raw |e| / sigma_a and
the largest |e_f| / sigma_a of the residual low-passed with the soft class's filter. Then

    tau_min = max(TAU_MIN_FLOOR, MARGIN * max |e_f| / sigma_a)
    tau_max = max(TAU_MAX_RATIO * tau_min, MARGIN * max |e| / sigma_a)

and it checks the result: the campaign is replayed through the supervisor's own diagnosis
logic with the new thresholds (no fault may be confirmed), the false-alarm rate per
engine-hour is estimated from the persistence rules (docs/diagnosis.md), and it warns when a
5 % bias would no longer reach tau_max. sigma (cross-check) is the plant's sensor noise
(``plant.sensors``); the measured cross-check spread is recorded next to it.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from bus.errors import UserError
from bus.signals import SIGNALS
from supervisor.config import (
    DEFAULT_THRESHOLDS_PATH,
    SignalThresholds,
    SupervisorConfig,
    Thresholds,
    thresholds_to_toml,
)
from supervisor.logic import SignalDiagnoser
from supervisor.residuals import lowpass_alpha

TAU_MIN_FLOOR = 3.0
"""tau_min is never below the 3-sigma rule of the cross-check (seed 1 eq. 9)."""
TAU_MAX_RATIO = 1.5
MARGIN = 1.25
"""Thresholds sit this factor above the largest fault-free residual of the campaign."""
HARD_BIAS_FRAC = 0.05
"""The smallest bias that must be a hard fault: 5 % of the signal's full-load value."""
WARMUP_S = 10.0
"""Frames before this time after the virtual estimate is ready are not used: the tuner,
started from a nominal engine, needs about 10 s at full load to settle on a 1 %-deteriorated
engine (power-turbine efficiency is the slowest); a load transient before that turns the
unsettled estimate into tens of sigma_a of model error."""
BASE_SEED = 1000

CASES: dict[str, dict[str, Any]] = {
    "manoeuvre": {"load": {"initial_frac": 1.0, "changes": [
        {"t_s": 14.0, "frac": 0.1}, {"t_s": 30.0, "frac": 1.0}]}},
    "ramps": {"load": {"initial_frac": 1.0, "changes": [
        {"t_s": 12.0, "frac": 0.5, "ramp_s": 4.0}, {"t_s": 20.0, "frac": 0.9, "ramp_s": 8.0},
        {"t_s": 30.0, "frac": 0.3, "ramp_s": 6.0}, {"t_s": 38.0, "frac": 0.7}]}},
    "deteriorated": {"load": {"initial_frac": 1.0, "changes": [
        {"t_s": 14.0, "frac": 0.1}, {"t_s": 30.0, "frac": 1.0}]},
        "health": {"comp_eff": 0.98, "comp_flow": 0.98, "ct_eff": 0.985, "ct_flow": 1.01,
                   "comb_eff": 0.995, "pt_eff": 0.985}},
}


def case_scenario(case: str, seed: int, duration_s: float, base: str = "no_fault") -> Any:
    """The fault-free scenario of one calibration case."""
    from bus.config import read_toml
    from plant.scenario import resolve_scenario_path, scenario_from_table

    table = dict(read_toml(resolve_scenario_path(base)))
    table.pop("sensor_faults", None)
    table.pop("component_faults", None)
    table.update(CASES[case])
    table.update(name=f"calibrate_{case}", seed=seed, duration_s=duration_s)
    return scenario_from_table(table, f"calibrate:{case}")


def run_case(job: tuple[str, int, float]) -> dict[str, Any]:
    """Run one case fault-free; the readings of both channels and the virtual values."""
    # The one place the supervisor package reaches the rig: calibration is a campaign over
    # the whole in-process rig, imported here so the node logic never depends on deploy.
    from deploy.inprocess import build_rig

    case, seed, duration_s = job
    sc = case_scenario(case, seed, duration_s)
    rig = build_rig(sc, with_virtual=True)
    cfg = SupervisorConfig()
    n = sc.frames
    z = np.full((n, 2, len(SIGNALS)), np.nan)
    zv = np.full((n, len(SIGNALS)), np.nan)
    ready = np.zeros(n, dtype=bool)
    for k in range(n):
        fr = rig.step()
        for c in range(2):
            z[k, c] = [fr.sensors[c].values.get(s, np.nan) for s in SIGNALS]
        v = fr.virtual
        if v is not None and v.status in cfg.virtual_ready_status:
            zv[k] = [v.values.get(s, np.nan) for s in SIGNALS]
            ready[k] = True
    first = int(np.argmax(ready)) if ready.any() else n
    use = np.zeros(n, dtype=bool)
    use[first + round(WARMUP_S * sc.frame_rate_hz):] = True
    use &= ready
    return {"case": case, "seed": seed, "z": z[use], "zv": zv[use], "frames": int(use.sum()),
            "full_load": dict(rig.plant.full_load), "sigmas": {
                s: sc.sensors.sigma(s) for s in SIGNALS}, "rate": sc.frame_rate_hz}


def _lowpass(x: np.ndarray, alpha: float) -> np.ndarray:
    if alpha >= 1.0 or len(x) == 0:
        return x.copy()
    from scipy.signal import lfilter

    y, _ = lfilter([alpha], [1.0, alpha - 1.0], x, zi=[(1.0 - alpha) * x[0]])
    return y


def _q(x: float) -> float:
    """Upper tail of the standard normal, P(N(0,1) > x)."""
    return 0.5 * math.erfc(x / math.sqrt(2.0))


def derive(runs: list[dict[str, Any]], config: SupervisorConfig | None = None
           ) -> tuple[Thresholds, dict[str, Any]]:
    """Thresholds and a report from the runs of :func:`run_case` (see the module docstring)."""
    cfg = config or SupervisorConfig()
    if not runs or sum(r["frames"] for r in runs) == 0:
        raise UserError("calibration produced no usable frames (is the virtual sensor ready?)")
    rate = runs[0]["rate"]
    dt = 1.0 / rate
    a_soft = lowpass_alpha(cfg.soft.filter_tau_s, dt)
    sigmas, full_load = runs[0]["sigmas"], runs[0]["full_load"]
    signals: dict[str, SignalThresholds] = {}
    stats: dict[str, Any] = {}
    for j, s in enumerate(SIGNALS):
        e_all, ef_all, d_all = [], [], []
        skip = round(3.0 * cfg.soft.filter_tau_s * rate)  # the filter's start-up transient
        for r in runs:
            for c in range(2):
                e = r["z"][:, c, j] - r["zv"][:, j]
                e_all.append(e)
                ef_all.append(_lowpass(e, a_soft)[skip:])
            d_all.append(r["z"][:, 0, j] - r["z"][:, 1, j])
        e, ef, d = (np.concatenate(x) for x in (e_all, ef_all, d_all))
        sigma_a = float(np.sqrt(np.mean(e ** 2)))
        if not sigma_a > 0.0:
            raise UserError(f"signal {s}: the analytical residual is identically zero")
        r_max = float(np.max(np.abs(e)) / sigma_a)
        rf_max = float(np.max(np.abs(ef)) / sigma_a)
        tau_min = max(TAU_MIN_FLOOR, MARGIN * rf_max)
        tau_max = max(TAU_MAX_RATIO * tau_min, MARGIN * r_max)
        sigma = float(sigmas[s])
        signals[s] = SignalThresholds(sigma=sigma, sigma_a=sigma_a, tau_min=tau_min,
                                      tau_max=tau_max)
        hard_r = HARD_BIAS_FRAC * abs(full_load[s]) / sigma_a
        # Modelled false alarms per engine-hour (docs/diagnosis.md): white-noise tail beyond
        # the measured spread, raised to the persistence.
        std_e, std_ef = float(np.std(e)), float(np.std(ef))
        p_hard = 2.0 * _q(tau_max * sigma_a / std_e) if std_e > 0 else 0.0
        hard_per_h = 3600.0 * rate * p_hard ** cfg.hard.persistence
        window_s = max(cfg.soft.persistence * dt, 2.0 * cfg.soft.filter_tau_s)
        p_soft = 2.0 * _q(tau_min * sigma_a / std_ef) if std_ef > 0 else 0.0
        soft_per_h = 3600.0 / window_s * p_soft
        stats[s] = {
            "sigma_a": sigma_a, "mean": float(np.mean(e)), "std": std_e,
            "std_filtered": std_ef, "r_max": r_max, "r_filtered_max": rf_max,
            "r_p999": float(np.quantile(np.abs(e), 0.999) / sigma_a),
            "sigma_cc_measured": float(np.std(d) / math.sqrt(2.0)), "sigma": sigma,
            "r_cc_max": float(np.max(np.abs(d)) / sigma) if sigma > 0 else math.inf,
            "full_load": float(full_load[s]), "hard_bias_5pct_r": hard_r,
            "hard_reachable": bool(hard_r > tau_max),
            "false_alarms_per_h_hard": hard_per_h, "false_alarms_per_h_soft": soft_per_h,
        }
    th = Thresholds(signals=signals, settle_s=WARMUP_S)
    replay = replay_campaign(runs, th, cfg)
    hours = sum(r["frames"] for r in runs) / rate / 3600.0
    report = {"stats": stats, "replay_confirmed": replay, "hours": hours,
              "frames": sum(r["frames"] for r in runs),
              "false_alarms_per_engine_hour": sum(
                  2 * (v["false_alarms_per_h_hard"] + v["false_alarms_per_h_soft"])
                  for v in stats.values())}
    return th, report


def replay_campaign(runs: list[dict[str, Any]], th: Thresholds,
                    config: SupervisorConfig) -> dict[str, int]:
    """Feed the recorded campaign through the diagnosis logic; faults confirmed per signal."""
    out = dict.fromkeys(SIGNALS, 0)
    for r in runs:
        for j, s in enumerate(SIGNALS):
            d = SignalDiagnoser(s, th.signals[s], config)
            z, zv = r["z"][:, :, j], r["zv"][:, j]
            for k in range(len(zv)):
                st = d.step((float(z[k, 0]), float(z[k, 1])), float(zv[k]))
                out[s] += len(st.isolated)
    return out


def calibrate(seeds: list[int], duration_s: float, workers: int = 2,
              cases: tuple[str, ...] = tuple(CASES)) -> tuple[Thresholds, dict[str, Any]]:
    """Run the campaign (cases x seeds) and derive the thresholds."""
    jobs = [(case, seed, duration_s) for case in cases for seed in seeds]
    if workers > 1 and len(jobs) > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            runs = list(pool.map(run_case, jobs))
    else:
        runs = [run_case(j) for j in jobs]
    th, report = derive(runs)
    meta = {
        "generated_by": "duallane calibrate",
        "generated_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "cases": list(cases), "seeds": list(seeds), "duration_s": duration_s,
        "frames": report["frames"], "hours": round(report["hours"], 4),
        "margin": MARGIN, "tau_min_floor": TAU_MIN_FLOOR, "tau_max_ratio": TAU_MAX_RATIO,
        "warmup_s": WARMUP_S,
        "false_alarms_per_engine_hour": report["false_alarms_per_engine_hour"],
        "replay_faults_confirmed": sum(report["replay_confirmed"].values()),
        "stats": {s: {k: (round(v, 6) if isinstance(v, float) else v)
                      for k, v in st.items()} for s, st in report["stats"].items()},
    }
    return dataclasses.replace(th, meta=meta), report


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seeds", type=int, default=3,
                        help="seeds per case (seeds BASE..BASE+N-1 are used and recorded)")
    parser.add_argument("--base-seed", type=int, default=BASE_SEED)
    parser.add_argument("--duration", type=float, default=45.0, help="seconds per case")
    parser.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    parser.add_argument("--out", default=str(DEFAULT_THRESHOLDS_PATH),
                        help="thresholds file to write (default supervisor/thresholds.toml)")


def main(args: argparse.Namespace) -> int:
    if args.seeds < 1:
        raise UserError(f"--seeds: expected an integer >= 1, got {args.seeds}")
    if not (math.isfinite(args.duration) and args.duration > WARMUP_S + 5.0):
        raise UserError(f"--duration: expected more than {WARMUP_S + 5.0} s, got {args.duration}")
    if args.workers < 1:
        raise UserError(f"--workers: expected an integer >= 1, got {args.workers}")
    out = Path(args.out)
    if out.exists() and out.is_dir():
        raise UserError(f"--out: {out} is a directory")
    seeds = list(range(args.base_seed, args.base_seed + args.seeds))
    t0 = time.monotonic()
    th, report = calibrate(seeds, args.duration, args.workers)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(thresholds_to_toml(th), encoding="utf-8")
    tmp.replace(out)  # never leave a half-written thresholds file
    print(f"{'signal':6} {'sigma':>10} {'sigma_a':>10} {'tau_min':>8} {'tau_max':>8} "
          f"{'r_max':>7} {'5%bias r':>9} {'cc sigma meas':>13}")
    for s in SIGNALS:
        t, st = th.signals[s], report["stats"][s]
        flag = "" if st["hard_reachable"] else "  (!) 5 % bias below tau_max"
        print(f"{s:6} {t.sigma:10.4g} {t.sigma_a:10.4g} {t.tau_min:8.2f} {t.tau_max:8.2f} "
              f"{st['r_max']:7.2f} {st['hard_bias_5pct_r']:9.1f} "
              f"{st['sigma_cc_measured']:13.4g}{flag}")
    print(f"{report['frames']} frames ({report['hours']:.3f} h) from cases {', '.join(CASES)} "
          f"x seeds {seeds}; replay: {sum(report['replay_confirmed'].values())} faults "
          f"confirmed; modelled false alarms {report['false_alarms_per_engine_hour']:.2e} "
          f"per engine-hour; {time.monotonic() - t0:.0f} s")
    print(f"wrote {out}")
    return 0

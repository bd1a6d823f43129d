"""``duallane calibrate``: run the fault-free campaign and write the thresholds file.

The campaign runs the in-process rig (plant, lanes, virtual sensor; no supervisor, so nothing
reconfigures the tuner) over the cases of :data:`CASES`, each with recorded seeds, and hands
the readings to :func:`supervisor.calibrate.derive` (the derivation is documented there and in
docs/diagnosis.md).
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

from bus.config import read_toml
from bus.errors import UserError
from bus.signals import SIGNALS
from deploy.inprocess import build_rig
from plant.scenario import resolve_scenario_path, scenario_from_table
from supervisor.calibrate import MARGIN, TAU_MAX_RATIO, TAU_MIN_FLOOR, WARMUP_S, derive
from supervisor.config import (
    DEFAULT_THRESHOLDS_PATH,
    SupervisorConfig,
    Thresholds,
    thresholds_to_toml,
)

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
    table = dict(read_toml(resolve_scenario_path(base)))
    table.pop("sensor_faults", None)
    table.pop("component_faults", None)
    table.update(CASES[case])
    table.update(name=f"calibrate_{case}", seed=seed, duration_s=duration_s)
    return scenario_from_table(table, f"calibrate:{case}")


def run_case(job: tuple[str, int, float]) -> dict[str, Any]:
    """Run one case fault-free; the readings of both channels and the virtual values."""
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

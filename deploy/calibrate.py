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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bus.config import read_toml
from bus.corrected import P_STD_PA, T_STD_K
from bus.errors import UserError
from bus.signals import SIGNALS
from deploy.inprocess import build_rig
from plant.scenario import resolve_scenario_path, scenario_from_table
from supervisor.calibrate import MARGIN, TAU_MAX_RATIO, TAU_MIN_FLOOR, WARMUP_S, derive
from supervisor.config import (
    DEFAULT_THRESHOLDS_PATH,
    ENVELOPE_READINGS,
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


ENVELOPE_CASE = "envelope"
"""A case drawn at random from :class:`Envelope` per seed (``--envelope``)."""

DETERIORATION_SIGN = {"comp_eff": -1.0, "comp_flow": -1.0, "ct_eff": -1.0, "ct_flow": 1.0,
                      "comb_eff": -1.0, "pt_eff": -1.0}
"""Direction in which each health parameter deteriorates (an eroded turbine passes more)."""


@dataclass(frozen=True)
class Envelope:
    """Where fault-free calibration cases are drawn from (DESIGN.md "Operating envelope").

    Ambient ``t0_k`` [K] and ``p0_pa`` [Pa], load ``load_frac`` (fractions of rated power,
    capped by :func:`capability`), ``deterioration`` (largest loss per tracked health
    parameter, fraction), load moves start at ``start_s`` and come every 5-10 s, steps of at
    most ``step_frac``, ramps of 2-8 s.
    """

    t0_k: tuple[float, float] = (240.0, 320.0)
    p0_pa: tuple[float, float] = (85_000.0, 105_000.0)
    load_frac: tuple[float, float] = (0.1, 1.0)
    deterioration: float = 0.04
    step_frac: float = 0.3
    start_s: float = 12.0


def capability(t0_k: float, p0_pa: float, health: dict[str, float]) -> float:
    """A load fraction the engine can carry at this ambient and health (rough, safe side).

    Once the temperature limiters hold it, the power lapses about as delta / theta^2
    (theta = T0/288.15 K, delta = p0/101.325 kPa) and by about twice the mean deterioration.
    Above it the power turbine decays (there is no underspeed load shedding): a control
    limit, not a case for diagnosis.
    """
    theta, delta = t0_k / T_STD_K, p0_pa / P_STD_PA
    det = float(np.mean([abs(v - 1.0) for v in health.values()])) if health else 0.0
    return min(1.0, 0.85 * delta / theta ** 2 * (1.0 - 2.0 * det))


def envelope_load(rng: np.random.Generator, env: Envelope, duration_s: float, top: float,
                  moves: int = 3) -> dict[str, Any]:
    """A load schedule of ``env``: a random level, then steps and ramps up to ``top``."""
    lo = env.load_frac[0]
    top = max(lo + 0.05, min(env.load_frac[1], top))
    frac = initial = float(rng.uniform(lo, top))
    changes = []
    t = env.start_s + float(rng.uniform(0.0, 2.0))
    for _ in range(moves):
        if t > duration_s - 4.0:
            break
        frac = float(rng.uniform(max(lo, frac - env.step_frac), min(top, frac + env.step_frac)))
        ch: dict[str, Any] = {"t_s": round(t, 2), "frac": round(frac, 3)}
        if rng.random() < 0.5:
            ch["ramp_s"] = round(float(rng.uniform(2.0, 8.0)), 2)
        changes.append(ch)
        t += float(rng.uniform(5.0, 10.0)) + ch.get("ramp_s", 0.0)
    return {"initial_frac": round(initial, 3), "changes": changes}


def envelope_case(rng: np.random.Generator, env: Envelope, duration_s: float) -> dict[str, Any]:
    """The ambient, health and load tables of one random fault-free case of ``env``."""
    t0 = float(rng.uniform(*env.t0_k))
    p0 = float(rng.uniform(*env.p0_pa))
    health = {p: round(1.0 + s * float(rng.uniform(0.0, env.deterioration)), 4)
              for p, s in DETERIORATION_SIGN.items()}
    return {"ambient": {"t0_k": t0, "p0_pa": p0}, "health": health,
            "load": envelope_load(rng, env, duration_s, capability(t0, p0, health))}


def case_scenario(case: str, seed: int, duration_s: float, base: str = "no_fault",
                  envelope: Envelope | None = None) -> Any:
    """The fault-free scenario of one calibration case."""
    table = dict(read_toml(resolve_scenario_path(base)))
    table.pop("sensor_faults", None)
    table.pop("component_faults", None)
    if case == ENVELOPE_CASE:
        table.update(envelope_case(np.random.default_rng([12, seed]), envelope or Envelope(),
                                   duration_s))
    else:
        table.update(CASES[case])
    table.update(name=f"calibrate_{case}", seed=seed, duration_s=duration_s)
    return scenario_from_table(table, f"calibrate:{case}")


def run_case(job: tuple[str, int, float] | tuple[str, int, float, Envelope]) -> dict[str, Any]:
    """Run one case fault-free; the readings of both channels and the virtual values, and
    the range of the envelope readings (t0, p0, pe) over the frames used."""
    case, seed, duration_s = job[:3]
    sc = case_scenario(case, seed, duration_s, envelope=job[3] if len(job) > 3 else None)
    rig = build_rig(sc, with_virtual=True)
    cfg = SupervisorConfig()
    n = sc.frames
    z = np.full((n, 2, len(SIGNALS)), np.nan)
    zv = np.full((n, len(SIGNALS)), np.nan)
    ready = np.zeros(n, dtype=bool)
    amb = np.full((n, len(ENVELOPE_READINGS)), np.nan)
    for k in range(n):
        fr = rig.step()
        for c in range(2):
            z[k, c] = [fr.sensors[c].values.get(s, np.nan) for s in SIGNALS]
        amb[k] = [fr.sensors[0].values.get(s, np.nan) for s in ENVELOPE_READINGS]
        v = fr.virtual
        if v is not None and v.status in cfg.virtual_ready_status:
            zv[k] = [v.values.get(s, np.nan) for s in SIGNALS]
            ready[k] = True
    first = int(np.argmax(ready)) if ready.any() else n
    use = np.zeros(n, dtype=bool)
    use[first + round(WARMUP_S * sc.frame_rate_hz):] = True
    use &= ready
    env = {s: (float(np.nanmin(amb[use, i])), float(np.nanmax(amb[use, i])))
           for i, s in enumerate(ENVELOPE_READINGS) if np.isfinite(amb[use, i]).any()}
    return {"case": case, "seed": seed, "z": z[use], "zv": zv[use], "frames": int(use.sum()),
            "envelope": env,
            "full_load": dict(rig.plant.full_load), "sigmas": {
                s: sc.sensors.sigma(s) for s in SIGNALS}, "rate": sc.frame_rate_hz}


def calibrate(seeds: list[int], duration_s: float, workers: int = 2,
              cases: tuple[str, ...] = tuple(CASES), envelope: Envelope | None = None,
              ) -> tuple[Thresholds, dict[str, Any]]:
    """Run the campaign (cases x seeds) and derive the thresholds; with ``envelope`` the
    cases are ``envelope`` cases drawn from it, one per seed. The thresholds file records
    the envelope the frames used actually covered."""
    if envelope is not None:
        cases = (ENVELOPE_CASE,)
    jobs: list[Any] = [(case, seed, duration_s, envelope or Envelope())
                       for case in cases for seed in seeds]
    if workers > 1 and len(jobs) > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            runs = list(pool.map(run_case, jobs))
    else:
        runs = [run_case(j) for j in jobs]
    th, report = derive(runs)
    covered = {s: (min(r["envelope"][s][0] for r in runs if s in r["envelope"]),
                   max(r["envelope"][s][1] for r in runs if s in r["envelope"]))
               for s in ENVELOPE_READINGS if any(s in r["envelope"] for r in runs)}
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
    if envelope is not None:
        meta["envelope_drawn"] = {k: (list(v) if isinstance(v, tuple) else v)
                                  for k, v in dataclasses.asdict(envelope).items()}
    return dataclasses.replace(th, meta=meta, envelope=covered), report


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seeds", type=int, default=3,
                        help="seeds per case (seeds BASE..BASE+N-1 are used and recorded)")
    parser.add_argument("--base-seed", type=int, default=BASE_SEED)
    parser.add_argument("--duration", type=float, default=45.0, help="seconds per case")
    parser.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    parser.add_argument("--envelope", action="store_true",
                        help="draw one fault-free case per seed from the operating envelope "
                        "(t0 240-320 K, p0 85-105 kPa, load 10-100 %%, deterioration up to "
                        "4 %%) instead of the fixed cases")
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
    th, report = calibrate(seeds, args.duration, args.workers,
                           envelope=Envelope() if args.envelope else None)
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
    cases = ENVELOPE_CASE if args.envelope else ", ".join(CASES)
    print(f"{report['frames']} frames ({report['hours']:.3f} h) from cases {cases} "
          f"x seeds {seeds}; replay: {sum(report['replay_confirmed'].values())} faults "
          f"confirmed; modelled false alarms {report['false_alarms_per_engine_hour']:.2e} "
          f"per engine-hour; {time.monotonic() - t0:.0f} s")
    print("envelope covered: " + ", ".join(f"{k} {lo:.6g}..{hi:.6g}"
                                           for k, (lo, hi) in th.envelope.items()))
    print(f"wrote {out}")
    return 0

"""``duallane calibrate``: run the fault-free campaign and write the thresholds file.

The cases come from the campaign engine (:mod:`instruments.campaign`): a campaign spec
(default ``campaigns/calibration.toml``, fault-free cases drawn from the operating envelope)
generates them into ``DATA/cases/``, and they run on the campaign's executor (local worker
processes or a Dask cluster), each on the in-process rig with plant, lanes and virtual
sensor and no supervisor, so nothing reconfigures the tuner. Per case the frames used (after
the virtual sensor's settle time) are kept in ``DATA/frames/<case>.npz``: the residual
e = z - z_v of both channels, the virtual values and the envelope readings (t0, p0, pe), at
the full frame rate, so a different sigma_a model is refitted from them without running the
engine again (:func:`load_runs`). Rerunning the command runs only the cases not stored yet.
The readings go to :func:`supervisor.calibrate.derive` (documented there and in
docs/diagnosis.md).
"""

from __future__ import annotations

import argparse
import time
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from bus.errors import UserError
from bus.signals import SIGNALS
from deploy.rig.inprocess import build_rig
from instruments.campaign.execute import case_job, execute, finished, read_results
from instruments.campaign.generate import generate, write_cases
from instruments.campaign.spec import CampaignSpec, load_spec
from plant.scenario import scenario_from_table
from supervisor.calibrate import MARGIN, TAU_MAX_RATIO, TAU_MIN_FLOOR, WARMUP_S, derive
from supervisor.config import (
    DEFAULT_THRESHOLDS_PATH,
    ENVELOPE_READINGS,
    SupervisorConfig,
    Thresholds,
    thresholds_to_toml,
)

DEFAULT_SPEC = Path(__file__).resolve().parents[1] / "campaigns" / "calibration.toml"
DEFAULT_DATA = Path("runs") / "calibration"
FRAMES = "frames"
ROW_VERSION = 101
"""Version of a calibration row (and its frames file); other versions run again."""


def calibration_case(job: dict[str, Any]) -> dict[str, Any]:
    """Run one fault-free case (a campaign task): the frames used, as arrays, in ``arrays``.

    Frames used: the virtual estimate ready, from ``WARMUP_S`` after it was first ready.
    ``e`` (frames, 2, signals) = z - z_v per channel, ``zv`` (frames, signals), ``amb``
    (frames, 3) = t0, p0, pe, ``k`` the frame index; float32 except ``k``.
    """
    t_wall = time.perf_counter()
    sc = scenario_from_table(tomllib.loads(job["toml"]), f"{job['name']}.toml")
    plant_fmu = None
    if job.get("plant_fmu"):  # (FMU, map): the plant's engine (checked again in the worker)
        from plant.fmu import open_fmu_plant

        plant_fmu = open_fmu_plant(*job["plant_fmu"])
    rig = build_rig(sc, with_virtual=True, plant_fmu=plant_fmu)
    ready_status = SupervisorConfig().virtual_ready_status
    n = sc.frames
    z = np.full((n, 2, len(SIGNALS)), np.nan)
    zv = np.full((n, len(SIGNALS)), np.nan)
    amb = np.full((n, len(ENVELOPE_READINGS)), np.nan)
    ready = np.zeros(n, dtype=bool)
    for k in range(n):
        fr = rig.step()
        for c in range(2):
            vals = fr.sensors[c].values
            z[k, c] = [vals.get(s, np.nan) for s in SIGNALS]
        vals = fr.sensors[0].values
        amb[k] = [vals.get(s, np.nan) for s in ENVELOPE_READINGS]
        v = fr.virtual
        if v is not None and v.status in ready_status:
            zv[k] = [v.values.get(s, np.nan) for s in SIGNALS]
            ready[k] = True
    use = settled(ready, round(WARMUP_S * sc.frame_rate_hz))
    arrays = {"e": (z[use] - zv[use][:, None, :]).astype(np.float32),
              "zv": zv[use].astype(np.float32), "amb": amb[use].astype(np.float32),
              "k": np.flatnonzero(use).astype(np.int32)}
    return {"name": job["name"], "sha": job["sha"], "row_v": ROW_VERSION, "resettled": True,
            "index": job["info"].get("index", -1), "frames": int(use.sum()),
            "rate": sc.frame_rate_hz, "sim_s": sc.duration_s,
            "full_load": {s: float(v) for s, v in rig.plant.full_load.items()},
            "sigmas": {s: sc.sensors.sigma(s) for s in SIGNALS},
            "wall_s": round(time.perf_counter() - t_wall, 3), "arrays": arrays}


def settled(ready: np.ndarray, warm: int) -> np.ndarray:
    """Frames the supervisor judges with the analytical residual: the estimate usable, and
    at least ``warm`` frames since it (last) became usable (the supervisor restarts its
    settle time after every dropout)."""
    start = np.flatnonzero(ready & ~np.r_[False, ready[:-1]])  # first frame of each run
    since = np.arange(len(ready)) - np.maximum.accumulate(
        np.where(np.isin(np.arange(len(ready)), start), np.arange(len(ready)), 0))
    return ready & (since >= warm)


def _resettle(k: np.ndarray, warm: int) -> np.ndarray:
    """For rows stored with only the first settle time cut: frames within ``warm`` after a
    gap in ``k`` (the estimate came back after a dropout) are left out as well."""
    gap = np.r_[False, np.diff(k) > 1]
    starts = np.where(gap, k, -(10 ** 9))
    return k >= np.maximum.accumulate(starts) + warm


def engine_held(run: dict[str, Any], npt_rated_rpm: float = 7500.0) -> bool:
    """Whether the lanes held the engine (the measured power-turbine speed stayed above half
    its rated value): a case they could not hold (a flameout on a cold day after a large
    load step) is a control limit, not a calibration case."""
    j = SIGNALS.index("npt")
    npt = run["zv"][:, j] + run["e"][:, :, j].mean(axis=1)
    return bool(len(npt) == 0 or np.nanmin(npt) >= 0.5 * npt_rated_rpm)


def _store(data: Path) -> Callable[[dict[str, Any]], dict[str, Any]]:
    """The campaign executor's ``store``: a row's arrays to ``DATA/frames/<case>.npz``."""
    d = data / FRAMES
    d.mkdir(parents=True, exist_ok=True)

    def store(row: dict[str, Any]) -> dict[str, Any]:
        arrays = row.pop("arrays")
        tmp = d / f"{row['name']}.tmp.npz"
        np.savez(tmp, **arrays)
        tmp.replace(d / f"{row['name']}.npz")  # the row is written only after its frames
        return row

    return store


def load_runs(data: Path, jobs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The stored runs of ``jobs`` (rows with their frames), in case order; a job without a
    finished row or frames file is left out."""
    rows = read_results(data)
    runs = []
    for j in jobs:
        p = data / FRAMES / f"{j['name']}.npz"
        if not (finished(rows, j, ROW_VERSION) and p.exists()):
            continue
        with np.load(p) as f:
            run = {**rows[j["name"]], **{k: f[k] for k in f.files}}
        if not run.get("resettled"):
            keep = _resettle(run["k"], round(WARMUP_S * run["rate"]))
            run.update({a: run[a][keep] for a in ("e", "zv", "amb", "k")},
                       frames=int(keep.sum()))
        runs.append(run)
    return runs


def run_envelope(runs: list[dict[str, Any]]) -> dict[str, tuple[float, float]]:
    """Lowest and highest envelope reading (t0, p0, pe) over the frames used."""
    env = {}
    for i, s in enumerate(ENVELOPE_READINGS):
        vals = [r["amb"][:, i] for r in runs if len(r["amb"])]
        x = np.concatenate(vals) if vals else np.array([])
        x = x[np.isfinite(x)]
        if len(x):
            env[s] = (float(f"{np.min(x):.6g}"), float(f"{np.max(x):.6g}"))  # as written
    return env


def calibrate(spec: CampaignSpec, data: Path, n_cases: int | None = None,
              workers: int | None = 2, scheduler: str | None = None,
              plant_fmu: Any = None) -> tuple[Thresholds, dict[str, Any]]:
    """Run the spec's cases not stored in ``data`` yet, then derive the thresholds from all
    stored cases of the first ``n_cases``. The file records the envelope drawn (the spec's)
    and the one the frames used covered. ``plant_fmu``: a :class:`plant.fmu.FmuPlant` as the
    plant's engine (docs/running.md "Your own engine"); its cases are stored apart from the
    built-in engine's (their ``sha`` covers the FMU and the map)."""
    data.mkdir(parents=True, exist_ok=True)
    cases = generate(spec, n_cases)
    if any(c.fault_class != "fault_free" for c in cases):
        raise UserError(f"{spec.path}: faults: expected only the fault_free class "
                        "for a calibration")
    write_cases(cases, data)
    jobs = [case_job(c) for c in cases]
    if plant_fmu is not None:
        jobs = [_fmu_job(j, plant_fmu) for j in jobs]
    session = execute(jobs, data, workers=workers, scheduler=scheduler,
                      task=calibration_case, store=_store(data), row_version=ROW_VERSION)
    runs = load_runs(data, jobs)
    if session.get("interrupted"):
        raise KeyboardInterrupt
    if len(runs) < len(jobs):
        raise UserError(f"{data}: {len(jobs) - len(runs)} of {len(jobs)} cases have no "
                        "stored frames; rerun to complete them")
    limit = [r["name"] for r in runs if not engine_held(r)]
    runs = [r for r in runs if r["name"] not in limit]
    th, report = derive(runs)
    env = run_envelope(runs)
    a, ld = spec.ambient, spec.load
    meta = {
        "generated_by": "duallane calibrate",
        "generated_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "spec": Path(spec.path).name, "spec_seed": spec.seed, "cases": len(runs),
        "control_limit_cases": limit,
        "duration_s": spec.duration_s, "frames": report["frames"],
        "hours": round(report["hours"], 4),
        "margin": MARGIN, "tau_min_floor": TAU_MIN_FLOOR, "tau_max_ratio": TAU_MAX_RATIO,
        "warmup_s": WARMUP_S,
        **({"plant_fmu": Path(plant_fmu.fmu_path).name} if plant_fmu is not None else {}),
        "false_alarms_per_engine_hour": report["false_alarms_per_engine_hour"],
        "replay_faults_confirmed": sum(report["replay_confirmed"].values()),
        "envelope_drawn": {"t0_k": list(a.t0_k), "p0_kpa": list(a.p0_kpa),
                           "load_frac": [ld.min_frac, ld.max_frac],
                           "capability_cap": ld.capability_cap,
                           **{f"loss_pct_{p}": list(v) for p, v in spec.deterioration.items()}},
        "stats": {s: {k: (round(v, 6) if isinstance(v, float) else v)
                      for k, v in st.items()} for s, st in report["stats"].items()},
    }
    report["session"] = session
    return Thresholds(signals=th.signals, settle_s=th.settle_s, envelope=env, meta=meta), report


def _fmu_job(job: dict[str, Any], plant_fmu: Any) -> dict[str, Any]:
    """``job`` run with the FMU as the plant's engine: its scenario checked against the map
    now (a health the map cannot pass is refused before anything runs), its ``sha`` made
    from the case, the FMU's bytes and the map's text."""
    import hashlib

    plant_fmu.check_scenario(scenario_from_table(tomllib.loads(job["toml"]),
                                                 f"{job['name']}.toml"))
    h = hashlib.sha256(job["sha"].encode())
    h.update(Path(plant_fmu.fmu_path).read_bytes())
    h.update(Path(plant_fmu.map_path).read_bytes())
    return {**job, "sha": h.hexdigest()[:16],
            "plant_fmu": (plant_fmu.fmu_path, plant_fmu.map_path)}


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("spec", nargs="?", default=str(DEFAULT_SPEC),
                        help="campaign spec of fault-free cases (default "
                        "campaigns/calibration.toml)")
    parser.add_argument("--data", default=str(DEFAULT_DATA),
                        help="directory for the cases, their rows and frames (resumable; "
                        "default runs/calibration)")
    parser.add_argument("--cases", type=int, default=None, metavar="N",
                        help="the first N cases of the spec (default its n_cases)")
    parser.add_argument("--workers", type=int, default=2, help="local processes (default 2)")
    parser.add_argument("--scheduler", default=None, metavar="ADDR",
                        help="a running Dask scheduler instead of local workers")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--out", default=None, metavar="FILE",
                       help="thresholds file to write (default DATA/thresholds.toml)")
    where.add_argument("--install", action="store_true",
                       help="write the shipped supervisor/thresholds.toml, which every run "
                       "reads by default (then commit it)")
    from deploy.rig.build import add_fmu_arguments

    add_fmu_arguments(parser)  # calibrate against an FMU plant (model-plant mismatch)


def thresholds_out(args: argparse.Namespace) -> Path:
    """Where the thresholds go: ``--out FILE``; the shipped file with ``--install``; else
    ``DATA/thresholds.toml`` beside the calibration's cases, so that a calibration never
    replaces the thresholds every run reads unless asked."""
    if getattr(args, "install", False):
        return Path(DEFAULT_THRESHOLDS_PATH)
    if getattr(args, "out", None):
        return Path(args.out)
    return Path(args.data) / "thresholds.toml"


def main(args: argparse.Namespace) -> int:
    if args.cases is not None and args.cases < 1:
        raise UserError(f"--cases: expected an integer >= 1, got {args.cases}")
    if args.workers < 1:
        raise UserError(f"--workers: expected an integer >= 1, got {args.workers}")
    out = thresholds_out(args)
    if out.exists() and out.is_dir():
        raise UserError(f"--out: {out} is a directory")
    if not out.parent.is_dir() and out.parent != Path(args.data):
        raise UserError(f"--out: folder {out.parent} does not exist")
    spec = load_spec(args.spec)
    from deploy.rig.build import fmu_from_args

    plant_fmu = fmu_from_args(args)
    t0 = time.monotonic()
    th, report = calibrate(spec, Path(args.data), args.cases, args.workers, args.scheduler,
                           plant_fmu=plant_fmu)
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
    print(f"{report['frames']} frames ({report['hours']:.3f} h) from {th.meta['cases']} "
          f"cases of {args.spec} ({report['session']['cases_run']} run now); replay: "
          f"{sum(report['replay_confirmed'].values())} faults confirmed; modelled false "
          f"alarms {report['false_alarms_per_engine_hour']:.2e} per engine-hour; "
          f"{time.monotonic() - t0:.0f} s")
    print("envelope covered: " + ", ".join(f"{k} {lo:.6g}..{hi:.6g}"
                                           for k, (lo, hi) in th.envelope.items()))
    print(f"wrote {out}" + ("" if args.install or args.out else
                            " (use it: a scenario's [supervisor] thresholds = PATH; "
                            "--install writes the shipped supervisor/thresholds.toml)"))
    return 0

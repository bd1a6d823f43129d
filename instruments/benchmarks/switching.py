"""``duallane bench switching --trials N --kills M``: fault onset to the new lane's command.

Two kinds of trial, both timed with the supervisor's fault timing chain
(:func:`supervisor.timing.fault_timing`):

- **sensor trials** (``--trials``): a hard bias on the active lane's own channel (channel 1,
  lane A) of a random signal, random sign and random size (5-15 % of the full-load value),
  at a random frame 1-3 s after the supervisor's settling time (``settle_s`` of the
  thresholds file: before it the virtual sensor is not used). Chain: onset -> first residual
  crossing -> confirmed -> isolated -> decision (the assignment with the new epoch) -> new
  lane's command applied by the plant, against the critical time. In process by default
  (fast, deterministic); ``--mode lockstep|realtime`` runs them as five processes.
- **actuator trials** (``--actuator-trials N``: N of each): ``driver_open`` on the active
  lane's coil (lane A) at a random frame 2-4 s into the run (chain: onset -> the supervisor's
  ``actuator_fault`` (class ``driver``) -> decision -> lane B's command applied, against the
  critical time, and the fuel step at the switch, which must be <= 0.5 %); and ``stuck`` (the
  valve holds): an ``actuator_fault`` of class ``valve`` and no lane switch. Same modes as
  the sensor trials.
- **kill trials** (``--kills``): a realtime five-process run in which the active lane's node
  process gets SIGKILL at a random frame (2-4 s into the run). Chain: kill -> the
  supervisor's ``lane_fault`` (stopped) -> decision -> the other lane's command applied, in
  frames and in wall time from the kill.

For each switch, the fuel step: the change of the plant's fuel demand between the last frame
on the old lane and the first on the new one. ``--out FILE`` writes JSON and, next to it,
a PNG of the distributions (``--png`` to choose the file). The trials themselves are
:mod:`instruments.benchmarks.switching_trials`; this module draws them, sums them up and
shows them.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from bus.errors import UserError
from deploy.priority import add_priority_argument
from instruments.benchmarks import (
    machine,
    png_path,
    print_table,
    workdir,
    write_json,
)
from instruments.benchmarks.switching_trials import (
    ACTUATOR_ONSET_S,
    FUEL_STEP_MAX_PCT,
    actuator_trial,
    draw_fault,
    kill_trial,
    sensor_trial,
)

SENSOR_MODES = ("inprocess", "lockstep", "realtime")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--trials", type=int, default=None,
                        help="sensor-fault trials (default 10, --quick 1)")
    parser.add_argument("--kills", type=int, default=None,
                        help="trials killing the active lane's process (default 3, --quick 1)")
    parser.add_argument("--actuator-trials", type=int, default=None,
                        help="actuator trials of each kind, driver_open on the active lane "
                             "and stuck (default 10, --quick 1)")
    parser.add_argument("--mode", choices=SENSOR_MODES, default="inprocess",
                        help="how sensor trials run (default inprocess; kills are realtime)")
    parser.add_argument("--rate", type=float, default=100.0, help="frame rate [Hz] (default 100)")
    parser.add_argument("--seed", type=int, default=1, help="draws of the trials (default 1)")
    parser.add_argument("--png", default=None, help="histogram file (default: --out's .png)")
    add_priority_argument(parser)
    parser.add_argument("--keep", default=None, metavar="DIR",
                        help="keep the runs' outputs in DIR (default: a temporary folder)")


def summarize_actuator(trials: list[dict[str, Any]]) -> dict[str, Any]:
    """Per kind: trials, verdicts ok, alarms, switches; for driver_open the chain's stats."""
    out: dict[str, Any] = {}
    for kind in ("driver_open", "stuck"):
        ts = [t for t in trials if t["kind"] == kind]
        row: dict[str, Any] = {"trials": len(ts), "ok": sum(1 for t in ts if t.get("ok")),
                               "alarmed": sum(1 for t in ts if t.get("found_class")),
                               "switched": sum(1 for t in ts if t.get("switches"))}
        for name in ("found_ms", "decision_ms", "applied_ms", "applied_wall_ms"):
            row[name] = stats([t[name] for t in ts if t.get(name) is not None])
        row["fuel_step_pct"] = stats([t["fuel_step"]["pct"] for t in ts if t.get("fuel_step")])
        out[kind] = row
    return out


def stats(values: list[float]) -> dict[str, float] | None:
    if not values:
        return None
    a = np.asarray(values, dtype=float)
    return {"n": len(a), "mean": float(a.mean()), "min": float(a.min()),
            "p50": float(np.median(a)), "max": float(a.max())}


def summarize(trials: list[dict[str, Any]], steps: tuple[str, ...]) -> dict[str, Any]:
    # a trial whose rig had a lane fault before the fault or kill (it missed real time) does
    # not time the chain: the supervisor had already left the lane, or latched the other one
    timed = [t for t in trials if not t.get("lane_faults_before")]

    def vals(name: str) -> list[float]:
        return [t[name] for t in timed if t.get(name) is not None]

    out: dict[str, Any] = {"trials": len(trials), "timed": len(timed),
                           "switched": sum(1 for t in timed if t.get("switched"))}
    for s in steps:
        out[f"{s}_ms"] = stats(vals(f"{s}_ms"))
    out["applied_wall_ms"] = stats(vals("applied_wall_ms"))
    out["fuel_step_pct"] = stats([t["fuel_step"]["pct"] for t in timed if t.get("fuel_step")])
    out["new_lane_vs_onset_pct"] = stats([t["fuel_step"]["vs_onset_pct"] for t in timed
                                          if t.get("fuel_step")
                                          and "vs_onset_pct" in t["fuel_step"]])
    crit = next((t["critical_time_s"] for t in trials if t.get("critical_time_s")), None)
    out["critical_time_s"] = crit
    out["command_deadline_ms"] = next((t["command_deadline_ms"] for t in trials
                                       if "command_deadline_ms" in t), None)
    if crit is not None:
        out["within_critical_time"] = sum(1 for v in vals("applied_ms") if v <= crit * 1e3 + 1e-6)
    return out


SENSOR_STEPS = ("first_crossing", "confirmed", "isolated", "decision", "applied")
KILL_STEPS = ("detected", "decision", "applied")


def run(trials: int, kills: int, mode: str, rate_hz: float, seed: int, keep: str | None,
        priority: str = "fifo", actuator_trials: int = 0) -> dict[str, Any]:
    from supervisor.config import load_thresholds

    settle_s = load_thresholds().settle_s
    rng = np.random.default_rng(seed)
    with workdir(keep) as folder:
        sensor = [sensor_trial(i, draw_fault(rng, settle_s, rate_hz), mode, rate_hz, folder,
                               seed * 1000 + i, priority) for i in range(trials)]
        killed = [kill_trial(i, rng, rate_hz, folder, priority) for i in range(kills)]
        actuator = []
        for i in range(actuator_trials):
            for kind in ("driver_open", "stuck"):
                start = round(round(rng.uniform(*ACTUATOR_ONSET_S) * rate_hz) / rate_hz, 6)
                actuator.append(actuator_trial(i, kind, start, mode, rate_hz, folder,
                                               seed * 1000 + 500 + i, priority))
    return {"benchmark": "switching", "mode": mode, "rate_hz": rate_hz, "seed": seed,
            "priority": priority,
            "settle_s": settle_s, "machine": machine(),
            "sensor_trials": sensor, "kill_trials": killed, "actuator_trials": actuator,
            "summary": {"sensor": summarize(sensor, SENSOR_STEPS),
                        "kill": summarize(killed, KILL_STEPS),
                        "actuator": summarize_actuator(actuator)}}


def plot(res: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    crit = (res["summary"]["sensor"].get("critical_time_s")
            or res["summary"]["kill"].get("critical_time_s"))
    for ax, trials, steps, title in (
            (axes[0], res["sensor_trials"], SENSOR_STEPS, "sensor fault: onset -> step"),
            (axes[1], res["kill_trials"], KILL_STEPS, "lane killed: kill -> step")):
        for step in steps:
            v = [t[f"{step}_ms"] for t in trials if t.get(f"{step}_ms") is not None]
            if v:
                ax.plot(sorted(v), np.arange(1, len(v) + 1) / len(v), drawstyle="steps-post",
                        marker=".", label=step)
        if crit:
            ax.axvline(crit * 1e3, color="k", ls="--", lw=1, label="critical time")
        ax.set(title=title, xlabel="ms (frames / rate)", ylabel="fraction of trials")
        _legend_or_none(ax)
    switches = [t["fuel_step"] for t in res["sensor_trials"] + res["kill_trials"]
                if t.get("fuel_step")]
    for name, label in (("pct", "step at the switch"), ("vs_onset_pct", "new lane vs before")):
        v = [f[name] for f in switches if name in f]
        if v:
            axes[2].hist(v, bins=max(5, len(v) // 2), histtype="step", label=label)
    axes[2].set(title="fuel demand at the switch", xlabel="% of the demand before",
                ylabel="switches")
    _legend_or_none(axes[2])
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _legend_or_none(ax: Any) -> None:
    """A legend, or "no trials" on a panel with nothing drawn (``--trials 0``)."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    else:
        ax.text(0.5, 0.5, "no trials", ha="center", va="center", transform=ax.transAxes)


def _fmt(d: dict[str, float] | None) -> str:
    return "-" if d is None else (f"p50 {d['p50']:.1f}  mean {d['mean']:.1f}  "
                                  f"min {d['min']:.1f}  max {d['max']:.1f}  (n={d['n']})")


def main(args: argparse.Namespace) -> int:
    trials = args.trials if args.trials is not None else (1 if args.quick else 10)
    kills = args.kills if args.kills is not None else (1 if args.quick else 3)
    act = (args.actuator_trials if args.actuator_trials is not None
           else (1 if args.quick else 10))
    if (not 0 <= trials <= 200 or not 0 <= kills <= 50 or not 0 <= act <= 200
            or trials + kills + act == 0):
        raise UserError("--trials 0..200, --kills 0..50 and --actuator-trials 0..200, not all "
                        f"0; got {trials}, {kills}, {act}")
    if not 10.0 <= args.rate <= 1000.0:
        raise UserError(f"--rate: expected 10..1000 Hz, got {args.rate}")
    png = png_path(args)
    res = run(trials, kills, args.mode, args.rate, args.seed, args.keep, args.priority, act)
    s, kk = res["summary"]["sensor"], res["summary"]["kill"]
    crit = s.get("critical_time_s") or kk.get("critical_time_s")
    rows = _chain_rows("sensor trials: switched to B", args.mode, "onset", SENSOR_STEPS, s)
    rows += _chain_rows("kill trials: switched", "realtime", "kill", KILL_STEPS, kk)
    rows += _actuator_rows(res["summary"]["actuator"], args.mode)
    rows += [("  supervisor's lane command deadline", "-" if kk["command_deadline_ms"] is None
              else f"{kk['command_deadline_ms']:.0f} ms"),
             ("critical time", "-" if crit is None else f"{crit * 1e3:.0f} ms")]
    print_table(f"bench switching: {args.rate:g} Hz, seed {args.seed}; machine "
                f"{res['machine']}", rows)
    print("\nper trial:")
    for t in res["sensor_trials"]:
        print(f"  sensor {t['trial']:>2}: {t['signal']:>4} {t['value_pct']:+6.2f} % at "
              f"{t['start_s']:.2f} s: {t.get('isolated_state') or '-':>4}, switched "
              f"{'yes' if t.get('switched') else 'no '}, applied {_ms(t.get('applied_ms'))}"
              f", fuel step {_pct(t.get('fuel_step'))}{_why(t)}")
    for t in res["kill_trials"]:
        print(f"  kill   {t['trial']:>2}: lane {t.get('killed_lane', '-')} at frame "
              f"{t.get('kill_frame', '-')}: switched {'yes' if t.get('switched') else 'no '}"
              f", detected {_ms(t.get('detected_ms'))}, applied {_ms(t.get('applied_ms'))}"
              f" (wall {_ms(t.get('applied_wall_ms'))}), fuel step {_pct(t.get('fuel_step'))}"
              f"{_why(t)}")
    for t in res["actuator_trials"]:
        print(f"  actuator {t['trial']:>2}: {t['kind']:>11} at {t['start_s']:.2f} s: found "
              f"{t.get('found_class') or '-'} {t.get('found_lane') or ''} "
              f"{_ms(t.get('found_ms'))}, switches {t.get('switches', '-')}"
              + (f", applied {_ms(t.get('applied_ms'))}, fuel step {_pct(t.get('fuel_step'))}"
                 if t["kind"] == "driver_open" else "")
              + f": {'ok' if t.get('ok') else 'NOT ok'}{_why(t)}")
    write_json(res, args.out)
    if png is not None:
        plot(res, png)
        print(f"histogram: {png}")
    return 0


def _chain_rows(title: str, mode: str, start: str, steps: tuple[str, ...],
                summary: dict[str, Any]) -> list[tuple[str, Any]]:
    """The table rows of one kind of trial: the chain from ``start`` (onset or kill)."""
    x = summary
    return [(title, f"{x['switched']} of {x['timed']} timed, {x['trials']} run ({mode})"),
            *((f"  {start} -> {step}", _fmt(x[f"{step}_ms"])) for step in steps),
            (f"  {start} -> applied (wall)", _fmt(x["applied_wall_ms"])),
            ("  fuel step at the switch [%]", _fmt(x["fuel_step_pct"])),
            (f"  new lane's fuel vs before {start} [%]", _fmt(x["new_lane_vs_onset_pct"])),
            ("  within the critical time", f"{x.get('within_critical_time', '-')} of "
                                           f"{x['timed']}")]


def _actuator_rows(summary: dict[str, Any], mode: str) -> list[tuple[str, Any]]:
    """The table rows of the actuator trials."""
    d, s = summary["driver_open"], summary["stuck"]
    if not d["trials"] and not s["trials"]:
        return []
    return [("actuator trials: driver_open on lane A",
             f"{d['ok']} of {d['trials']} switched and applied in the critical time with a fuel "
             f"step <= {FUEL_STEP_MAX_PCT} % ({mode})"),
            ("  onset -> actuator_fault", _fmt(d["found_ms"])),
            ("  onset -> applied", _fmt(d["applied_ms"])),
            ("  onset -> applied (wall)", _fmt(d["applied_wall_ms"])),
            ("  fuel step at the switch [%]", _fmt(d["fuel_step_pct"])),
            ("actuator trials: stuck valve",
             f"{s['ok']} of {s['trials']} alarmed (valve) without a switch; switched "
             f"{s['switched']}"),
            ("  onset -> actuator_fault", _fmt(s["found_ms"]))]


def _ms(x: float | None) -> str:
    return "-" if x is None else f"{x:.0f} ms"


def _pct(step: dict[str, float] | None) -> str:
    return "-" if not step else f"{step['pct']:+.2f} %"


def _why(t: dict[str, Any]) -> str:
    return f" ({t['why']})" if t.get("why") else ""

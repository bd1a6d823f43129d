"""Calibrate the sequential test's threshold on the fault-free campaigns.

``python -m instruments.calibrate_sequential [SPEC ...] [--cases N] [--margin M] [--check]``

The sequential test (``supervisor.sequential``) reads only the difference of a signal's two
hardware channels. In a fault-free case that difference is the channels' noise and nothing
else: the two channels share the true value, the dead time and the lag
(``plant.sensors.SensorBank``), so z1 - z2 = v1 - v2 frame for frame, whatever the engine,
the ambient, the load or the model do. So the difference sequences of a fault-free campaign
are its cases' noise streams, drawn here from each case's own seed exactly as the plant draws
them, without running the engine: the whole of ``campaigns/acceptance_fault_free.toml`` (900
cases, 10 engine-hours) and ``campaigns/calibration.toml`` (480 cases, 12 engine-hours) in
about a minute. ``--check`` first runs one case of the first spec on the in-process rig and
checks that its recorded channel differences are the drawn ones.

Per signal it reports the largest CUSUM decision function max(g+, g-) over every frame
(the Lindley recursion g_k = max(0, g_{k-1} + s_k), vectorised as S_k - min(0, min_j<=k S_j)
over the running sum S of the log-likelihood increments s, B&N eq. 2.2.11), the alarms at the
configured threshold, and the threshold the rule gives:

    h = max(h_ARL, margin * max g)

with h_ARL the threshold whose one-sided false-alarm run length (Siegmund) puts the test's
rate over 6 signals x 2 sides at :data:`BUDGET_PER_H` false alarms per engine-hour.
"""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any

import numpy as np

from bus.keys import REL
from bus.signals import SIGNALS
from supervisor.config import SequentialConfig, load_thresholds
from supervisor.sequential import arl, threshold_for_arl

DEFAULT_SPECS = ("campaigns/acceptance_fault_free.toml", "campaigns/calibration.toml")
BUDGET_PER_H = 2e-6
"""The sequential test's share of the false-alarm budget [per engine-hour, all signals]: a
hundredth of the residual logic's 1.6e-4 (docs/diagnosis.md)."""
MARGIN = 1.25


def noise_differences(table: dict[str, Any], name: str) -> np.ndarray:
    """A case's channel differences z1 - z2 of the six signals for every frame (frames x 6)
    when it is fault-free: its sensor bank's noise (and any fixed calibration bias)."""
    from plant.scenario import scenario_from_table
    from plant.sensors import NOISE_BLOCK_FRAMES, SensorBank

    sc = scenario_from_table(table, name)
    dt = 1.0 / sc.frame_rate_hz
    bank = SensorBank(sc.sensors, dt, sc.seed)
    frames = round(sc.duration_s * sc.frame_rate_hz) + 1
    blocks = -(-frames // NOISE_BLOCK_FRAMES)
    n = len(SIGNALS)
    out = []
    for _ in range(blocks):
        v = [rng.standard_normal((NOISE_BLOCK_FRAMES, bank._n_elem)) @ bank._w
             for rng in bank._rng]
        out.append(v[0][:, :n] - v[1][:, :n])
    bias = np.array(bank._bias[0][:n]) - np.array(bank._bias[1][:n])
    return np.concatenate(out)[:frames] + bias


def cusum_max(x: np.ndarray, nu: float) -> tuple[float, np.ndarray]:
    """The largest two-sided CUSUM decision function over ``x`` (one column per signal,
    unit-variance samples), and its per-column maxima."""
    half = 0.5 * nu * nu
    tops = []
    for s in (nu * x - half, -nu * x - half):
        run = np.cumsum(s, axis=0)
        g = run - np.minimum(np.minimum.accumulate(run, axis=0), 0.0)
        tops.append(g.max(axis=0))
    top = np.maximum(tops[0], tops[1])
    return float(top.max()), top


def alarms(x: np.ndarray, nu: float, h: float) -> int:
    """Alarm episodes (runs of frames with max(g+, g-) >= h) over all columns of ``x``."""
    half = 0.5 * nu * nu
    count = 0
    for col in range(x.shape[1]):
        gp = gn = 0.0
        on = False
        for v in x[:, col]:
            gp = max(0.0, gp + nu * v - half)
            gn = max(0.0, gn - nu * v - half)
            a = gp >= h or gn >= h
            count += a and not on
            on = a
    return count


def check_against_rig(table: dict[str, Any], name: str, seconds: float = 5.0) -> float:
    """The largest |recorded z1 - z2 - drawn difference| over the first ``seconds`` of a
    fault-free case run on the in-process rig (0 up to rounding)."""
    from deploy.api import run
    from plant.scenario import scenario_from_table

    t = dict(table, duration_s=seconds)
    res = run(scenario_from_table(t, name))
    d = noise_differences(t, name)
    worst = 0.0
    for j, s in enumerate(SIGNALS):
        z1 = np.asarray(res.series(REL.sensors(1), f"values.{s}"))
        z2 = np.asarray(res.series(REL.sensors(2), f"values.{s}"))
        m = min(len(z1), len(d))
        worst = max(worst, float(np.max(np.abs((z1 - z2)[:m] - d[:m, j]))))
    return worst


def main(argv: list[str] | None = None) -> int:
    from instruments.campaign.generate import generate
    from instruments.campaign.spec import load_spec

    ap = argparse.ArgumentParser(prog="python -m instruments.calibrate_sequential",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("specs", nargs="*", default=list(DEFAULT_SPECS))
    ap.add_argument("--cases", type=int, default=None, help="the first N cases of each spec")
    ap.add_argument("--margin", type=float, default=MARGIN)
    ap.add_argument("--check", action="store_true",
                    help="first check the drawn differences against one rig run")
    args = ap.parse_args(argv)
    cfg = SequentialConfig()
    nu = cfg.shift_sigma / math.sqrt(2.0)
    th = load_thresholds()
    scale = np.array([1.0 / (math.sqrt(2.0) * th.signals[s].sigma) for s in SIGNALS])
    top = np.zeros(len(SIGNALS))
    frames = 0
    hours = 0.0
    n_alarms = 0
    for path in args.specs:
        spec = load_spec(path)
        cases = [c for c in generate(spec, args.cases) if c.fault_class == "fault_free"]
        if args.check and path == args.specs[0] and cases:
            err = check_against_rig(cases[0].table, cases[0].name)
            print(f"check: {cases[0].name} on the rig, largest |z1 - z2 - drawn| = {err:.3g}")
            if err > 1e-6:
                print("check failed: the drawn differences are not the rig's", file=sys.stderr)
                return 1
        for c in cases:
            x = noise_differences(c.table, c.name) * scale
            _, t = cusum_max(x, nu)
            top = np.maximum(top, t)
            frames += len(x)
            hours += c.table["duration_s"] / 3600.0
            if float(t.max()) >= cfg.threshold:
                n_alarms += alarms(x, nu, cfg.threshold)
        print(f"{path}: {len(cases)} fault-free cases")
    per_side = BUDGET_PER_H / (2 * len(SIGNALS)) / (3600.0 * 100.0)  # false alarms per frame
    h_arl = threshold_for_arl(1.0 / per_side, nu)
    h = max(h_arl, args.margin * float(top.max()))
    print(f"frames per signal {frames}, engine-hours {hours:.3f}")
    print("| signal | largest max(g+, g-) |\n| --- | --- |")
    for j, s in enumerate(SIGNALS):
        print(f"| {s} | {top[j]:.2f} |")
    print(f"alarms at the configured threshold {cfg.threshold:g}: {n_alarms}")
    rate = 2 * len(SIGNALS) * 3600.0 * 100.0 / arl(cfg.threshold, nu)
    print(f"h_ARL for {BUDGET_PER_H:g} per engine-hour: {h_arl:.2f}; margin x largest: "
          f"{args.margin * float(top.max()):.2f}; rule: h = {h:.2f} "
          f"(configured {cfg.threshold:g}: {rate:.2g} false alarms per engine-hour)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

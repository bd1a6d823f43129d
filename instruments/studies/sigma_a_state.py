"""Does one sigma_a per signal fit the envelope? The calibration's stored frames by state.

Reads what ``duallane calibrate`` keeps (``DATA/frames/*.npz``, ``instruments.calibrate.load_runs``)
and splits the fault-free residual e = z - z_v by transient state (time since the electrical
power last moved) and by operating point (corrected load, ambient t0). Per bin and signal:
the RMS of e and the largest |e_f| (e low-passed with the soft filter) and |e| (raw), over
the global sigma_a of the thresholds file. Prints a markdown table and writes a PNG.

    .venv/bin/python -m studies.sigma_a_state runs/calibration docs/diagnosis_sigma_a.png \
        campaigns/calibration.toml [N]      # the first N cases (default all stored)
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from bus.corrected import P_STD_PA, T_STD_K
from bus.signals import SIGNALS
from instruments.calibrate import engine_held, load_runs
from instruments.campaign.execute import case_job
from instruments.campaign.generate import generate
from instruments.campaign.spec import load_spec
from plant.engine import EngineParams
from supervisor.calibrate import _lowpass
from supervisor.config import SupervisorConfig, load_thresholds
from supervisor.residuals import lowpass_alpha

MOVING_W_PER_S = 0.02
"""Electrical power moving faster than this fraction of rated per second is a transient."""
STATE_EDGES_S = (0.0, 0.01, 5.0, 15.0, np.inf)
STATE_NAMES = ("moving", "0-5 s after", "5-15 s after", "steady (> 15 s)")


def since_moving_s(pe_w: np.ndarray, k: np.ndarray, rate_hz: float, rated_w: float) -> np.ndarray:
    """Seconds since the power last moved faster than MOVING_W_PER_S of rated (0 = moving)."""
    n = max(1, round(0.5 * rate_hz))
    pe = _lowpass(pe_w.astype(float), lowpass_alpha(0.25, 1.0 / rate_hz))
    rate = np.zeros_like(pe)
    rate[n:] = np.abs(pe[n:] - pe[:-n]) / (n / rate_hz) / rated_w
    moving = (rate > MOVING_W_PER_S) | np.r_[True, np.diff(k) != 1]  # a gap counts as moving
    last = np.maximum.accumulate(np.where(moving, np.arange(len(pe)), 0))
    return (np.arange(len(pe)) - last) / rate_hz


def main(data: str, png: str | None = None, spec_path: str = "campaigns/calibration.toml",
         n_cases: str | None = None) -> None:
    spec = load_spec(spec_path)
    jobs = [case_job(c) for c in generate(spec, None if n_cases is None else int(n_cases))]
    runs = [r for r in load_runs(Path(data), jobs) if engine_held(r)]  # as calibrate does
    written = Path(data) / "thresholds.toml"
    th = load_thresholds(written) if written.exists() else load_thresholds()
    rated = EngineParams().rated_power_w
    a_soft = lowpass_alpha(SupervisorConfig().soft.filter_tau_s, 0.01)
    cols: dict[str, list[np.ndarray]] = {"state": [], "load": [], "t0": []}
    e_raw = {s: [] for s in SIGNALS}
    e_f = {s: [] for s in SIGNALS}
    for r in runs:
        amb = r["amb"].astype(float)
        since = since_moving_s(amb[:, 2], r["k"], r["rate"], rated)
        theta, delta = amb[:, 0] / T_STD_K, amb[:, 1] / P_STD_PA
        for _ in range(2):
            cols["state"].append(np.digitize(since, STATE_EDGES_S[1:-1], right=False))
            cols["load"].append(amb[:, 2] / (delta * np.sqrt(theta)) / rated)
            cols["t0"].append(amb[:, 0])
        for j, s in enumerate(SIGNALS):
            for c in range(2):
                e = r["e"][:, c, j].astype(float)
                e_raw[s].append(e)
                ef = _lowpass(e, a_soft)
                ef[:300] = np.nan  # the filter's start-up
                e_f[s].append(ef)
    state = np.concatenate(cols["state"])
    load = np.concatenate(cols["load"])
    t0 = np.concatenate(cols["t0"])
    er = {s: np.concatenate(v) / th.signals[s].sigma_a for s, v in e_raw.items()}
    ef = {s: np.concatenate(v) / th.signals[s].sigma_a for s, v in e_f.items()}
    hours = sum(r["frames"] for r in runs) / 100.0 / 3600.0
    print(f"{len(runs)} cases, {hours:.2f} engine-hours; residuals over the global sigma_a")
    groups: list[tuple[str, np.ndarray]] = []
    for i, name in enumerate(STATE_NAMES):
        groups.append((f"state: {name}", state == i))
    for lo, hi in ((0.0, 0.35), (0.35, 0.65), (0.65, 2.0)):
        groups.append((f"corrected load {lo:.2f}-{min(hi, 1.0):.2f}", (load >= lo) & (load < hi)))
    for lo, hi in ((230.0, 265.0), (265.0, 295.0), (295.0, 330.0)):
        groups.append((f"t0 {lo:.0f}-{hi:.0f} K", (t0 >= lo) & (t0 < hi)))
    head = "| frames | share | " + " | ".join(f"{s} rms / max f / max" for s in SIGNALS) + " |"
    print("| group " + head)
    print("| --- " * (3 + len(SIGNALS)) + "|")
    table = []
    for name, m in groups:
        cells = []
        row = {}
        for s in SIGNALS:
            x, xf = er[s][m], ef[s][m]
            xf = xf[np.isfinite(xf)]
            rms = float(np.sqrt(np.mean(x ** 2))) if len(x) else np.nan
            mf = float(np.max(np.abs(xf))) if len(xf) else np.nan
            mr = float(np.max(np.abs(x))) if len(x) else np.nan
            row[s] = (rms, mf, mr)
            cells.append(f"{rms:.2f} / {mf:.2f} / {mr:.1f}")
        table.append((name, row))
        print(f"| {name} | {int(m.sum()) // 2} | {m.mean():.0%} | " + " | ".join(cells) + " |")
    if png:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 2, figsize=(11, 4))
        x = np.arange(len(STATE_NAMES))
        for s in SIGNALS:
            axes[0].plot(x, [row[s][0] for _, row in table[:len(STATE_NAMES)]], "o-", label=s)
            axes[1].plot(x, [row[s][1] for _, row in table[:len(STATE_NAMES)]], "o-", label=s)
        for ax, title in zip(axes, ("RMS(e) / sigma_a", "max |e_f| / sigma_a (soft filter)"),
                             strict=True):
            ax.set_xticks(x, STATE_NAMES, rotation=15)
            ax.set_title(title)
            ax.grid(alpha=0.3)
        axes[1].axhline(1.0, color="k", lw=0.5)
        axes[0].legend(ncol=3, fontsize=8)
        fig.suptitle(f"fault-free residuals by transient state ({hours:.1f} engine-hours, "
                     "campaigns/calibration.toml)")
        fig.tight_layout()
        fig.savefig(png, dpi=90)


if __name__ == "__main__":
    main(*sys.argv[1:])

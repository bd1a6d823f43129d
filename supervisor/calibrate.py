"""Thresholds from measured fault-free residuals (the campaign itself is ``instruments.calibrate``).

The analytical residual's spread sigma_a is not a sensor property: it is noise plus the model
error of the tuned real-time model (seed 1 eq. 6, y = y_mdl + Delta y + epsilon), and model
error is not white: it grows in transients and with the operating point. So it is measured.
The campaign (``duallane calibrate``, ``instruments/calibrate.py``) runs the in-process rig
(plant, lanes, virtual sensor; no supervisor, so nothing reconfigures the tuner) fault-free
over cases drawn by the campaign engine from the operating envelope
(``campaigns/calibration.toml``: ambient, load steps and ramps, deterioration).

For every signal it computes, over both channels and all cases, the residual e = z - z_v:
sigma_a = RMS(e) (bias, model error and noise together); the largest raw |e| / sigma_a and
the largest |e_f| / sigma_a of the residual low-passed with the soft class's filter. Then

    tau_min = max(TAU_MIN_FLOOR, MARGIN * max |e_f| / sigma_a)
    tau_max = max(TAU_MAX_RATIO * tau_min, MARGIN * max |e|_3 / sigma_a)

where |e|_3 is the least |e| of three consecutive frames (the hard class's persistence: a
fault-free run must stay over tau_max that long to be declared; a single-frame jump of the
model does not decide the threshold).

and it checks the result: the campaign is replayed through the supervisor's own diagnosis
logic with the new thresholds (no fault may be confirmed), the false-alarm rate per
engine-hour is estimated from the persistence rules (docs/diagnosis.md), and it warns when a
5 % bias would no longer reach tau_max. sigma (cross-check) is the plant's sensor noise
(``plant.sensors``); the measured cross-check spread is recorded next to it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from bus.errors import UserError
from bus.signals import SIGNALS
from supervisor.config import (
    SignalThresholds,
    SupervisorConfig,
    Thresholds,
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
def _lowpass(x: np.ndarray, alpha: float) -> np.ndarray:
    if alpha >= 1.0 or len(x) == 0:
        return x.copy()
    from scipy.signal import lfilter

    y, _ = lfilter([alpha], [1.0, alpha - 1.0], x, zi=[(1.0 - alpha) * x[0]])
    return y


def _persistent(a: np.ndarray, n: int) -> np.ndarray:
    """The least of every ``n`` consecutive values: what a run of ``n`` frames over a
    threshold must exceed (the hard class's persistence)."""
    if n <= 1 or len(a) < n:
        return a if n <= 1 else np.zeros(1)
    return np.lib.stride_tricks.sliding_window_view(a, n).min(axis=1)


def _q(x: float) -> float:
    """Upper tail of the standard normal, P(N(0,1) > x)."""
    return 0.5 * math.erfc(x / math.sqrt(2.0))


def derive(runs: list[dict[str, Any]], config: SupervisorConfig | None = None,
           replay: bool = True) -> tuple[Thresholds, dict[str, Any]]:
    """Thresholds and a report from fault-free runs (see the module docstring).

    A run is a mapping with ``e`` (frames, 2, signals): z - z_v per channel, ``zv`` (frames,
    signals), ``frames``, ``rate`` [Hz], ``sigmas`` and ``full_load`` per signal (what
    ``instruments.calibrate.calibration_case`` stores)."""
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
        e_all, ef_all, d_all, ep_all = [], [], [], []
        skip = round(3.0 * cfg.soft.filter_tau_s * rate)  # the filter's start-up transient
        for r in runs:
            for c in range(2):
                e = np.asarray(r["e"][:, c, j], dtype=float)
                e_all.append(e)
                ef_all.append(_lowpass(e, a_soft)[skip:])
                ep_all.append(_persistent(np.abs(e), cfg.hard.persistence))
            d_all.append(np.asarray(r["e"][:, 0, j] - r["e"][:, 1, j], dtype=float))
        e, ef, d = (np.concatenate(x) for x in (e_all, ef_all, d_all))
        sigma_a = float(np.sqrt(np.mean(e ** 2)))
        if not sigma_a > 0.0:
            raise UserError(f"signal {s}: the analytical residual is identically zero")
        r_max = float(np.max(np.abs(e)) / sigma_a)
        r_hard_max = float(np.max(np.concatenate(ep_all)) / sigma_a)
        rf_max = float(np.max(np.abs(ef)) / sigma_a)
        tau_min = max(TAU_MIN_FLOOR, MARGIN * rf_max)
        tau_max = max(TAU_MAX_RATIO * tau_min, MARGIN * r_hard_max)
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
            "std_filtered": std_ef, "r_max": r_max, "r_hard_max": r_hard_max,
            "r_filtered_max": rf_max,
            "r_p999": float(np.quantile(np.abs(e), 0.999) / sigma_a),
            "sigma_cc_measured": float(np.std(d) / math.sqrt(2.0)), "sigma": sigma,
            "r_cc_max": float(np.max(np.abs(d)) / sigma) if sigma > 0 else math.inf,
            "full_load": float(full_load[s]), "hard_bias_5pct_r": hard_r,
            "hard_reachable": bool(hard_r > tau_max),
            "false_alarms_per_h_hard": hard_per_h, "false_alarms_per_h_soft": soft_per_h,
        }
    th = Thresholds(signals=signals, settle_s=WARMUP_S)
    replayed = replay_campaign(runs, th, cfg) if replay else {}
    hours = sum(r["frames"] for r in runs) / rate / 3600.0
    report = {"stats": stats, "replay_confirmed": replayed, "hours": hours,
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
            zv = np.asarray(r["zv"][:, j], dtype=float)
            z = zv[:, None] + np.asarray(r["e"][:, :, j], dtype=float)
            for k in range(len(zv)):
                st = d.step((float(z[k, 0]), float(z[k, 1])), float(zv[k]))
                out[s] += len(st.isolated)
    return out

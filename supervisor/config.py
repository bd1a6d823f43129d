"""Supervisor configuration and the thresholds file.

Two frozen dataclasses:

- :class:`SupervisorConfig`: how residual indications are confirmed (persistence, filtering,
  hysteresis per fault class), lane-health deadlines, the critical time. Hand-written, loadable
  from a TOML table with :func:`load_supervisor_config`.
- :class:`Thresholds`: per-signal noise, measured analytical-residual spread and the thresholds
  (seed 1 eqs. 6–9). Written by ``duallane calibrate`` into ``supervisor/thresholds.toml`` and
  loaded with :func:`load_thresholds`, which validates every field and names file and field in
  its errors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bus.config import load_dataclass, read_toml
from bus.errors import ConfigError
from bus.resources import package_file
from bus.signals import SIGNALS
from supervisor.component.config import ComponentConfig
from supervisor.rig_timing import RigTimingConfig
from supervisor.sequential import SequentialConfig

DEFAULT_THRESHOLDS_PATH = package_file("supervisor", "thresholds.toml")
ENVELOPE_READINGS = ("t0", "p0", "pe")  # non-redundant readings that place the operating point


@dataclass(frozen=True, slots=True)
class Confirmation:
    """How one fault class turns per-sample threshold crossings into a confirmed fault.

    - ``persistence``: consecutive frames the (filtered) indication must hold [frames].
    - ``filter_tau_s``: time constant of the first-order low-pass applied to the signed residual
      before it is compared with the threshold [s]; 0 = no filtering.
    - ``hysteresis``: the persistence counter is reset only when the residual falls below
      ``hysteresis * threshold``; between that and the threshold the count is held.
    """

    persistence: int = 5
    filter_tau_s: float = 0.0
    hysteresis: float = 0.8

    def __post_init__(self) -> None:
        if self.persistence < 1:
            raise ValueError(f"persistence must be >= 1 frame, got {self.persistence}")
        if self.filter_tau_s < 0.0:
            raise ValueError(f"filter_tau_s must be >= 0 s, got {self.filter_tau_s}")
        if not 0.0 < self.hysteresis <= 1.0:
            raise ValueError(f"hysteresis must be in (0, 1], got {self.hysteresis}")


@dataclass(frozen=True, slots=True)
class LaneHealthConfig:
    """Deadlines that turn a silent, hung or misbehaving lane into a lane fault.

    - ``command_deadline_frames``: a lane whose latest command is older than this is *stopped*.
      The fault (and the switch, decided in the same step) lands at the frame after the
      deadline passed: a lane that hangs, or whose link is cut, just after its frame-k
      command is switched at frame k + 7 + 1, 80 ms at 100 Hz, 20 ms (two frames of the
      supervisor's own lateness) inside the 100 ms critical time (``critical_time_s``);
      10 frames made that 110 ms. 7 frames (70 ms) stays above the scheduling jitter of a
      realtime rig on a loaded machine (a few late frames are not a dead lane; measured in
      docs/reliability.md) and well inside the plant's hold of the last good command
      (0.5 s), so a dead lane is still replaced before any shedding.
    - ``heartbeat_deadline_frames``: a lane whose heartbeat has not risen for this long *hangs*
      (longer than the command deadline: a hang also needs the commands to keep coming).
    - ``invalid_persistence``: consecutive invalid commands (NaN/inf, out of the fuel range,
      wrong frame or epoch) before the lane is declared faulty.
    - ``epoch_grace_frames``: a command may carry an epoch issued up to this many frames ago
      (a lane reacts to an assignment one frame later; in realtime, later by the supervisor's
      own lag behind the plant plus delivery: as long as the command deadline, 10 frames).
    - ``startup_grace_frames``: no lane or virtual-sensor deadline is enforced before this frame
      (20: in realtime the first frames are the slowest, e.g. the estimator's initial trim, and
      the first assignment can reach the lanes several frames after the supervisor's frame 0).
      Counted from the supervisor's first frame, so a supervisor restarted into a running rig
      gets the same grace.
    - ``rejoin_holdoff_frames``: a *stopped*, *hung* or *invalid* lane whose commands (all
      valid) and heartbeat are fresh again (and whose token, where known, is back) for this
      many consecutive frames rejoins: its fault clears (event ``lane_rejoined``) and it is
      the standby (control only moves on a fault, never back by itself). 100 frames (1 s at
      100 Hz): a link or process that flaps faster, or a lane whose commands stay invalid,
      never gets its lane back, so control cannot flap with it.
    - ``late_alarm_frames``: a healthy lane whose frame-k command is not in the
      supervisor's frame k (gathered as the plant gathers it for frame k+1) this many
      times within one
      hold-off window is flagged (``lane_late``, an alarm; control does not move): a lossy
      link whose retransmissions stay inside the command deadline, or a lane that cannot
      keep up. 3: a loaded machine misses a frame now and then.
    """

    command_deadline_frames: int = 7
    heartbeat_deadline_frames: int = 20
    invalid_persistence: int = 2
    epoch_grace_frames: int = 10
    startup_grace_frames: int = 20
    rejoin_holdoff_frames: int = 100
    late_alarm_frames: int = 3

    def __post_init__(self) -> None:
        for name in ("command_deadline_frames", "heartbeat_deadline_frames",
                     "invalid_persistence", "epoch_grace_frames", "rejoin_holdoff_frames",
                     "late_alarm_frames"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.startup_grace_frames < 0:
            raise ValueError("startup_grace_frames must be >= 0")


@dataclass(frozen=True, slots=True)
class CoefficientConfig:
    """The online coefficient monitor (seed 2 applied to the engine; docs/diagnosis.md).

    - ``enabled``: run it at all.
    - ``calibration``: the calibration file (healthy H, τ, component signatures, envelope)
      written by ``duallane coefficients --calibration``; "" = the shipped
      ``supervisor/coefficients_engine.json``. Relative paths are from the current directory.
      A missing or bad file turns the monitor off (an event says why); the supervisor runs on.
    - ``block_s``: frames are averaged in blocks of this length (cheap per frame).
    - ``window_blocks``: a steady point is this many consecutive blocks whose means stay
      within the bands; its ensemble average is what the models see (§2.3.3).
    - ``pe_band_w``, ``t0_band_k``: largest spread of the block means of electrical power and
      ambient temperature within a steady window.
    - ``output_trend``: per modelled output, the largest change between the means of the
      first and the second half of the window, as a fraction of the value (an engine still
      settling after a load change is not at a steady point). A trend, not a range: the
      closed-loop fuel flow wanders by about ±1 % over half-second blocks at a constant load
      (the governor acting on measurement noise), yet its 2 s mean is within 0.1 %.
    - ``condition_band_frac``: a steady point counts only when every held condition of the
      calibration (the power-turbine speed) is within this fraction of its calibrated value.
    - ``tolerance``: adapt a model only when it is off by more than this fraction (§2.3.3).
    - ``prior_points``, ``min_move``, ``forgetting``: RLS prior weight in steady points,
      the operating-point move (in model-scaled inputs) that makes a new point, λ.
    - ``delta_window``: δ is averaged over this many latest steady points (eq. 15).
    - ``min_points``: no call other than healthy before this many steady points (δ of the
      first one or two is the noise of one 2 s average).
    - ``baseline_load_band``: the change since the engine as found is tested only at the
      load it was found at: the sqrt(corrected electrical power [MW]) of every point behind
      the baseline and behind δ̄ within this of each other (0.4: about 3 MW at 12 MW,
      1.3 MW at 2 MW).
      Fault-free worn engines across large load changes read as a small bias otherwise
      (docs/coefficients.md).
    - ``detect_sigma``, ``bias_sigma``, ``signature_error``: the cross-model call's
      thresholds in units of the calibrated spread of δ̄
      (``supervisor.coefficients.components.CallConfig``).
    - ``common_mode``: when the residual logic deems neither channel of a signal usable (both
      hard) but the two agree (cross-check below threshold), feed their mean: a bias on both
      channels is precisely what the monitor is there to tell from a component fault.
    """

    enabled: bool = True
    calibration: str = ""
    block_s: float = 0.5
    window_blocks: int = 4
    pe_band_w: float = 100_000.0
    t0_band_k: float = 0.5
    output_trend: dict[str, float] = field(default_factory=lambda: {
        "p3": 0.002, "texh": 0.002, "wf": 0.006, "ngg": 0.002})
    condition_band_frac: float = 0.01
    tolerance: float = 0.003
    prior_points: float = 10.0
    min_move: float = 0.05
    forgetting: float = 0.9997
    delta_window: int = 6
    min_points: int = 3
    baseline_load_band: float = 0.4
    detect_sigma: float = 6.0
    bias_sigma: float = 6.0
    signature_error: float = 0.03
    common_mode: bool = True

    def __post_init__(self) -> None:
        for name, v in self.output_trend.items():
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"output_trend.{name} must be a finite number > 0, got {v}")
        for name in ("block_s", "pe_band_w", "t0_band_k", "prior_points",
                     "condition_band_frac"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} must be a finite number > 0, got {v}")
        for name in ("tolerance", "min_move", "detect_sigma", "bias_sigma", "signature_error",
                     "baseline_load_band"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v}")
        if self.window_blocks < 2:
            raise ValueError(f"window_blocks must be >= 2, got {self.window_blocks}")
        if self.min_points < 1:
            raise ValueError(f"min_points must be >= 1, got {self.min_points}")
        if self.delta_window < 1:
            raise ValueError(f"delta_window must be >= 1, got {self.delta_window}")
        if not 0.0 < self.forgetting <= 1.0:
            raise ValueError(f"forgetting must be in (0, 1], got {self.forgetting}")


@dataclass(frozen=True, slots=True)
class SupervisorConfig:
    """Everything about the supervisor that is not a measured threshold.

    Defaults: hard faults confirmed after 3 consecutive frames on the raw residual (30 ms at
    100 Hz, no hysteresis hold) so
    confirmation plus one frame of switching fits the 100 ms critical time; soft faults after
    1 s of a residual low-passed with 1 s (drifts are slow; transient model error is short);
    cross-check disagreement after 3 frames. See docs/diagnosis.md for the false-alarm rates.
    """

    frame_rate_hz: float = 100.0
    hard: Confirmation = field(default_factory=lambda: Confirmation(3, 0.0, 1.0))
    soft: Confirmation = field(default_factory=lambda: Confirmation(100, 1.0, 0.8))
    cross_check: Confirmation = field(default_factory=lambda: Confirmation(3, 0.0, 0.8))
    lane: LaneHealthConfig = field(default_factory=LaneHealthConfig)
    virtual_stale_frames: int = 5
    virtual_ready_status: tuple[str, ...] = ("tuning", "frozen", "degraded")
    initial_lane: str = "A"
    conservative_on_virtual: bool = True
    critical_time_s: float = 0.1  # fault confirmation + switching budget, hard faults
    soft_cross_check: float = 3.0
    """Threshold on the channel difference low-passed with the soft filter, in sigma: a slow
    disagreement that the per-sample threshold of 4.5 misses (the filtered difference of two
    healthy channels has a spread of 0.1 sigma; the smallest soft bias to isolate,
    1.3 x tau_min * sigma_a, is 3.9-4.8 sigma). Above it the analytical residuals place the
    fault (docs/diagnosis.md, "Soft faults")."""
    unplaced_s: float = 2.0
    """A slow disagreement that isolation cannot place for this long is reported
    (``crosscheck_unresolved``) and acted on as unresolved (conservative mode)."""
    noise_ratio: float = 4.0
    """A channel whose estimated noise variance is over this many sigma^2 while the other
    channel's is under half of it is the noisy one (a zero-mean noise fault, which moves
    neither filtered residual): a soft candidate while the two estimates add up to more
    than ``noise_ratio`` + 1 (two healthy channels: 2). The estimate splits the variance of
    the frame-to-frame changes of the channel difference between the channels with each
    channel's analytical residual, so the model's error cancels (docs/diagnosis.md, "Noise
    faults")."""
    noise_filter_s: float = 1.0
    """Time constant of the running noise-variance estimates [s]."""
    envelope_filter_s: float = 1.0
    """Low-pass time constant of t0, p0 and pe before they are compared with the calibrated
    envelope of the thresholds file [s]."""
    envelope_margin: float = 0.02
    """A reading is outside the envelope once beyond it by this fraction of its width; back
    inside once within it (hysteresis)."""
    common_mode_protected: tuple[str, ...] = ("npt",)
    """Signals that never go to virtual on both channels on a common-mode indication (both
    channels agree, the model does not): the governed speed, whose virtual replacement would
    close the governor loop on the model. The indication is reported instead
    (``model_disagreement``)."""
    duplex_witness: float = 0.5
    """Duplex (one channel hard): while the hard channel still reads in range it witnesses
    the live one: a fault on the live channel moves their difference, a model error does
    not. The model may then declare the live channel only when the filtered difference has
    moved, since the first channel went hard, by at least this fraction of the threshold
    (x sigma_a) in the direction of the live channel's residual (docs/diagnosis.md,
    "Duplex")."""
    witness_settle_s: float = 1.0
    """The witness's reference is a line fitted to the raw difference over this time after
    the first channel went hard (its slope kept when significant: a drifting hard channel);
    until then the model alone declares nothing in duplex."""
    common_mode_abrupt_s: float = 0.5
    """While another signal is degraded (a channel soft or hard, or out of the tuner), the
    model is missing part of what tunes it: a common-mode indication then counts only when
    it is abrupt and carried by the readings, not the model: within this time of the last
    frame both channels agreed with the model, and the channels' mean moved further than the
    model did since then (docs/diagnosis.md, "No cascades")."""
    beyond_range_cc: float = 3.0
    """A reading outside its transducer's span is the engine's (not isolated, an
    ``overspeed`` or ``engine_out_of_range`` event) when the other live channel agrees with
    it within this many cross-check thresholds (x sigma: never missed by noise; a forced
    out-of-range reading is 10 % of the span off) and the model within tau_max x sigma_a
    (docs/diagnosis.md, "Beyond the range: the engine, not the sensors")."""
    beyond_range_end_s: float = 1.0
    """... and the episode ends (``state`` ``ended``) once every reading of the signal has
    been back inside its span for this long."""
    model_step_sigma: float = 4.0
    model_step_signals: int = 2
    model_step_hold_s: float = 1.0
    """A step of the model: the virtual values of at least ``model_step_signals`` fit
    signals moved in one frame by more than ``model_step_sigma`` x sigma_a, by as much
    beyond the move of their channels' mean, and away from it (a tuner roll-back or state
    correction, seed 1 eq. 13: the model jumped, the readings did not).
    For ``model_step_hold_s`` after it no common-mode indication counts, as while the model
    disagrees with several signals: a component test may open on what the step shows
    (docs/diagnosis.md, "A step of the model")."""
    coefficients: CoefficientConfig = field(default_factory=CoefficientConfig)
    component: ComponentConfig = field(default_factory=ComponentConfig)
    sequential: SequentialConfig = field(default_factory=SequentialConfig)
    rig_timing: RigTimingConfig = field(default_factory=RigTimingConfig)
    """When the host made a frame late (``[supervisor.rig_timing]``: ``late_frames``,
    ``clear_frames``, ``startup_frames``, ``window_frames``; supervisor/rig_timing.py,
    docs/reliability.md "The host's own timing"). Realtime only."""

    def __post_init__(self) -> None:
        if not (self.frame_rate_hz > 0.0 and math.isfinite(self.frame_rate_hz)):
            raise ValueError(f"frame_rate_hz must be > 0, got {self.frame_rate_hz}")
        if self.initial_lane not in ("A", "B"):
            raise ValueError(f"initial_lane must be 'A' or 'B', got {self.initial_lane!r}")
        if self.virtual_stale_frames < 1:
            raise ValueError("virtual_stale_frames must be >= 1")
        if not self.critical_time_s > 0.0:
            raise ValueError("critical_time_s must be > 0")
        if not (math.isfinite(self.duplex_witness) and self.duplex_witness >= 0.0):
            raise ValueError(f"duplex_witness must be >= 0, got {self.duplex_witness}")
        if not (math.isfinite(self.beyond_range_cc) and self.beyond_range_cc >= 0.0):
            raise ValueError(f"beyond_range_cc must be >= 0, got {self.beyond_range_cc}")
        if not (math.isfinite(self.beyond_range_end_s) and self.beyond_range_end_s >= 0.0):
            raise ValueError(f"beyond_range_end_s must be >= 0 s, got {self.beyond_range_end_s}")
        if not (math.isfinite(self.model_step_sigma) and self.model_step_sigma > 0.0):
            raise ValueError(f"model_step_sigma must be > 0, got {self.model_step_sigma}")
        if self.model_step_signals < 1:
            raise ValueError(f"model_step_signals must be >= 1, got {self.model_step_signals}")
        if not (math.isfinite(self.model_step_hold_s) and self.model_step_hold_s >= 0.0):
            raise ValueError(f"model_step_hold_s must be >= 0 s, got {self.model_step_hold_s}")
        if not (math.isfinite(self.common_mode_abrupt_s) and self.common_mode_abrupt_s >= 0.0):
            raise ValueError(
                f"common_mode_abrupt_s must be >= 0 s, got {self.common_mode_abrupt_s}")
        if not (math.isfinite(self.witness_settle_s) and self.witness_settle_s >= 0.0):
            raise ValueError(f"witness_settle_s must be >= 0 s, got {self.witness_settle_s}")
        if not (math.isfinite(self.soft_cross_check) and self.soft_cross_check > 0.0):
            raise ValueError(f"soft_cross_check must be > 0, got {self.soft_cross_check}")
        if not (math.isfinite(self.envelope_filter_s) and self.envelope_filter_s >= 0.0):
            raise ValueError(f"envelope_filter_s must be >= 0 s, got {self.envelope_filter_s}")
        if not (math.isfinite(self.envelope_margin) and self.envelope_margin >= 0.0):
            raise ValueError(f"envelope_margin must be >= 0, got {self.envelope_margin}")
        if not (math.isfinite(self.noise_ratio) and self.noise_ratio > 2.0):
            raise ValueError(f"noise_ratio must be > 2 (sigma^2), got {self.noise_ratio}")
        if not (math.isfinite(self.noise_filter_s) and self.noise_filter_s > 0.0):
            raise ValueError(f"noise_filter_s must be > 0 s, got {self.noise_filter_s}")
        if not (math.isfinite(self.unplaced_s) and self.unplaced_s > 0.0):
            raise ValueError(f"unplaced_s must be > 0 s, got {self.unplaced_s}")


@dataclass(frozen=True, slots=True)
class SignalThresholds:
    """Thresholds of one signal, in its own unit (``sigma*``) or normalised (``tau*``, ``cc``).

    - ``sigma``: per-channel sensor noise standard deviation (plant sensor config).
    - ``sigma_a``: spread of the analytical residual z - z_v in fault-free runs over loads and
      transients (noise plus model error, seed 1 eq. 6), measured by ``duallane calibrate``.
    - ``tau_min``, ``tau_max``: soft and hard thresholds on r_a = |z - z_v| / sigma_a.
    - ``cc_threshold``: threshold on r_cc = |z1 - z2| / sigma (seed 1 eq. 9: 4.5).
    """

    sigma: float
    sigma_a: float
    tau_min: float
    tau_max: float
    cc_threshold: float = 4.5


@dataclass(frozen=True, slots=True)
class Thresholds:
    """The thresholds file: one :class:`SignalThresholds` per signal, plus provenance."""

    signals: dict[str, SignalThresholds]
    settle_s: float = 0.0
    """Tuning time after the virtual estimate is first ready before its residuals are used
    for isolation: the calibration discards the same warm-up, so the thresholds only hold
    after it. Until then the supervisor works on the cross-check alone."""
    envelope: dict[str, tuple[float, float]] = field(default_factory=dict)
    """The operating envelope the thresholds were measured over: per non-redundant reading
    (``t0`` [K], ``p0`` [Pa], ``pe`` [W]) the lowest and highest value seen in the frames
    used. Outside it the model error is unmeasured: an event, and no common-mode
    declarations (docs/diagnosis.md, "Operating envelope")."""
    meta: dict[str, Any] = field(default_factory=dict)


def validate_thresholds(th: Thresholds, path: str = "<thresholds>") -> Thresholds:
    """Check every signal is present and every value is usable; raise ConfigError naming it."""
    if not (math.isfinite(th.settle_s) and th.settle_s >= 0.0):
        raise ConfigError(path, "settle_s", "a time >= 0 s", th.settle_s)
    for name, rng in th.envelope.items():
        if name not in ENVELOPE_READINGS:
            raise ConfigError(path, f"envelope.{name}", "one of " + ", ".join(ENVELOPE_READINGS),
                              "unknown reading")
        if not (isinstance(rng, tuple | list) and len(rng) == 2
                and all(isinstance(x, int | float) and math.isfinite(x) for x in rng)
                and rng[0] < rng[1]):
            raise ConfigError(path, f"envelope.{name}", "[low, high] with low < high", rng)
    for name in SIGNALS:
        if name not in th.signals:
            raise ConfigError(path, f"signals.{name}", "a table for every signal", "missing")
    for name, s in th.signals.items():
        if name not in SIGNALS:
            raise ConfigError(path, f"signals.{name}", "one of " + ", ".join(SIGNALS),
                              "unknown signal")
        for fld in ("sigma", "sigma_a", "tau_min", "tau_max", "cc_threshold"):
            value = getattr(s, fld)
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(path, f"signals.{name}.{fld}", "a finite number > 0", value)
        if not s.tau_max > s.tau_min:
            raise ConfigError(path, f"signals.{name}.tau_max",
                              f"a number > tau_min ({s.tau_min})", s.tau_max)
    return th


def load_thresholds(path: str | Path = DEFAULT_THRESHOLDS_PATH) -> Thresholds:
    """Read and validate a thresholds file written by ``duallane calibrate``."""
    p = str(path)
    table = read_toml(path)
    th = load_dataclass(Thresholds, table, p)
    return validate_thresholds(th, p)


def load_supervisor_config(table: dict[str, Any], path: str) -> SupervisorConfig:
    """Build a :class:`SupervisorConfig` from a TOML table (e.g. a scenario's ``[supervisor]``)."""
    return load_dataclass(SupervisorConfig, table, path)


def thresholds_to_toml(th: Thresholds) -> str:
    """Serialise thresholds as TOML (the inverse of :func:`load_thresholds`)."""
    lines = ["# Written by `duallane calibrate`; see docs/diagnosis.md for the derivation.", "",
             f"settle_s = {toml_value(float(th.settle_s))}", ""]
    if th.meta:
        lines.append("[meta]")
        tables = {k: v for k, v in th.meta.items() if isinstance(v, dict)}
        for key, value in th.meta.items():
            if key not in tables:
                lines.append(f"{key} = {toml_value(value)}")
        lines.append("")
        for key, table in tables.items():
            lines.append(f"[meta.{key}]")
            for sub, value in table.items():
                lines.append(f"{sub} = {toml_value(value)}")
            lines.append("")
    if th.envelope:
        lines.append("[envelope]  # lowest and highest reading in the frames used")
        for name, (lo, hi) in th.envelope.items():
            lines.append(f"{name} = {toml_value([float(lo), float(hi)])}")
        lines.append("")
    for name in SIGNALS:
        s = th.signals[name]
        lines.append(f"[signals.{name}]")
        for fld in ("sigma", "sigma_a", "tau_min", "tau_max", "cc_threshold"):
            lines.append(f"{fld} = {toml_value(getattr(s, fld))}")
        lines.append("")
    return "\n".join(lines)


def toml_value(value: Any) -> str:
    """One TOML value (floats to 6 significant digits); also writes campaign case files."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return "inf" if value > 0 else ("-inf" if value < 0 else "nan")
        return repr(float(f"{value:.6g}"))
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {toml_value(v)}" for k, v in value.items()) + " }"
    raise TypeError(f"cannot write {type(value).__name__} to TOML")

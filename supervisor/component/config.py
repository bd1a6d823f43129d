"""The component-fault test's settings, ``[supervisor.component]`` (docs/diagnosis.md
"Component faults"); validated on construction, loaded with the rest of
:class:`supervisor.config.SupervisorConfig`."""

from __future__ import annotations

import math
from dataclasses import dataclass

from bus.signals import HEALTH_PARAMS


@dataclass(frozen=True, slots=True)
class ComponentConfig:
    """The component-fault test (``[supervisor.component]``, ``supervisor.component``;
    docs/diagnosis.md "Component faults"). Residuals over sigma_a.

    - ``filter_s``: low-pass of both channels' mean analytical residual per signal.
    - ``significant_sigma``, ``significant_tau``: a signal has departed when its filtered
      residual is over the larger of this many sigma_a and this fraction of its tau_min.
    - ``noise_sigma``, ``rel_tol``: the fit's misfit scale per signal, sqrt(noise^2 +
      (rel_tol * predicted)^2): the filtered residual's spread at steady state, and the share
      of a predicted move that the quasi-steady sensitivity leaves to the dynamics.
    - ``every_s``: the fit runs this often while a test is open (not every frame).
    - ``single_s``: a test is closed as a sensor's pattern when one signal alone has
      departed this long after it opened, every other within half its level.
    - ``window_s``: a test that health has not explained by then is closed (the sensor rules
      as before).
    - ``settled_s``, ``reacquire_s``: after a component fault the tuner re-acquires until
      every residual is within half tau_min for ``settled_s``, or at most ``reacquire_s``.
    - ``anchor_s``: while it re-acquires, each signal's residuals are taken against the
      offset both channels show from the model, low-passed with this time constant while
      they agree (frozen while they disagree).
    - ``fit_exclude``: signals left out of the fit: the power-turbine speed, governed in the
      plant and free in the model, departs over the power turbine's seconds-long time
      constant, so during the test it is not near its quasi-steady value.
    - ``decide_s``: a fit explains a departure only once the test has been open this long
      (the shafts and the thermocouples have then moved most of the way, and the fit can
      tell one parameter from two; the sensor rules are held meanwhile, the one-channel
      rules are not).
    - ``onset_s``: a test opens on one signal's departure only when it began (every signal
      last within its level) at most this long ago: a health step's signature develops
      within a second or two; one signal growing slower is a drift (a sensor's on both
      channels). Several signals growing slowly are a loss the tuner does not keep up with,
      tested whenever.
    - ``drift_pct``, ``drift_window_s``, ``drift_after_s``, ``drift_params``: a loss the
      tuner follows (a ramp): the tuned health moved by more than ``drift_pct`` % on a
      parameter of ``drift_params`` (not combustion), summed over the steady seconds of
      the last ``drift_window_s``, from ``drift_after_s`` on (after the tuner's
      acquisition).
    - ``drift_fit_exclude``: signals left out of the drift's fit (none: over steady seconds
      the power-turbine speed is at its quasi-steady value, and it is the one signal that
      sees the power-turbine efficiency, 1.6-2.4 times its level per 1 % of loss against
      texh's 0.2-0.9).
    - ``drift_load_pct``, ``drift_t0_k``, ``drift_p0_pct``, ``drift_settle_s``,
      ``drift_steady_s``: a second is steady when the load (averaged over it) moved by at
      most ``drift_load_pct`` % of rated, t0 by ``drift_t0_k`` K and p0 by
      ``drift_p0_pct`` %, and none was unsteady in the ``drift_settle_s`` before; a drift
      call needs ``drift_steady_s`` steady seconds in its window (at a new load the tuner
      takes up the model's error along what the last load did not observe: 1-4 % of the
      compressor-turbine flow capacity within 10 s on 32 of 900 fault-free cases).
    - ``drift_moved``: the summed move, mapped to the residuals through J, is fitted like a
      departure and needs this many signals predicted over their level (a move of the
      tuned health that the measurements do not see is not a change of the engine).
    - ``new_load_pct``, ``new_point_s``, ``new_point_loss_pct``, ``new_point_pt_pct``: a
      load more than ``new_load_pct`` % of rated outside the loads seen since the tuner's
      (re-)acquisition is a new operating point for ``new_point_s``; a call there needs
      a fitted change of at least ``new_point_loss_pct`` % and a PT-efficiency change, if
      fitted, of at least ``new_point_pt_pct`` %; a departure explained only otherwise
      closes with a re-acquisition of the tuner, no event (fault-free cases acquired at
      10-40 % load: fits of 0.3-0.6 %, PT efficiency 1-2 %, within 10 s of the first step
      up; worn engines stepped to about 52 %: PT efficiency 3.2-4.4 % in the governor's
      transient, where only texh of the fit's signals sees it).
    - ``step_pct``, ``step_s``, ``step_trend_s``, ``step_after_s``, ``step_load_pct``,
      ``step_params``: a health step the tuner took up (in its acquisition) before the
      residuals departed: the tuned health moved by more than ``step_pct`` % on a parameter
      of ``step_params`` (not the power-turbine efficiency, whose tuned value takes up the
      model's power-turbine and load errors in the seconds after a load change)
      within ``step_s`` beyond the trend of the ``step_trend_s`` before, from
      ``step_after_s`` on (the acquisition's first seconds move it by more), the load within
      ``step_load_pct`` % meanwhile; fitted like a departure (fault-free acceptance runs:
      at most 0.25 % from 10 s on, foreign-object damage of 1.2-2.1 % flow: 0.47-1 %).
    - ``pair_penalty``, ``pair_min_pct``, ``pair_several_min_pct``, ``pair_losses_only``: the
      fit's choice between one parameter and two (:func:`supervisor.component.fit_health`):
      a pair's score carries ``pair_penalty`` more than a single's; a pair whose smaller
      change is under ``pair_min_pct`` % (one module) or ``pair_several_min_pct`` % (two
      modules: a partner that small is what the quasi-steady sensitivity leaves to the
      dynamics, e.g. 0.3-0.7 % of ct_eff or pt_eff beside a compressor flow loss of 2-4 %)
      is the larger change alone when that explains the departure; a pair is of losses only
      (the compressor-turbine flow capacity rises, erosion, on its own: a rise fitted
      beside another loss is the tuner's split of a compressor flow loss).
    - ``defer_pair_pct``, ``defer_s``: a departure explained by two modules, one of them by
      less than ``defer_pair_pct`` %, is called after up to ``defer_s`` more (the shafts and
      the thermocouples settle, and the fit with them), unless it becomes clear earlier.
    - ``confirm_points``: the coefficient monitor confirms or revises a component fault once
      it has this many steady points taken after the call.
    """

    enabled: bool = True
    filter_s: float = 0.3
    significant_sigma: float = 2.0
    significant_tau: float = 0.5
    noise_sigma: float = 1.0
    rel_tol: float = 0.3
    every_s: float = 0.1
    single_s: float = 0.5
    window_s: float = 4.0
    settled_s: float = 2.0
    reacquire_s: float = 20.0
    anchor_s: float = 0.3
    fit_exclude: tuple[str, ...] = ("npt",)
    confirm_points: int = 3
    decide_s: float = 1.5
    onset_s: float = 3.0
    drift_pct: float = 1.0
    drift_window_s: float = 40.0
    drift_after_s: float = 30.0
    drift_params: tuple[str, ...] = ("comp_eff", "comp_flow", "ct_eff", "ct_flow", "pt_eff")
    drift_fit_exclude: tuple[str, ...] = ()
    step_params: tuple[str, ...] = ("comp_eff", "comp_flow", "ct_eff", "ct_flow")
    pair_penalty: float = 2.0
    pair_min_pct: float = 0.5
    pair_several_min_pct: float = 1.0
    defer_pair_pct: float = 1.0
    pair_losses_only: bool = True
    defer_s: float = 2.0
    drift_load_pct: float = 0.5
    drift_t0_k: float = 1.0
    drift_p0_pct: float = 0.5
    drift_settle_s: float = 3.0
    drift_steady_s: int = 10
    drift_moved: int = 1
    new_load_pct: float = 10.0
    new_point_s: float = 10.0
    new_point_loss_pct: float = 1.0
    new_point_pt_pct: float = 5.0
    step_pct: float = 0.4
    step_s: float = 1.0
    step_trend_s: float = 3.0
    step_after_s: float = 10.0
    step_load_pct: float = 5.0

    def __post_init__(self) -> None:
        for name in ("filter_s", "significant_sigma", "noise_sigma", "every_s", "window_s",
                     "settled_s", "reacquire_s", "anchor_s", "drift_pct", "drift_window_s",
                     "step_pct", "step_s", "step_trend_s", "step_load_pct", "drift_load_pct",
                     "drift_t0_k", "drift_p0_pct", "new_load_pct", "new_point_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"component.{name} must be a finite number > 0, got {v}")
        if self.drift_steady_s < 1 or self.drift_moved < 1:
            raise ValueError("component.drift_steady_s and component.drift_moved must be >= 1, "
                             f"got {self.drift_steady_s} and {self.drift_moved}")
        if self.confirm_points < 1:
            raise ValueError(f"component.confirm_points must be >= 1, got {self.confirm_points}")
        bad = [p for p in (*self.drift_params, *self.step_params) if p not in HEALTH_PARAMS]
        if bad:
            raise ValueError(f"component.drift_params: unknown health parameters {bad}")
        for name in ("significant_tau", "rel_tol", "single_s", "decide_s", "drift_after_s",
                     "onset_s", "step_after_s", "drift_settle_s", "new_point_loss_pct",
                     "new_point_pt_pct", "pair_penalty", "pair_min_pct", "pair_several_min_pct",
                     "defer_pair_pct", "defer_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"component.{name} must be a finite number >= 0, got {v}")

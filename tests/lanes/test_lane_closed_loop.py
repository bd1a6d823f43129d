"""Closed loop against the engine model: load steps, setting sets, lane and mode switches.

The loop is ``lanes.evaluation.closed_loop`` (engine model, fuel valve, sensor lags, the
plant's frame order); the acceptance through the Plant node and the in-process rig is in
``test_lane_rig.py``.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import pytest

from lanes import LaneConfig
from lanes.evaluation import StepResponse, Switch, Trace, closed_loop, load_step_response
from plant.actuator import ActuatorConfig, FuelValve
from plant.engine import Ambient, EngineModel, EngineParams, Health

CFG = LaneConfig()
W_FULL = CFG.wf_full_load_kgps
BUMP_MAX = 0.005 * W_FULL  # 0.5 % of full-load fuel flow
RAMP = CFG.transfer_rate_per_s * W_FULL / CFG.frame_rate_hz  # standby offer, per frame
NPT_DEV_MAX = 0.002 * CFG.npt_rated_rpm  # what a switch may cost in speed
VALVE = FuelValve.build(ActuatorConfig(), W_FULL, 1.0 / CFG.frame_rate_hz)  # the plant's
# Channel 2 reads slightly differently from channel 1, as two healthy channels do.
OFFSETS = {"npt": 0.0005, "ngg": -0.001, "p3": 0.003, "texh": 0.004}


@functools.cache
def model() -> EngineModel:
    return EngineModel(EngineParams())


@functools.cache
def step(mode: str, load_from: float, load_to: float) -> StepResponse:
    return load_step_response(model(), Ambient(), Health(), load_from, load_to, mode=mode,
                              valve=VALVE, config=CFG, duration_s=20.0)


def load_step(load_from: float, load_to: float, t_step: float = 1.0):
    return lambda t: load_from if t < t_step else load_to


@functools.cache
def reference(load_from: float, load_to: float) -> Trace:
    return closed_loop(model(), Ambient(), Health(), load_step(load_from, load_to), 12.0,
                       valve=VALVE, config=CFG, channel_offsets=OFFSETS)


def test_load_rejection_overspeed_flameout_and_recovery() -> None:
    r = step("normal", 1.0, 0.1)
    assert r.npt_peak_frac <= 1.10
    assert r.npt_peak_frac > 1.02  # a real rejection happened
    assert not r.flameout
    # The fuel never went under the deceleration schedule (evaluated on true values; the
    # lane sees lagged sensors, so a hair of tolerance).
    assert r.min_decel_margin_frac > -0.002
    assert r.min_far_over_lbo > 1.05  # the true fuel-air ratio kept clear of blow-out
    assert r.recovery_s < 10.0
    assert r.limiters.get("decel", 0.0) > 0.5  # the decel schedule is what held the fuel up


def test_load_acceptance_dip_recovery_and_limiters_in_charge() -> None:
    r = step("normal", 0.1, 1.0)
    assert not r.flameout
    assert 0.5 < r.npt_dip_frac < 0.98
    assert r.npt_peak_frac < 1.02
    assert math.isfinite(r.recovery_s) and r.recovery_s < 20.0
    in_charge = {k for k, v in r.limiters.items() if v >= 0.1}
    assert "accel" in in_charge
    assert in_charge & {"texh_max", "p3_max", "ngg_max"}
    # Limits are respected in the end (the loops bring the engine back under them).
    tr = r.trace
    assert max(tr.ngg_rpm) < CFG.normal.ngg_max_rpm * 1.005
    assert max(tr.p3_pa) < CFG.normal.p3_max_pa * 1.01


def test_conservative_set_is_slower_with_more_margin() -> None:
    norm, cons = step("normal", 0.1, 1.0), step("conservative", 0.1, 1.0)
    # Slower: deeper dip, later recovery.
    assert cons.npt_dip_frac < norm.npt_dip_frac
    assert cons.recovery_s > norm.recovery_s + 1.0
    # More margin: lower peaks of CDP, gas-generator speed and exhaust temperature.
    assert max(cons.trace.p3_pa) < max(norm.trace.p3_pa) - 0.02e6
    assert max(cons.trace.ngg_rpm) < max(norm.trace.ngg_rpm) - 50.0
    assert max(cons.trace.texh_k) < max(norm.trace.texh_k) - 10.0
    # Still protects the engine on a rejection.
    rej = step("conservative", 1.0, 0.1)
    assert rej.npt_peak_frac <= 1.10 and not rej.flameout
    assert rej.min_decel_margin_frac > -0.002


@pytest.mark.parametrize(
    ("load_from", "load_to", "t_switch", "expect"),
    [
        (1.0, 0.1, 0.5, {"speed"}),  # steady full load
        (1.0, 0.1, 1.05, {"speed"}),  # first instants of the rejection, speed rising fast
        (1.0, 0.1, 1.6, {"decel"}),  # rejection, on the decel schedule
        (0.1, 1.0, 1.3, {"accel"}),  # acceptance, on the accel schedule
        (0.1, 1.0, 4.0, {"texh_max", "p3_max", "ngg_max"}),  # acceptance, a limiter loop
        (0.1, 1.0, 8.0, {"texh_max", "p3_max", "ngg_max"}),
    ],
)
def test_lane_switch_is_bumpless(load_from: float, load_to: float, t_switch: float,
                                 expect: set[str]) -> None:
    ref = reference(load_from, load_to)
    ks = round(t_switch * CFG.frame_rate_hz)
    assert ref.limiter[ks] in expect  # the moment is what the case says it is
    tr = closed_loop(model(), Ambient(), Health(), load_step(load_from, load_to),
                     t_switch + 1.0, valve=VALVE, config=CFG, channel_offsets=OFFSETS,
                     switches=[Switch(t_s=t_switch, active_lane="B")])
    assert tr.active[ks] == "B" and tr.active[ks - 1] == "A"
    # The applied demand steps by at most 0.5 % of full-load fuel at the switch (the plant
    # applies B's command of frame ks instead of A's) ...
    assert abs(tr.wf_demand[ks + 1] - tr.wf_demand[ks]) <= BUMP_MAX
    # ... B's command is A's but for A's own motion in that frame beyond one ramp (a fast
    # transient), which B's law makes up at the ramp rate ...
    bump = abs(tr.wf_cmd["B"][ks] - tr.wf_cmd["A"][ks])
    assert bump <= BUMP_MAX + max(0.0, abs(tr.wf_cmd["A"][ks] - tr.wf_demand[ks]) - RAMP)
    # ... and the fuel and the speed stay with the run without a switch.
    kr = ks + 1 + 20
    assert abs(tr.wf_demand[kr] - ref.wf_demand[kr]) <= BUMP_MAX
    assert npt_dev(tr, ref, ks) <= NPT_DEV_MAX
    # Switching back is bumpless too.
    tr2 = closed_loop(model(), Ambient(), Health(), load_step(load_from, load_to),
                      t_switch + 1.0, valve=VALVE, config=CFG, channel_offsets=OFFSETS,
                      switches=[Switch(t_s=t_switch, active_lane="B"),
                                Switch(t_s=t_switch + 0.5, active_lane="A")])
    kb = ks + round(0.5 * CFG.frame_rate_hz)
    assert abs(tr2.wf_demand[kb + 1] - tr2.wf_demand[kb]) <= BUMP_MAX
    assert npt_dev(tr2, ref, ks) <= NPT_DEV_MAX


def npt_dev(tr: Trace, ref: Trace, k0: int) -> float:
    """Largest distance of the power-turbine speed [rpm] to the reference run from ``k0``."""
    return max(abs(a - b) for a, b in zip(tr.npt_rpm[k0:], ref.npt_rpm[k0:], strict=False))


@pytest.mark.parametrize(("load_from", "load_to", "t_switch"),
                         [(1.0, 0.1, 0.5), (1.0, 0.1, 1.6), (0.1, 1.0, 1.3), (0.1, 1.0, 8.0)])
def test_mode_switch_is_bumpless(load_from: float, load_to: float, t_switch: float) -> None:
    ref = closed_loop(model(), Ambient(), Health(), load_step(load_from, load_to),
                      t_switch + 0.5, valve=VALVE, config=CFG)
    tr = closed_loop(model(), Ambient(), Health(), load_step(load_from, load_to),
                     t_switch + 0.5, valve=VALVE, config=CFG, switches=[Switch(t_s=t_switch,
                                                                  mode="conservative")])
    ks = round(t_switch * CFG.frame_rate_hz)
    for k in range(ks, ks + 10):
        d_sw = tr.wf_demand[k + 1] - tr.wf_demand[k]
        d_ref = ref.wf_demand[k + 1] - ref.wf_demand[k]
        assert abs(d_sw - d_ref) <= BUMP_MAX, k


def test_droop_option_settles_speed_on_the_droop_line() -> None:
    droop = 0.04
    cfg = dataclasses.replace(CFG, droop=droop)
    tr = closed_loop(model(), Ambient(), Health(), lambda t: 0.6, 30.0, valve=VALVE, config=cfg,
                     load0_frac=0.6)
    u = tr.wf_demand[-1]
    expected = 1.0 - droop * (u - cfg.wf_no_load_kgps) / (W_FULL - cfg.wf_no_load_kgps)
    assert tr.npt_rpm[-1] / cfg.npt_rated_rpm == pytest.approx(expected, abs=0.002)
    assert expected < 0.985  # the speed really moved off rated

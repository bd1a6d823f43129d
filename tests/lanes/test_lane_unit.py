"""Lane behaviour on hand-made frames: sources, fallback, validation, roles, heartbeat, epochs."""

from __future__ import annotations

import math
from collections.abc import Callable
from itertools import pairwise

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bus.messages import Actuator, Assignment, SensorFrame, VirtualEstimate
from bus.signals import SIGNAL_SPECS, SIGNALS
from lanes import Lane, LaneConfig, LaneInputs, LaneOutputs
from lanes.schedule import Table

CFG = LaneConfig()
N_REF = CFG.npt_ref_rpm
WF0 = 0.6 * CFG.wf_full_load_kgps


def values(**over: float) -> dict[str, float]:
    v = {"ngg": 0.9 * CFG.ngg_design_rpm, "npt": N_REF, "p3": 1.2e6, "t3": 650.0,
         "texh": 700.0, "wf": WF0, "t0": 288.15, "p0": 101325.0, "pe": 8e6}
    v.update(over)
    return v


def frame(k: int, channel: int = 1, **over: float) -> SensorFrame:
    return SensorFrame(k=k, t=k / CFG.frame_rate_hz, src="plant", channel=channel,
                       values=values(**over))


def virtual(k: int, **over: float) -> VirtualEstimate:
    return VirtualEstimate(k=k, t=k / CFG.frame_rate_hz, src="virtual_sensor",
                           values=values(**over), health={}, indices={}, kappa={},
                           status="tuning")


def actuator(k: int, lane: str = "A", wf: float = WF0) -> Actuator:
    return Actuator(k=k, t=k / CFG.frame_rate_hz, src="plant", wf_demand=wf, wf_applied=wf,
                    lane=lane, epoch=0, source="assigned")


def make_assignment(epoch: int, active: str = "A", mode: str = "normal",
               sources: dict[str, dict[str, str]] | None = None) -> Assignment:
    return Assignment(k=0, t=0.0, src="supervisor", epoch=epoch, active_lane=active, mode=mode,
                      sources=sources or {}, kappa={}, channels={})


def run(
    lane: Lane,
    n: int,
    k0: int = 0,
    *,
    own_fn: Callable[[int], SensorFrame] = frame,
    other_fn: Callable[[int], SensorFrame | None] = lambda k: None,
    virtual_fn: Callable[[int], VirtualEstimate | None] = lambda k: None,
    act_fn: Callable[[int], Actuator | None] = actuator,
    assignment: Assignment | None = None,
) -> LaneOutputs:
    """Step ``lane`` over frames k0 .. k0+n-1 and return the last outputs."""
    out = None
    for k in range(k0, k0 + n):
        out = lane.step(LaneInputs(own=own_fn(k), other=other_fn(k), virtual=virtual_fn(k),
                                   assignment=assignment, actuator=act_fn(k)))
    assert out is not None
    return out


def test_lane_names_and_channels() -> None:
    assert Lane("A").channel == 1 and Lane("B").channel == 2
    with pytest.raises(ValueError):
        Lane("C")


def test_steady_inputs_hold_fuel_and_report_speed_loop() -> None:
    lane = Lane("A")
    out = run(lane, 50)
    assert out.command.limiter == "speed"
    assert out.command.wf_demand == pytest.approx(WF0, rel=1e-9)
    assert out.status.heartbeat == 50
    assert out.status.sources == dict.fromkeys(SIGNALS, "own")
    assert out.status.fallbacks == {}


def test_governor_direction_underspeed_adds_fuel_overspeed_removes() -> None:
    slow = run(Lane("A"), 20, own_fn=lambda k: frame(k, npt=0.99 * N_REF))
    fast = run(Lane("A"), 20, own_fn=lambda k: frame(k, npt=1.01 * N_REF))
    assert slow.command.wf_demand > WF0 > fast.command.wf_demand


def test_heartbeat_increments_and_epoch_follows_latest_assignment() -> None:
    lane = Lane("B")
    beats = []
    for k, ep in enumerate((0, 0, 3, 3, 2, 5)):  # 2 after 3 is an old assignment: ignored
        out = lane.step(LaneInputs(own=frame(k, 2), assignment=make_assignment(ep, active="A"),
                                   actuator=actuator(k)))
        beats.append(out.status.heartbeat)
        assert out.command.epoch == out.status.epoch
    assert beats == [1, 2, 3, 4, 5, 6]
    assert out.command.epoch == 5
    assert lane.rejected_assignments == 1
    assert out.command.role == "standby"


def test_assignment_selects_other_channel_and_virtual_per_signal() -> None:
    lane = Lane("A")
    a = make_assignment(1, sources={"A": {"npt": "other", "p3": "virtual"}})
    out = run(lane, 3, assignment=a, other_fn=lambda k: frame(k, 2),
              virtual_fn=lambda k: virtual(k - 1))
    assert out.status.sources["npt"] == "other"
    assert out.status.sources["p3"] == "virtual"
    assert out.status.sources["ngg"] == "own"
    assert out.status.fallbacks == {}


def test_selected_source_value_is_the_one_used() -> None:
    # Own channel reads overspeed, the other channel reads rated: on "other" the lane must hold
    # fuel; on "own" it must cut it.
    def own(k: int) -> SensorFrame:
        return frame(k, npt=1.02 * N_REF)

    use_other = run(Lane("A"), 20, own_fn=own, other_fn=lambda k: frame(k, 2),
                    assignment=make_assignment(1, sources={"A": {"npt": "other"}}))
    use_own = run(Lane("A"), 20, own_fn=own, other_fn=lambda k: frame(k, 2))
    assert use_other.command.wf_demand == pytest.approx(WF0, rel=1e-9)
    assert use_own.command.wf_demand < WF0


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, -5.0, 1e9, None, "fast"])
def test_bad_own_reading_falls_back_to_other_channel(bad: object) -> None:
    lane = Lane("A")
    run(lane, 5)
    vals = values()
    if bad is None:
        del vals["npt"]
    else:
        vals["npt"] = bad  # type: ignore[assignment]
    own = SensorFrame(k=5, t=0.05, src="plant", channel=1, values=vals)
    out = lane.step(LaneInputs(own=own, other=frame(5, 2, npt=0.99 * N_REF),
                               actuator=actuator(5)))
    assert out.status.sources["npt"] == "other"
    assert out.status.fallbacks == {"npt": "other"}
    assert out.command.wf_demand > WF0  # the other channel's underspeed is acted on
    assert math.isfinite(out.command.wf_demand)


def test_fallback_chain_other_then_virtual_then_hold() -> None:
    lane = Lane("A")
    run(lane, 5, own_fn=lambda k: frame(k, npt=1.0 * N_REF))
    nan_own = frame(5, npt=math.nan)
    out = lane.step(LaneInputs(own=nan_own, other=frame(5, 2, npt=math.inf),
                               virtual=virtual(4), actuator=actuator(5)))
    assert out.status.fallbacks == {"npt": "virtual"}
    # Nothing valid any more: hold the last good value, and hold the fuel (fail-fixed).
    wf_before = out.command.wf_demand
    for k in range(6, 200):
        out = lane.step(LaneInputs(own=frame(k, npt=math.nan), other=None, virtual=None,
                                   actuator=actuator(k, wf=wf_before)))
    assert out.status.fallbacks == {"npt": "hold"}
    assert out.status.sources["npt"] == "virtual"  # where the held value came from
    assert out.command.limiter == "hold"
    assert out.command.wf_demand == pytest.approx(wf_before, rel=1e-12)
    # The reading comes back: normal control resumes, no jump.
    out = lane.step(LaneInputs(own=frame(200), actuator=actuator(200, wf=wf_before)))
    assert out.status.fallbacks == {}
    assert abs(out.command.wf_demand - wf_before) < 1e-3 * CFG.wf_full_load_kgps


def test_assigned_virtual_does_not_fall_back_to_hardware() -> None:
    # The supervisor moved npt to virtual because both channels are bad: if the virtual
    # estimate disappears the lane holds rather than trusting a channel it was told to drop.
    lane = Lane("A")
    a = make_assignment(1, sources={"A": {"npt": "virtual"}})
    run(lane, 5, assignment=a, virtual_fn=lambda k: virtual(k - 1))
    out = lane.step(LaneInputs(own=frame(5, npt=0.5 * N_REF), other=frame(5, 2),
                               virtual=None, assignment=a, actuator=actuator(5)))
    assert out.status.fallbacks == {"npt": "hold"}
    assert out.command.limiter == "hold"


def test_stale_other_and_virtual_frames_are_not_used() -> None:
    lane = Lane("A")
    a = make_assignment(1, sources={"A": {"npt": "other", "ngg": "virtual"}})
    out = run(lane, 3, k0=100, assignment=a, other_fn=lambda k: frame(k - 10, 2),
              virtual_fn=lambda k: virtual(k - 10))
    assert out.status.fallbacks == {"npt": "hold", "ngg": "hold"}


def test_nan_burst_does_not_poison_the_integrator() -> None:
    clean, dirty = Lane("A"), Lane("A")
    for k in range(300):
        bad = 100 <= k < 150
        o = frame(k, npt=0.995 * N_REF)
        d = frame(k, npt=math.nan if bad else 0.995 * N_REF, p3=math.inf if bad else 1.2e6)
        a = actuator(k, lane="A")
        oc = clean.step(LaneInputs(own=o, actuator=a))
        od = dirty.step(LaneInputs(own=d, actuator=a))
        assert math.isfinite(od.command.wf_demand)
    # The dirty lane held during the burst, so it is behind by at most the burst's integral;
    # it never ran away and it converges to the same trajectory shape.
    assert abs(od.command.wf_demand - oc.command.wf_demand) < 0.1 * CFG.wf_full_load_kgps
    assert od.status.fallbacks == {}


def test_out_of_range_reading_is_rejected_and_counted() -> None:
    lane = Lane("A")
    run(lane, 3)
    before = lane.rejected_readings
    hi = SIGNAL_SPECS["npt"].range_max
    out = lane.step(LaneInputs(own=frame(3, npt=hi * 1.5), actuator=actuator(3)))
    assert lane.rejected_readings > before
    assert out.status.fallbacks == {"npt": "hold"}


def test_standby_tracks_applied_demand() -> None:
    # Underspeed on the standby's channel: in charge it would add fuel every frame; as standby
    # its state is reset to the applied demand each frame, so it offers the applied demand
    # plus one frame's increment, and that offer does not grow.
    lane = Lane("B")
    a = make_assignment(1, active="A")
    wf_applied = 0.7 * CFG.wf_full_load_kgps
    offers = []
    for k in range(40):
        out = lane.step(LaneInputs(own=frame(k, 2, npt=0.97 * N_REF), assignment=a,
                                   actuator=actuator(k, lane="A", wf=wf_applied)))
        offers.append(out.command.wf_demand)
    assert out.command.role == "standby"
    assert offers[-1] > wf_applied
    assert offers[-1] - wf_applied < 0.01 * CFG.wf_full_load_kgps
    assert offers[-1] == pytest.approx(offers[10], rel=1e-12)
    # In charge (its own command applied) the same lane keeps adding fuel.
    free = run(Lane("B"), 40, own_fn=lambda k: frame(k, 2, npt=0.97 * N_REF),
               act_fn=lambda k: actuator(k, lane="B"))
    assert free.command.wf_demand > offers[-1] + 0.01 * CFG.wf_full_load_kgps


def test_lane_whose_command_is_applied_controls_even_if_assigned_standby() -> None:
    # The plant fell back to this lane's command (the assigned lane went silent).
    lane = Lane("B")
    out = run(lane, 30, assignment=make_assignment(1, active="A"),
              own_fn=lambda k: frame(k, 2, npt=0.98 * N_REF),
              act_fn=lambda k: actuator(k, lane="B"))
    assert out.command.role == "standby"
    assert out.command.wf_demand > WF0 + 0.01 * CFG.wf_full_load_kgps


def test_mode_follows_assignment() -> None:
    lane = Lane("A")
    out = run(lane, 3, assignment=make_assignment(2, mode="conservative"))
    assert out.command.mode == out.status.mode == "conservative"


def test_frame_zero_starts_from_applied_fuel() -> None:
    lane = Lane("A")
    act0 = Actuator(k=0, t=0.0, src="plant", wf_demand=0.5, wf_applied=0.5, lane="",
                    epoch=0, source="hold")
    out = lane.step(LaneInputs(own=frame(0), actuator=act0))
    assert out.command.wf_demand == pytest.approx(0.5)


_reading = st.one_of(st.none(), st.floats(allow_nan=True, allow_infinity=True),
                     st.sampled_from([0.0, -1.0, 1e12]))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.dictionaries(st.sampled_from([*SIGNALS, "t0"]), _reading), min_size=1,
                max_size=20),
       st.one_of(st.none(), st.floats(allow_nan=True, allow_infinity=True)))
def test_command_always_finite_and_in_range(frames: list[dict], wf_act: float | None) -> None:
    lane = Lane("A")
    for k, over in enumerate(frames):
        vals = values()
        for s, v in over.items():
            if v is None:
                vals.pop(s, None)
            else:
                vals[s] = v
        own = SensorFrame(k=k, t=k * 0.01, src="plant", channel=1, values=vals)
        act = None if wf_act is None else Actuator(
            k=k, t=k * 0.01, src="plant", wf_demand=wf_act, wf_applied=0.0,
            lane="A" if k % 3 else "B", epoch=0, source="assigned")
        out = lane.step(LaneInputs(own=own, other=own, virtual=None, actuator=act))
        wf = out.command.wf_demand
        assert math.isfinite(wf)
        assert CFG.wf_min_kgps <= wf <= CFG.wf_max_kgps
        assert set(out.status.sources.values()) <= {"own", "other", "virtual"}


@pytest.mark.parametrize("rate", [10.0, 50.0, 200.0])
def test_dt_comes_from_frame_times(rate: float) -> None:
    # One second of the same underspeed at another frame rate integrates the same fuel as at
    # the configured 100 Hz (the lane is not told the rate, it reads the frame times).
    def fuel_after_1s(r: float) -> float:
        lane = Lane("A")
        out = None
        for k in range(round(r) + 1):
            own = SensorFrame(k=k, t=k / r, src="plant", channel=1,
                              values=values(npt=0.995 * N_REF))
            out = lane.step(LaneInputs(own=own, actuator=actuator(k)))
        assert out is not None
        return out.command.wf_demand - WF0  # the actuator keeps reporting the same demand

    assert fuel_after_1s(rate) > 0.0
    assert fuel_after_1s(rate) == pytest.approx(fuel_after_1s(100.0), rel=0.05)


def _schedules(ngg: float, p3: float, mode: str = "normal") -> tuple[float, float]:
    from lanes.law import accel_schedule, decel_schedule

    return (accel_schedule(CFG, mode)(ngg) * p3 * 1e-6, decel_schedule(CFG, mode)(ngg) * p3 * 1e-6)


def test_deep_underspeed_is_held_to_the_accel_schedule() -> None:
    lane = Lane("A")
    out = run(lane, 60, own_fn=lambda k: frame(k, npt=0.8 * N_REF))
    acc, _ = _schedules(values()["ngg"], values()["p3"])
    assert out.command.limiter == "accel"
    assert out.command.wf_demand == pytest.approx(acc, rel=1e-6)


@pytest.mark.parametrize("t0", [240.0, 320.0])
def test_accel_schedule_is_in_corrected_quantities(t0: float) -> None:
    # Envelope case: on a 320 K day the plain Wf/P3 schedule held the fuel 5.4 % below the
    # corrected one (slow loading on hot days), on a 240 K day 9.6 % above it (less surge
    # margin). The limit is Wf / (P3 sqrt(theta)) at Ngg / sqrt(theta).
    lane = Lane("A")
    out = run(lane, 60, own_fn=lambda k: frame(k, npt=0.8 * N_REF, t0=t0))
    root = math.sqrt(t0 / 288.15)
    acc, _ = _schedules(values()["ngg"] / root, values()["p3"])
    assert out.command.limiter == "accel"
    assert out.command.wf_demand == pytest.approx(acc * root, rel=1e-6)


@pytest.mark.parametrize("t0", [240.0, 288.15, 320.0])
def test_blow_out_floor_is_a_fuel_air_ratio(t0: float) -> None:
    # Envelope case: 241 K, a load rejection from 44 % to 21 %: with the blow-out floor in
    # corrected ratio units (times sqrt(theta)) the fuel went to the floor and the flame blew
    # out (it is 1 / theta higher in those units). At a corrected speed the floor is the ISO
    # line divided by sqrt(theta).
    from lanes.law import decel_floor

    root = math.sqrt(t0 / 288.15)
    ngg, p3 = 0.6 * CFG.ngg_design_rpm * root, 0.5e6
    lbo = Table(CFG.op_line_ngc_rpm, CFG.lbo_wf_p3)(ngg / root) * 1e-6 * p3
    floor = decel_floor(CFG)(ngg, p3, t0)
    assert floor >= lbo * (1.0 + CFG.lbo_margin) / root * (1.0 - 1e-9)
    lane = Lane("A")
    out = run(lane, 300, own_fn=lambda k: frame(k, npt=1.05 * N_REF, ngg=ngg, p3=p3, t0=t0))
    assert out.command.limiter == "decel"
    assert out.command.wf_demand == pytest.approx(floor, rel=1e-6)


def test_decel_schedule_overrides_the_max_limiters() -> None:
    # Exhaust far over its limit and overspeed: both want the fuel gone, the decel schedule
    # (flame-out protection) holds it up.
    lane = Lane("A")
    out = run(lane, 300, own_fn=lambda k: frame(k, npt=1.05 * N_REF, texh=1000.0))
    _, dec = _schedules(values()["ngg"], values()["p3"])
    assert out.command.limiter == "decel"
    assert out.command.wf_demand == pytest.approx(dec, rel=1e-6)


def test_limiter_in_charge_near_its_limit() -> None:
    lane = Lane("A")
    ngg_hi = CFG.normal.ngg_max_rpm * 1.002
    out = run(lane, 200, own_fn=lambda k: frame(k, npt=0.99 * N_REF, ngg=ngg_hi))
    assert out.command.limiter == "ngg_max"
    assert out.command.wf_demand < WF0  # over the limit: fuel comes off despite underspeed


def test_held_limiter_input_near_its_limit_forbids_more_fuel() -> None:
    lane = Lane("A")
    near = CFG.normal.ngg_max_rpm * 0.995
    run(lane, 20, own_fn=lambda k: frame(k, ngg=near))
    before = lane.step(LaneInputs(own=frame(20, ngg=near), actuator=actuator(20))).command
    out = run(lane, 50, k0=21, own_fn=lambda k: frame(k, npt=0.98 * N_REF, ngg=math.nan))
    assert out.status.fallbacks == {"ngg": "hold"}
    assert out.command.wf_demand <= before.wf_demand + 1e-12


def test_mode_switch_back_mid_blend_does_not_step() -> None:
    lane = Lane("A")
    out = run(lane, 20, own_fn=lambda k: frame(k, npt=0.8 * N_REF))
    assert out.command.limiter == "accel"  # the schedules differ most between the sets
    cmds = [out.command.wf_demand]
    for k, mode in ((20, "conservative"), (21, "conservative"), (22, "normal"), (23, "normal")):
        epoch = k - 19
        out = lane.step(LaneInputs(own=frame(k, npt=0.8 * N_REF), actuator=actuator(k),
                                   assignment=make_assignment(epoch, mode=mode)))
        cmds.append(out.command.wf_demand)
    steps = [abs(b - a) for a, b in pairwise(cmds)]
    assert max(steps) < 0.005 * CFG.wf_full_load_kgps


RAMP = CFG.transfer_rate_per_s * CFG.wf_full_load_kgps / CFG.frame_rate_hz  # per frame


def test_standby_tracks_the_applied_demand_and_offers_it_within_one_ramp() -> None:
    # The active lane's demand jumps by 30 % of full-load fuel (a faulty reading on its
    # channel, say) while this lane's readings are steady: its state follows the applied
    # demand (back-calculation), so its offer stays on it.
    lane = Lane("B")
    a = make_assignment(1, active="A")
    run(lane, 30, assignment=a, own_fn=lambda k: frame(k, 2), act_fn=lambda k: actuator(k))
    jump = WF0 + 0.3 * CFG.wf_full_load_kgps
    out = run(lane, 3, k0=30, assignment=a, own_fn=lambda k: frame(k, 2),
              act_fn=lambda k: actuator(k, wf=jump))
    assert out.command.wf_demand == pytest.approx(jump, abs=0.001 * CFG.wf_full_load_kgps)
    # A deep underspeed: its law wants far more fuel in one frame than the ramp allows; the
    # offer is the applied demand plus one ramp.
    out = run(lane, 3, k0=33, assignment=a, own_fn=lambda k: frame(k, 2, npt=0.7 * N_REF),
              act_fn=lambda k: actuator(k, wf=jump))
    assert out.command.wf_demand == pytest.approx(jump + RAMP, rel=1e-9)
    assert lane.transfer_frames >= 3


def _active_and_standby(n: int, own_fn: Callable[[int], SensorFrame]) -> tuple[Lane, Lane]:
    a = make_assignment(1, active="A")
    ref, lane = Lane("A"), Lane("B")
    run(ref, n, assignment=a, own_fn=own_fn)
    run(lane, n, assignment=a, own_fn=own_fn)
    return ref, lane


def test_switch_steps_at_most_one_ramp_then_the_law_keeps_its_rate() -> None:
    # An overspeed appears at frame 30 on steady readings: the lane in charge cuts the fuel by
    # far more than a ramp per frame. Lane B, standby until then, takes over on that frame:
    # the applied demand steps by at most one ramp; then B's fuel falls at its law's rate
    # plus the ramp, and joins the command of a lane that was in charge all along.
    def over(k: int) -> SensorFrame:
        return frame(k, 2, npt=(1.0 if k < 30 else 1.02) * N_REF)

    ref, lane = _active_and_standby(30, over)
    b = make_assignment(2, active="B")
    applied = [WF0]
    gap = []
    for k in range(30, 60):
        # The reference lane is told it is applied: it runs on its own law throughout.
        r = ref.step(LaneInputs(own=over(k), assignment=b, actuator=actuator(k, lane="A")))
        act = actuator(k, lane="B" if k > 30 else "A", wf=applied[-1])
        cmd = lane.step(LaneInputs(own=over(k), assignment=b, actuator=act)).command.wf_demand
        applied.append(cmd)
        gap.append(cmd - r.command.wf_demand)
    steps = [y - x for x, y in pairwise(applied)]
    assert abs(steps[0]) <= RAMP * 1.001  # the switch
    assert steps[1] < -2.0 * RAMP  # the law's own rate, not the ramp's
    assert gap[0] > 2.0 * RAMP  # B lags the lane that was in charge by the law's cut ...
    assert all(g2 <= g1 for g1, g2 in pairwise(gap))  # ... less every frame ...
    assert abs(gap[-1]) < 1e-6 * CFG.wf_full_load_kgps  # ... until it has none

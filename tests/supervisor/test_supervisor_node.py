"""The supervisor node on synthetic inputs: decisions, lane health, events, epochs, resets."""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable

import msgspec
from hypothesis import given, settings
from hypothesis import strategies as st
from supervisor_synth import LEVEL, SIGMA_A, SynthRig, ramp_fault, step_fault, thresholds

from bus import codec
from bus.messages import WF_COMMAND_MAX_KGPS, ResetRequest, SensorFrame
from bus.signals import SIGNALS
from supervisor.config import SupervisorConfig
from supervisor.node import Supervisor, SupervisorInputs

HARD = 15.0  # x sigma_a: over tau_max = 10


def _hard(signal: str) -> float:
    return HARD * SIGMA_A[signal]


def test_no_fault_no_decision_change() -> None:
    rig = SynthRig(seed=1)
    out = rig.run(3000)
    assert {o.assignment.epoch for o in out} == {1}
    assert all(o.assignment.active_lane == "A" and o.assignment.mode == "normal" for o in out)
    assert not rig.events("fault_isolated") and not rig.events("lane_fault")
    assert all(v == 1.0 for v in out[-1].assignment.kappa.values())
    # Every output survives the bus codec.
    for o in out[-3:]:
        for msg in (o.diagnosis, o.assignment, *o.events):
            codec.decode(codec.encode(msg), type(msg))


def test_hard_fault_on_active_channel_switches_lane_inside_critical_time() -> None:
    k0 = 500
    rig = SynthRig(seed=2, faults={("p3", 1): step_fault(k0, -_hard("p3"))})
    out = rig.run(700)
    sw = rig.events("lane_switched")
    assert len(sw) == 1 and sw[0].detail["to"] == "B"
    cfg = SupervisorConfig()
    # The plant applies the new lane's command one frame after the decision.
    assert (sw[0].k + 1 - k0) / cfg.frame_rate_hz <= cfg.critical_time_s
    a = out[-1].assignment
    assert a.active_lane == "B" and a.mode == "normal"
    assert a.sources["A"]["p3"] == "other" and a.sources["B"]["p3"] == "own"
    assert a.channels["p3"] == (2,)
    iso = rig.events("fault_isolated")
    assert [(e.detail["signal"], e.detail["channel"], e.detail["state"]) for e in iso] == [
        ("p3", 1, "hard")]
    assert out[sw[0].k].assignment.epoch == out[k0 - 1].assignment.epoch + 1
    for e in rig.events():
        assert e.t == e.k / 100.0 and e.t_wall > 0


def test_hard_fault_on_standby_channel_does_not_switch() -> None:
    rig = SynthRig(seed=3, faults={("ngg", 2): step_fault(200, _hard("ngg"))})
    out = rig.run(400)
    assert not rig.events("lane_switched")
    a = out[-1].assignment
    assert a.active_lane == "A" and a.sources["B"]["ngg"] == "other"


def test_both_channels_hard_go_virtual_and_conservative() -> None:
    rig = SynthRig(seed=4, common={"texh": step_fault(200, _hard("texh"))})
    out = rig.run(400)
    a = out[-1].assignment
    assert a.sources["A"]["texh"] == a.sources["B"]["texh"] == "virtual"
    assert a.channels["texh"] == () and a.kappa["texh"] == 0.0
    assert a.mode == "conservative"
    assert not rig.events("lane_switched")  # neither lane is cleaner


def test_drift_both_soft_first_then_hard() -> None:
    per_frame = 0.02 * SIGMA_A["texh"]  # 2 sigma_a per second
    rig = SynthRig(seed=5, common={"texh": ramp_fault(300, per_frame)})
    out = rig.run(1300)
    iso = rig.events("fault_isolated")
    assert [e.detail["state"] for e in iso] == ["soft", "soft", "hard", "hard"]
    modes = rig.events("mode_changed")
    assert modes[0].detail["to"] == "conservative" and modes[0].k == iso[0].k
    kappa = [o.assignment.kappa["texh"] for o in out]
    k_soft, k_hard = iso[0].k, iso[3].k  # both channels hard
    assert kappa[k_soft] < 1.0 and 0.0 < kappa[(k_soft + k_hard) // 2] < 1.0
    assert kappa[k_hard] == 0.0
    srcs = [e for e in rig.events("source_changed") if e.detail["signal"] == "texh"]
    assert srcs and all(e.k == k_hard and e.detail["to"] == "virtual" for e in srcs)


def test_soft_fault_conservative_no_switch() -> None:
    rig = SynthRig(seed=6, faults={("t3", 1): step_fault(100, 6.0 * SIGMA_A["t3"])})
    out = rig.run(400)
    assert out[-1].assignment.mode == "conservative"
    assert out[-1].assignment.active_lane == "A"
    assert out[-1].assignment.channels["t3"] == (2,)


def test_lane_that_stops_is_replaced() -> None:
    rig = SynthRig(seed=7, lane_alive={"A": lambda k: k < 300})
    out = rig.run(400)
    f = rig.events("lane_fault")
    assert [(e.detail["lane"], e.detail["fault"]) for e in f] == [("A", "stopped")]
    assert f[0].k - 300 <= SupervisorConfig().lane.command_deadline_frames + 1
    assert out[-1].assignment.active_lane == "B"
    assert rig.events("lane_switched")[0].k == f[0].k


def _run_with_lane_a_token_until(rig: SynthRig, frames: int, k_gone: int) -> None:
    """Step the rig over zenoh-like liveliness: lane A's token is gone from ``k_gone``."""
    for _ in range(frames):
        inp = rig.frame_inputs(rig.k)
        alive = {"lane_A": rig.k < k_gone, "lane_B": True, "plant": True}
        o = rig.sup.step(msgspec.structs.replace(inp, alive=alive))
        rig.last_epoch = o.assignment.epoch
        rig.outputs.append(o)
        rig.k += 1


def test_a_lane_whose_liveliness_token_goes_is_replaced_at_once() -> None:
    """Over zenoh a killed process's token vanishes in milliseconds: no command deadline."""

    rig = SynthRig(seed=7, lane_alive={"A": lambda k: k < 300})
    _run_with_lane_a_token_until(rig, 400, 300)
    f = rig.events("lane_fault")
    assert [(e.detail["lane"], e.detail["fault"], e.k) for e in f] == [("A", "stopped", 300)]
    assert "liveliness" in f[0].detail["detail"]
    assert rig.events("lane_switched")[0].k == 300
    assert rig.outputs[-1].assignment.active_lane == "B"


def test_a_lane_that_ended_after_this_frame_s_command_has_not_stopped() -> None:
    """A lane that ran to its last frame and exited: the supervisor, stepping that frame
    late, has its command and sees its token gone. The command says it lived through the
    frame; the next frame's missing command is the one that counts."""

    rig = SynthRig(seed=7, lane_alive={"A": lambda k: k <= 300})
    _run_with_lane_a_token_until(rig, 302, 300)
    f = rig.events("lane_fault")
    assert [(e.detail["lane"], e.detail["fault"], e.k) for e in f] == [("A", "stopped", 301)]


def test_a_token_never_seen_is_not_a_fault() -> None:
    """Before a lane's token first shows (slow start), only the deadlines apply."""

    rig = SynthRig(seed=7)
    for _ in range(200):
        inp = rig.frame_inputs(rig.k)
        o = rig.sup.step(msgspec.structs.replace(inp, alive={"lane_A": False}))
        rig.last_epoch = o.assignment.epoch
        rig.outputs.append(o)
        rig.k += 1
    assert rig.events("lane_fault") == []


def test_lane_that_returns_nan_is_replaced() -> None:
    rig = SynthRig(seed=8, lane_wf={"A": lambda k: math.nan if k >= 250 else 1.1})
    out = rig.run(300)
    f = rig.events("lane_fault")
    assert [(e.detail["lane"], e.detail["fault"]) for e in f] == [("A", "invalid")]
    assert f[0].detail["detail"].startswith("rejected at the edge (non_finite): ")
    assert "wf_demand" in f[0].detail["detail"]
    assert f[0].k == 250 + SupervisorConfig().lane.invalid_persistence - 1
    assert out[-1].assignment.active_lane == "B"


def test_lane_over_the_command_limit_is_replaced() -> None:
    """Beyond the contract's command limit the edge rejects the command: invalid, as NaN."""
    over = WF_COMMAND_MAX_KGPS + 0.5
    rig = SynthRig(seed=8, lane_wf={"A": lambda k: over if k >= 250 else 1.1})
    out = rig.run(300)
    f = rig.events("lane_fault")
    assert [(e.detail["lane"], e.detail["fault"]) for e in f] == [("A", "invalid")]
    assert f[0].detail["detail"].startswith("rejected at the edge (out_of_range): ")
    assert f[0].k == 250 + SupervisorConfig().lane.invalid_persistence - 1
    assert out[-1].assignment.active_lane == "B"


def test_hung_lane_and_wrong_epoch() -> None:
    rig = SynthRig(seed=9, heartbeat_stuck={"B": 100}, epoch_offset={"A": 0})
    rig.run(200)
    f = rig.events("lane_fault")
    assert [(e.detail["lane"], e.detail["fault"]) for e in f] == [("B", "hung")]
    assert not rig.events("lane_switched")  # standby lane: event only
    rig2 = SynthRig(seed=9, epoch_offset={"A": 5})
    out = rig2.run(50)
    f = rig2.events("lane_fault")
    assert f and f[0].detail["lane"] == "A" and "not issued" in f[0].detail["detail"]
    assert out[-1].assignment.active_lane == "B"


def test_standby_lane_fault_blocks_switch() -> None:
    rig = SynthRig(seed=10, lane_alive={"B": lambda k: k < 100},
                   faults={("npt", 1): step_fault(300, _hard("npt"))})
    out = rig.run(400)
    assert out[-1].assignment.active_lane == "A"
    assert out[-1].assignment.sources["A"]["npt"] == "other"


def test_virtual_lost_and_restored() -> None:
    rig = SynthRig(seed=11, virtual_alive=lambda k: not 200 <= k < 400)
    out = rig.run(600)
    lost, back = rig.events("virtual_lost"), rig.events("virtual_restored")
    assert len(lost) == 1 and len(back) == 1
    # no estimate handed in is a loss at once (staleness counts only for old estimates)
    assert lost[0].k == 200 and lost[0].detail["reason"] == "no estimate"
    assert back[0].k == 400
    assert out[300].assignment.mode == "conservative"
    assert out[300].diagnosis.extra["virtual"] is False
    assert out[-1].assignment.mode == "normal"


def test_cross_check_only_without_virtual() -> None:
    rig = SynthRig(seed=12, virtual_alive=lambda k: k < 100,
                   faults={("ngg", 1): step_fault(300, _hard("ngg"))})
    out = rig.run(400)
    assert [e.detail["signal"] for e in rig.events("crosscheck_unresolved")] == ["ngg"]
    assert out[-1].diagnosis.state["ngg"] == ("ok", "ok")  # cannot tell which channel
    assert out[-1].assignment.mode == "conservative"


def test_reset_accepted_only_back_in_band() -> None:
    k0, k1 = 100, 300
    rig = SynthRig(seed=13, faults={("wf", 2): lambda k: _hard("wf") if k0 <= k < k1 else 0.0})
    out = rig.run(200, requests={150: [ResetRequest(k=150, t=1.5, src="tool")]})
    rej = rig.events("reset_rejected")
    assert rej and "wf/2" in rej[0].detail["refused"]
    (no,) = next(o.answers for o in out if o.answers)  # the answer a get's reply carries
    assert not no.accepted and no.event is rej[0] and no.why.startswith("wf/2: ")
    out = rig.run(300, requests={450: [ResetRequest(k=450, t=4.5, src="tool", what="wf")]})
    acc = rig.events("reset_accepted")
    assert acc and acc[0].detail["cleared"] == ["wf/2"]
    (yes,) = next(o.answers for o in out if o.answers)
    assert yes.accepted and yes.event is acc[0] and yes.why == ""
    assert out[-1].diagnosis.state["wf"] == ("ok", "ok")
    assert out[-1].assignment.sources["B"]["wf"] == "own"


def test_epoch_rises_with_every_decision() -> None:
    rig = SynthRig(seed=14, faults={("ngg", 1): step_fault(100, _hard("ngg")),
                                    ("t3", 2): step_fault(200, 6.0 * SIGMA_A["t3"])})
    out = rig.run(400)
    epochs = [o.assignment.epoch for o in out]
    assert all(b >= a for a, b in itertools.pairwise(epochs))
    decisions = rig.events("decision")
    assert [e.detail["epoch"] for e in decisions] == list(range(1, len(decisions) + 1))
    assert len(decisions) >= 3


@settings(max_examples=60, deadline=None)
@given(st.lists(st.dictionaries(st.sampled_from(SIGNALS),
                                st.floats(allow_nan=True, allow_infinity=True)),
                min_size=1, max_size=30))
def test_garbage_readings_never_crash(values: list[dict[str, float]]) -> None:
    sup = Supervisor(SupervisorConfig(), thresholds())
    for k, v in enumerate(values):
        frames = tuple(SensorFrame(k=k, t=k / 100, src="plant", channel=c,
                                   values={**LEVEL, **v}) for c in (1, 2))
        out = sup.step(SupervisorInputs(sensors=frames))  # type: ignore[arg-type]
        for sig in SIGNALS:
            assert set(out.diagnosis.state[sig]) <= {"ok", "soft", "hard"}
            assert 0.0 <= out.assignment.kappa[sig] <= 1.0
        codec.decode(codec.encode(out.diagnosis), type(out.diagnosis))


def test_no_isolation_while_the_tuner_settles() -> None:
    import dataclasses

    th = dataclasses.replace(thresholds(), settle_s=2.0)
    rig = SynthRig(seed=15, th=th, faults={("t3", 1): step_fault(50, _hard("t3"))})
    out = rig.run(300)
    assert out[100].diagnosis.extra["settling"] is True
    assert out[100].diagnosis.state["t3"] == ("ok", "ok")  # cross-check only
    assert [e.detail["signal"] for e in rig.events("crosscheck_unresolved")] == ["t3"]
    iso = rig.events("fault_isolated")
    assert [(e.detail["channel"], e.detail["state"]) for e in iso] == [(1, "hard")]
    # Confirmed with the usual persistence, counted from the first frame after settling.
    assert iso[0].k == 200 + SupervisorConfig().hard.persistence - 1


def test_settle_time_restarts_after_a_virtual_dropout() -> None:
    import dataclasses

    th = dataclasses.replace(thresholds(), settle_s=1.0)
    rig = SynthRig(seed=16, th=th, virtual_alive=lambda k: not 300 <= k < 320)
    out = rig.run(600)
    assert out[250].diagnosis.extra["settling"] is False
    back = rig.events("virtual_restored")[0].k
    assert out[back + 50].diagnosis.extra["settling"] is True
    assert out[back + 100].diagnosis.extra["settling"] is False


def test_outside_the_calibrated_envelope_is_an_event_and_no_common_mode() -> None:
    # Envelope case: a 310 K day on thresholds measured at ISO ambient. The supervisor says
    # it is outside, and a disagreement of both agreeing texh channels with the model is not
    # declared there (the model error is unmeasured); back inside, the same is a fault.
    import dataclasses

    import msgspec

    th = dataclasses.replace(thresholds(), envelope={"t0": (280.0, 296.0)})
    size = HARD * SIGMA_A["texh"]
    rig = SynthRig(seed=21, th=th, common={"texh": lambda k: size if 300 <= k < 700 or
                                           k >= 1200 else 0.0})

    def run(n: int, t0: float) -> list:
        out = []
        for _ in range(n):
            inp = rig.frame_inputs(rig.k)
            frames = tuple(msgspec.structs.replace(f, values={**f.values, "t0": t0})
                           for f in inp.sensors)
            o = rig.sup.step(msgspec.structs.replace(inp, sensors=frames))
            rig.last_epoch = o.assignment.epoch
            out.append(o)
            rig.k += 1
        rig.outputs += out
        return out

    run(100, 288.0)
    out = run(900, 310.0)  # common texh error from frame 300 to 700: not a fault out here
    ev = rig.events("outside_envelope")
    assert [(e.detail["reading"], e.k) for e in ev] == [("t0", ev[0].k)] and ev[0].k < 400
    assert out[-1].diagnosis.extra["outside_envelope"] == ["t0"]
    assert not rig.events("fault_isolated")
    assert rig.events("model_disagreement")
    run(300, 288.0)  # back inside; the common error returns at frame 1200
    assert [e.detail["reading"] for e in rig.events("inside_envelope")] == ["t0"]
    iso = [(e.detail["signal"], e.detail["reason"]) for e in rig.events("fault_isolated")]
    assert iso == [("texh", "common_mode"), ("texh", "common_mode")]


def test_each_diagnosis_keeps_the_coefficient_counters_of_its_frame() -> None:
    # The monitor counts rejected steady windows in its summary in place; a published
    # message must keep the count of its own frame (as an encoded one does).
    from bus.messages import Diagnosis
    from deploy.rig.inprocess import run_scenario
    from plant.scenario import load_scenario

    diagnoses: list[Diagnosis] = []
    run_scenario(load_scenario("no_fault").with_duration(6.0),
                 lambda key, msg: diagnoses.append(msg) if isinstance(msg, Diagnosis) else None,
                 with_virtual=True, with_supervisor=True)
    counts = [d.extra["coefficients"]["outside_envelope"] + d.extra["coefficients"]["off_map"]
              + d.extra["coefficients"]["points"] for d in diagnoses]
    assert counts == sorted(counts) and counts[0] < counts[-1]


def _stale_epoch_run(stale: Iterable[int], frames: int) -> SynthRig:
    """Lane A sends the epoch of frame 0 over ``stale`` (as after a stall), its own else;
    the virtual estimate drops out for frames 50-59, so the epoch rises twice before."""
    rig = SynthRig(seed=12, virtual_alive=lambda k: not 50 <= k < 60)
    stale = set(stale)
    for _ in range(frames):
        inp = rig.frame_inputs(rig.k)
        if rig.k in stale:
            inp.lane_commands["A"] = msgspec.structs.replace(inp.lane_commands["A"], epoch=1)
            inp.lane_status["A"] = msgspec.structs.replace(inp.lane_status["A"], epoch=1)
        o = rig.sup.step(inp)
        rig.last_epoch = o.assignment.epoch
        rig.outputs.append(o)
        rig.k += 1
    return rig


def test_a_lane_latched_on_a_stale_epoch_rejoins_as_standby_after_the_hold_off() -> None:
    holdoff = SupervisorConfig().lane.rejoin_holdoff_frames
    rig = _stale_epoch_run(range(100, 120), 400)
    f = rig.events("lane_fault")
    assert [(e.detail["lane"], e.detail["fault"]) for e in f] == [("A", "invalid")]
    assert "outdated" in f[0].detail["detail"]
    back = rig.events("lane_rejoined")
    assert [(e.detail["lane"], e.detail["fault"], e.detail["role"]) for e in back] == [
        ("A", "invalid", "standby")]
    # the hold-off counts from the first valid command (frame 120), as for a restarted lane
    assert back[0].k == 120 + holdoff
    assert rig.events("lane_switched")[0].detail["to"] == "B"
    assert rig.outputs[-1].assignment.active_lane == "B"  # control does not move back
    assert rig.outputs[119].diagnosis.extra["lane_fault"]["A"] == "invalid"
    assert rig.outputs[-1].diagnosis.extra["lane_fault"]["A"] == ""


def test_a_lane_whose_invalid_commands_persist_stays_out() -> None:
    rig = _stale_epoch_run(range(100, 400), 400)
    assert [e.detail["fault"] for e in rig.events("lane_fault")] == ["invalid"]
    assert rig.events("lane_rejoined") == []
    # one stale command inside the hold-off restarts it: a lane that flaps stays out
    rig = _stale_epoch_run([100, 101, 160, 220, 280, 340], 430)
    assert [e.detail["fault"] for e in rig.events("lane_fault")] == ["invalid"]
    assert rig.events("lane_rejoined") == []

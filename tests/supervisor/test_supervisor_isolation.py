"""Per-signal isolation beyond the triplex rules, on synthetic readings: the duplex witness,
noise faults, common mode that needs a witnessed departure, the anchor after one channel is
isolated, a step of the model, and an engine beyond the transducer's span."""

from __future__ import annotations

import numpy as np
import pytest
from supervisor_synth import diagnoser, feed, feed_model

from supervisor.config import SignalThresholds, SupervisorConfig
from supervisor.logic import SignalDiagnoser


def test_duplex_witness_follows_a_drifting_hard_channel() -> None:
    # Channel 1 drifts (2.5 sigma_a/s) until hard, and keeps drifting; 3 s later channel 2
    # gets a bias the same way, smaller than the drift's progress since: a witness that took
    # the hard channel as fixed would see channel 2 move the other way and refuse it.
    d = diagnoser()
    rng = np.random.default_rng(14)
    feed(d, 100, rng)
    drift = lambda k: 0.05 * k  # noqa: E731
    steps = feed(d, 1200, rng, b1=drift)
    assert d.state == ["hard", "ok"]
    k_hard = next(i for i, s in enumerate(steps) for x in s.isolated if x.state == "hard")
    assert k_hard < 1200 - 300  # the witness's reference is fitted
    later = feed(d, 400, rng, b1=lambda k: drift(k + 1200), b2=lambda k: 12.0 * (k >= 100))
    iso = [(x.channel, x.state, x.reason) for s in later for x in s.isolated]
    assert iso == [(2, "soft", "duplex")], iso


def _feed_noisy(d: SignalDiagnoser, n: int, rng, factor=(1.0, 1.0), model=None, level=700.0):
    """Zero-mean channels with noise ``factor`` x sigma, against a virtual value off by
    ``model(frame)`` (the model's error, common to both channels)."""
    steps = []
    for k in range(n):
        z1 = level + factor[0] * rng.normal()
        z2 = level + factor[1] * rng.normal()
        steps.append(d.step((z1, z2), level - (model(k) if model else 0.0)))
    return steps


def _wandering_model(rng, n: int) -> list[float]:
    # A model error that jumps and swings within tau_min: jumps of up to 8 sigma (4 sigma_a)
    # every 1.5 s and a 1 Hz swing of 1.5 sigma_a, as in fast transients.
    jumps = np.repeat(rng.uniform(-4.0, 4.0, n // 150 + 1), 150)[:n]
    return list(jumps + 3.0 * np.sin(2 * np.pi * np.arange(n) / 100.0))


@pytest.mark.parametrize("channel", [1, 2])
@pytest.mark.parametrize("factor", [3.0, 6.0])
def test_noise_fault_is_placed_on_its_channel(channel: int, factor: float) -> None:
    # A zero-mean noise fault moves neither filtered residual; the split of the channel
    # difference's variance places it, through a model error that moves fast.
    d = diagnoser()
    rng = np.random.default_rng(21 + channel)
    model = _wandering_model(rng, 1000)
    _feed_noisy(d, 300, rng, model=lambda k: model[k])
    f = (factor, 1.0) if channel == 1 else (1.0, factor)
    steps = _feed_noisy(d, 700, rng, factor=f, model=lambda k: model[300 + k])
    iso = [(i, x.channel, x.state, x.reason) for i, s in enumerate(steps) for x in s.isolated]
    assert iso and iso[0][1] == channel
    assert all(x[1] == channel for x in iso)
    assert iso[0][0] < 500  # within 5 s at 100 Hz (cross-check confirmation + 1 s)
    assert any(s.confirmed for s in steps)
    assert d.state[2 - channel] == "ok"


def test_noise_split_ignores_a_moving_model_on_healthy_channels() -> None:
    d = diagnoser()
    rng = np.random.default_rng(31)
    model = _wandering_model(rng, 6000)
    steps = _feed_noisy(d, 6000, rng, model=lambda k: model[k])
    assert max(d._noise.q) < 2.0
    assert not any(x.reason == "noise" for s in steps for x in s.isolated)


def test_noisy_disagreement_not_placed_is_reported() -> None:
    # Both channels equally noisy (3 x sigma): the cross-check confirms, the split cannot say
    # which: reported as unresolved after unplaced_s, never left silent.
    d = diagnoser()
    rng = np.random.default_rng(32)
    _feed_noisy(d, 200, rng)
    steps = _feed_noisy(d, 800, rng, factor=(3.0, 3.0))
    assert any(s.confirmed for s in steps)
    assert d.state == ["ok", "ok"]
    assert sum(s.unresolved for s in steps) == 1


def test_common_mode_needs_a_witnessed_departure() -> None:
    # Both channels agree and the model is off from the first frame it is judged (an
    # estimate that never fitted this signal): no common-mode declaration. The same offset
    # arising after the channels agreed with the model is one.
    d = diagnoser()
    rng = np.random.default_rng(41)
    steps = feed_model(d, 400, rng, model_error=40.0)
    assert d.state == ["ok", "ok"] and not any(s.isolated for s in steps)
    assert d.model_disagreement
    d = diagnoser()
    feed_model(d, 100, rng)
    feed_model(d, 400, rng, model_error=40.0)
    assert d.state == ["hard", "hard"]
    # After the estimate drops out and comes back, agreement must be seen again.
    d.reset(1), d.reset(2)
    feed(d, 5, rng, virtual=False)
    steps = feed_model(d, 400, rng, model_error=40.0)
    assert not any(s.isolated for s in steps)


def _feed_degraded(d: SignalDiagnoser, n: int, rng, reading=lambda k: 0.0,
                   model=lambda k: 0.0, level=700.0) -> list:
    """Both channels read ``level + reading(k)`` (plus noise) against a model at
    ``level + model(k)``, while another signal is degraded."""
    return [d.step((level + reading(k) + rng.normal(), level + reading(k) + rng.normal()),
                   level + model(k), False, True) for k in range(n)]


def test_common_mode_while_another_signal_is_degraded_needs_a_step_of_the_readings() -> None:
    rng = np.random.default_rng(43)
    # A step of both readings (30 sigma_a): declared common-mode hard, as without the guard.
    d = diagnoser()
    feed_model(d, 100, rng)
    steps = _feed_degraded(d, 100, rng, reading=lambda k: 60.0)
    assert d.state == ["hard", "hard"]
    assert {x.reason for s in steps for x in s.isolated} == {"common_mode"}
    # The model jumps by the same amount with the readings steady (a roll-back): nothing.
    d = diagnoser()
    feed_model(d, 100, rng)
    steps = _feed_degraded(d, 300, rng, model=lambda k: -60.0)
    assert d.state == ["ok", "ok"] and not any(s.isolated for s in steps)
    assert d.model_disagreement
    # The model drifts away slowly (2 sigma_a/s): nothing while another signal is degraded,
    # common-mode hard when none is.
    for degraded, want in ((True, ["ok", "ok"]), (False, ["hard", "hard"])):
        d = diagnoser()
        feed_model(d, 100, rng)
        for k in range(800):
            z = (700.0 + rng.normal(), 700.0 + rng.normal())
            d.step(z, 700.0 - 0.04 * k, False, degraded)
        assert d.state == want, degraded


def test_duplex_witness_gap_measures_a_move_of_the_last_channel() -> None:
    # Channel 1 goes hard on a bias step; from the frame its reference is set the witness
    # reads no move (under the 3 sigma that takes a signal out of the tuner: the filter's
    # settling after the step is not a move) until channel 2 moves, and then about its size.
    d = diagnoser()
    rng = np.random.default_rng(47)
    feed(d, 100, rng)
    gaps = []
    for _ in range(600):
        d.step((760.0 + rng.normal(), 700.0 + rng.normal()), 700.0)
        gaps.append(d.witness_gap)
    assert d.state == ["hard", "ok"] and d._witness_ref.line is not None
    assert max(gaps) < 3.0, max(gaps)
    feed(d, 300, rng, b1=60.0, b2=5.0)
    assert 4.0 < d.witness_gap < 6.0, d.witness_gap


def test_duplex_second_fault_inside_the_witness_window_is_seen() -> None:
    # Channel 2 moves 0.2 s after channel 1 went hard, inside the second over which the
    # witness's reference is set: the reference is the level before that step, so the move
    # is witnessed and channel 2 is declared.
    d = diagnoser()
    rng = np.random.default_rng(53)
    feed(d, 100, rng)
    k_hard, iso = None, []
    for k in range(600):
        b2 = 12.0 if k_hard is not None and k >= k_hard + 20 else 0.0
        st = d.step((760.0 + rng.normal(), 700.0 + b2 + rng.normal()), 700.0)
        if k_hard is None and st.isolated:
            k_hard = k
        iso += [(x.channel, x.state, x.reason) for x in st.isolated]
    assert iso[0][0] == 1 and (2, "soft", "duplex") in iso, iso


def test_no_witness_reference_while_the_live_channel_is_off_the_model() -> None:
    # Channel 1 out of range, channel 2 biased 15 sigma_a, then channel 1 reads in range
    # again: a reference set now would hold channel 2's bias and hide it; with none, the
    # model judges channel 2 alone, as without a witness.
    d = diagnoser()
    rng = np.random.default_rng(59)
    feed(d, 100, rng)
    feed(d, 50, rng, b1=5000.0)
    assert d.state == ["hard", "ok"]
    steps = []
    for k in range(600):
        z1 = 5000.0 if k < 60 else 740.0 + rng.normal()
        steps.append(d.step((z1, 730.0 + rng.normal()), 700.0))
    iso = [(x.channel, x.state, x.reason) for s in steps for x in s.isolated]
    assert (2, "hard", "duplex") in iso, iso


def test_witnessed_move_leaves_the_tuner_only_when_the_model_sees_it_too() -> None:
    # After channel 1 went hard: a move of channel 2 that the model sees (its residual the
    # same way) is a witnessed move; the engine moving under a stuck channel 1 is not, nor
    # a move the model does not see (a scaled channel 1 as the level changes).
    rng = np.random.default_rng(61)

    def after_hard(ch1, ch2, level) -> list[bool]:
        d = diagnoser()
        feed(d, 100, rng)
        feed(d, 200, rng, b1=60.0)
        assert d.state == ["hard", "ok"]
        moved = []
        for k in range(400):
            x = level(k)
            d.step((ch1(x), ch2(k, x) + rng.normal()), x)
            moved.append(d.witness_moved)
        return moved

    assert any(after_hard(lambda x: x + 60.0 + rng.normal(), lambda k, x: x + 12.0 * (k > 50),
                          lambda k: 700.0))
    ramp = lambda k: 700.0 + 0.2 * k  # noqa: E731 - the engine moves 80 (40 sigma_a)
    assert not any(after_hard(lambda x: 760.0, lambda k, x: x, ramp))
    assert not any(after_hard(lambda x: 1.0857 * x + rng.normal(), lambda k, x: x, ramp))


def test_anchor_after_one_channel_isolated_leaves_the_healthy_channel_alone() -> None:
    # Channel 1 isolated hard on a stuck-like offset of 60 (r_a 30), channel 2 healthy on an
    # exact model; then the tuner re-acquires after a component call (anchored residuals).
    # The anchor is the live channel's offset, not the mean with the isolated one: half of
    # 60 would put channel 2's anchored residual at 15 sigma_a, over tau_max.
    d = diagnoser()
    rng = np.random.default_rng(21)
    feed(d, 100, rng)
    feed(d, 100, rng, b1=60.0)
    assert d.state == ["hard", "ok"]
    iso = []
    for _ in range(500):
        st = d.step((760.0 + rng.normal(), 700.0 + rng.normal()), 700.0,
                    hold_common=True, anchored=True)
        iso += st.isolated
        assert d.last_r_soft[1] < 4.0
    assert iso == [] and d.state == ["hard", "ok"]
    # Released, the residuals are back against the model itself.
    for _ in range(50):
        d.step((760.0 + rng.normal(), 700.0 + rng.normal()), 700.0)
    assert d.state == ["hard", "ok"] and d.last_r_soft[1] < 4.0


def _model_step_rig(virtual_step: float, reading_step: float, also_p3: bool = True,
                    k0: int = 1500):
    """A SynthRig whose t3 model (virtual value) steps by ``virtual_step`` (with
    ``also_p3`` the p3 model too, by as many sigma_a, for that frame) and whose t3 readings
    (both channels) step by ``reading_step`` at frame ``k0``; the frames of its isolations
    of t3."""
    import msgspec
    from supervisor_synth import SIGMA_A, SynthRig, step_fault

    class Rig(SynthRig):
        def frame_inputs(self, k: int):  # type: ignore[no-untyped-def]
            inp = super().frame_inputs(k)
            if inp.virtual is None or k < k0:
                return inp
            vals = msgspec.structs.asdict(inp.virtual.values)
            vals["t3"] += virtual_step
            if also_p3 and k == k0:  # one frame: p3's filtered residuals hardly move
                vals["p3"] += virtual_step / SIGMA_A["t3"] * SIGMA_A["p3"]
            return msgspec.structs.replace(inp, virtual=msgspec.structs.replace(
                inp.virtual, values=vals))

    rig = Rig(seed=4, common={"t3": step_fault(k0, reading_step)})
    rig.run(k0 + 400)
    return [e.k for e in rig.events("fault_isolated") if e.detail["signal"] == "t3"]


def test_a_step_of_the_model_is_not_a_common_mode_fault_of_the_sensors() -> None:
    # The model jumps 12 sigma_a away from two signals' readings at once (a tuner roll-back,
    # seed 1 eq. 13; p3 comes back the next frame), the readings do not: no common-mode
    # declaration for
    # model_step_hold_s; the offset that stays is then judged as before (a component test,
    # had it explained it, would have taken it).
    from supervisor_synth import SIGMA_A

    hold = 100  # model_step_hold_s, 1 s at 100 Hz
    ks = _model_step_rig(-12.0 * SIGMA_A["t3"], 0.0)
    assert ks and min(ks) > 1500 + hold
    # The model stepping on t3 alone (a roll-back undoing a sensor's absorption) and both
    # channels' readings stepping are sensor faults, declared at once.
    ks = _model_step_rig(-12.0 * SIGMA_A["t3"], 0.0, also_p3=False)
    assert ks and max(ks) <= 1500 + 10
    ks = _model_step_rig(0.0, 12.0 * SIGMA_A["t3"])
    assert ks and max(ks) <= 1500 + 10


def _beyond(z1: float, z2: float, zv: float | None, n: int = 50) -> SignalDiagnoser:
    d = SignalDiagnoser("npt", SignalThresholds(sigma=3.0, sigma_a=4.5, tau_min=14.0,
                                                tau_max=58.0), SupervisorConfig())
    rng = np.random.default_rng(8)
    for _ in range(100):
        d.step((8000.0 + 3 * rng.normal(), 8000.0 + 3 * rng.normal()), 8000.0)
    for k in range(n):
        d.step((z1 + 10 * k + 3 * rng.normal(), z2 + 10 * k + 3 * rng.normal()),
               None if zv is None else zv + 10 * k)
    return d


def test_an_engine_beyond_the_span_is_not_a_sensor_fault() -> None:
    # npt span 0-9000 rpm. Both channels and the model over it together: the engine.
    d = _beyond(9005.0, 9002.0, 9010.0)
    assert d.state == ["ok", "ok"] and d.beyond_range == (1, 2)
    # One channel over the span, the other just inside and agreeing: the same.
    d = _beyond(9001.0, 8996.0, 9000.0, n=1)
    assert d.state == ["ok", "ok"] and d.beyond_range == (1,)
    # Without a model, the two agreeing channels corroborate each other.
    assert _beyond(9005.0, 9002.0, None).state == ["ok", "ok"]
    # A channel alone out of the span, the other where the model is: a sensor fault.
    d = _beyond(9900.0, 8000.0, 8000.0, n=1)
    assert d.state == ["hard", "ok"] and d.beyond_range == ()
    # Both channels forced to the same reading out of the span, the model elsewhere: both
    # are sensor faults (a common out-of-range fault, not the engine).
    d = _beyond(9900.0, 9900.0, 8000.0, n=1)
    assert d.state == ["hard", "hard"]

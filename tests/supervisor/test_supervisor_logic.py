"""Residuals, thresholds file, and per-signal isolation on synthetic residual sequences."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from supervisor_synth import SIGMA, diagnoser, feed, feed_model, thresholds

from bus.errors import ConfigError
from supervisor.config import (
    Confirmation,
    SignalThresholds,
    SupervisorConfig,
    load_thresholds,
    thresholds_to_toml,
)
from supervisor.logic import SignalDiagnoser
from supervisor.residuals import correction_factor, cross_check_residual, lowpass_alpha


def test_correction_factor_follows_eq28() -> None:
    assert correction_factor(3.9, 4.0, 10.0) == 1.0
    assert correction_factor(7.0, 4.0, 10.0) == pytest.approx(0.5)
    assert correction_factor(10.5, 4.0, 10.0) == 0.0
    assert correction_factor(math.nan, 4.0, 10.0) == 0.0
    ks = [correction_factor(r, 4.0, 10.0) for r in np.linspace(0, 12, 50)]
    assert all(a >= b for a, b in itertools.pairwise(ks))  # non-increasing


def test_cross_check_threshold_is_a_3_sigma_rule() -> None:
    # Two healthy channels: r_cc ~ |N(0, 2)|; 4.5 leaves well under 0.3 % per sample.
    rng = np.random.default_rng(1)
    z1, z2 = rng.normal(0, 1.0, 200_000), rng.normal(0, 1.0, 200_000)
    r = np.abs(z1 - z2) / 1.0
    assert cross_check_residual(3.0, 1.0, 0.5) == 4.0
    assert (r > 4.5).mean() < 0.003
    assert (r > 3.0).mean() > 0.01  # the threshold is not so loose that nothing crosses


def test_lowpass_alpha() -> None:
    assert lowpass_alpha(0.0, 0.01) == 1.0
    assert lowpass_alpha(0.3, 0.01) == pytest.approx(1 - math.exp(-0.01 / 0.3))


def test_thresholds_round_trip_and_validation(tmp_path) -> None:
    th = thresholds()
    p = tmp_path / "th.toml"
    p.write_text(thresholds_to_toml(th))
    back = load_thresholds(p)
    assert back.signals["texh"].sigma == pytest.approx(SIGMA["texh"])
    bad = thresholds_to_toml(th).replace("tau_max = 10.0", "tau_max = 3.0", 1)
    p.write_text(bad)
    with pytest.raises(ConfigError, match=r"th.toml: field 'signals\.ngg\.tau_max'"):
        load_thresholds(p)
    p.write_text(thresholds_to_toml(th).replace("[signals.wf]", "[signals.wff]"))
    with pytest.raises(ConfigError, match=r"signals\.w"):
        load_thresholds(p)
    p.write_text(thresholds_to_toml(th).replace("sigma = 5.0", 'sigma = "x"', 1))
    with pytest.raises(ConfigError, match=r"signals\.ngg\.sigma'.*a number"):
        load_thresholds(p)
    with pytest.raises(ConfigError, match="not found"):
        load_thresholds(tmp_path / "missing.toml")


def test_bad_confirmation_is_refused() -> None:
    with pytest.raises(ValueError):
        Confirmation(persistence=0)
    with pytest.raises(ValueError):
        Confirmation(hysteresis=1.5)


def test_healthy_noise_declares_nothing() -> None:
    d = diagnoser()
    steps = feed(d, 5000, np.random.default_rng(2))
    assert d.state == ["ok", "ok"]
    assert not any(s.confirmed for s in steps)


@pytest.mark.parametrize("channel", [1, 2])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_hard_bias_isolated_on_its_channel(channel: int, sign: float) -> None:
    d = diagnoser()
    rng = np.random.default_rng(3)
    feed(d, 100, rng)
    bias = sign * 30.0  # r_a = 15 > tau_max
    steps = feed(d, 20, rng, b1=bias if channel == 1 else 0.0, b2=bias if channel == 2 else 0.0)
    iso = [(i, x) for i, s in enumerate(steps) for x in s.isolated]
    assert len(iso) == 1
    frame, x = iso[0]
    assert (x.channel, x.state, x.reason) == (channel, "hard", "triplex")
    assert frame == SupervisorConfig().hard.persistence - 1
    assert d.state[channel - 1] == "hard" and d.state[2 - channel] == "ok"


def test_soft_bias_is_soft_and_takes_longer() -> None:
    d = diagnoser()
    rng = np.random.default_rng(4)
    feed(d, 100, rng)
    steps = feed(d, 400, rng, b2=12.0)  # r_a = 6: between tau_min and tau_max
    iso = [(i, x) for i, s in enumerate(steps) for x in s.isolated]
    assert [(x.channel, x.state) for _, x in iso] == [(2, "soft")]
    assert iso[0][0] >= SupervisorConfig().soft.persistence - 1
    assert d.state == ["ok", "soft"]


def test_common_mode_drift_soft_then_hard() -> None:
    d = diagnoser()
    rng = np.random.default_rng(5)
    feed(d, 100, rng)
    ramp = lambda k: 0.05 * k  # noqa: E731 - both channels drift together (seed 1 Fig. 6)
    steps = feed(d, 1000, rng, b1=ramp, b2=ramp)
    iso = [(i, x.channel, x.state, x.reason) for i, s in enumerate(steps) for x in s.isolated]
    states = [x[2] for x in iso]
    assert states == ["soft", "soft", "hard", "hard"]
    assert all(x[3] == "common_mode" for x in iso)
    assert iso[0][0] < iso[2][0]
    assert d.state == ["hard", "hard"]


def test_out_of_range_is_hard_at_once() -> None:
    d = diagnoser()
    rng = np.random.default_rng(6)
    feed(d, 10, rng)
    st = d.step((700.0, 5000.0), 700.0)
    assert [(x.channel, x.state, x.reason) for x in st.isolated] == [(2, "hard", "out_of_range")]
    st = d.step((math.nan, 700.0), 700.0)
    assert [(x.channel, x.reason) for x in st.isolated] == [(1, "out_of_range")]


def test_without_virtual_a_disagreement_is_unresolved() -> None:
    d = diagnoser()
    rng = np.random.default_rng(7)
    steps = feed(d, 50, rng, b1=30.0, virtual=False)
    assert d.state == ["ok", "ok"]
    assert sum(s.unresolved for s in steps) == 1
    assert any(s.confirmed and s.confirmed_by == "cross_check" for s in steps)


def test_duplex_after_one_channel_failed() -> None:
    d = diagnoser()
    rng = np.random.default_rng(8)
    feed(d, 100, rng, b1=40.0)
    assert d.state == ["hard", "ok"]
    steps = feed(d, 400, rng, b1=40.0, b2=-12.0)  # r_a 6: soft on the remaining channel
    iso = [x for s in steps for x in s.isolated]
    assert [(x.channel, x.state, x.reason) for x in iso] == [(2, "soft", "duplex")]


def _model_error_after_hard(d: SignalDiagnoser, rng, ch1) -> list:
    """Channel 1 hard on a bias, then the model walks 30 (r_a 15 > tau_max) off the healthy
    channel 2; ``ch1(z)`` is what channel 1 reads."""
    feed(d, 100, rng)
    feed(d, 100, rng, b1=40.0)
    assert d.state == ["hard", "ok"]
    steps = []
    for k in range(600):
        z = 700.0 + rng.normal()
        steps.append(d.step((ch1(z + 40.0), 700.0 + rng.normal()), z - min(30.0, 0.1 * k)))
    return [x for s in steps for x in s.isolated]


def test_duplex_model_error_is_not_a_fault_while_the_hard_channel_witnesses() -> None:
    # The hard channel still reads (biased): its difference to channel 2 does not move, so
    # the model's error alone does not take the last channel (soft seed 14 of the envelope).
    iso = _model_error_after_hard(diagnoser(), np.random.default_rng(12), lambda z: z)
    assert iso == []


def test_duplex_without_a_witness_is_the_model_alone() -> None:
    # Channel 1 out of range: no witness; the model's residual decides, as before.
    iso = _model_error_after_hard(diagnoser(), np.random.default_rng(13), lambda z: 5000.0)
    assert [(x.channel, x.state, x.reason) for x in iso][-1] == (2, "hard", "duplex")


def test_model_error_on_one_channel_alone_is_not_a_fault() -> None:
    # Only one analytical residual over tau_min while the channels agree: not isolated.
    d = diagnoser()
    rng = np.random.default_rng(9)
    for _ in range(300):  # ch1 r_a ~ 4.75, ch2 r_a ~ 3.5, r_cc ~ 2.5
        d.step((709.5 + 0.3 * rng.normal(), 707.0 + 0.3 * rng.normal()), 700.0)
    assert d.state == ["ok", "ok"]
    assert d.last_r_soft[0] > 4.0


def test_reset_only_when_back_in_band() -> None:
    d = diagnoser()
    rng = np.random.default_rng(10)
    feed(d, 20, rng, b1=30.0)
    assert d.state[0] == "hard"
    ok, why = d.in_band(1)
    assert not ok and "tau_min" in why
    feed(d, 200, rng)  # fault gone
    ok, _ = d.in_band(1)
    assert ok
    d.reset(1)
    assert d.state == ["ok", "ok"]



def test_sporadic_cross_check_noise_does_not_split_a_common_mode_fault() -> None:
    # Both channels drift together; every 7th frame channel 1 carries a one-frame spike that
    # puts the cross-check over its threshold. The spikes must not add up to a hard fault on
    # channel 1 alone: the fault stays common to both channels.
    d = diagnoser()
    rng = np.random.default_rng(11)
    feed(d, 100, rng)
    iso = []
    for k in range(1500):
        drift = 0.02 * k
        spike = 6.0 if k % 7 == 0 else 0.0
        st = d.step((700 + drift + spike + 0.3 * rng.normal(), 700 + drift + 0.3 * rng.normal()),
                    700.0)
        iso += [(x.channel, x.state, x.reason) for x in st.isolated]
    assert ("hard" in {s for _, s, _ in iso})
    hard = [x for x in iso if x[1] == "hard"]
    assert {c for c, _, _ in hard} == {1, 2}
    assert all(r == "common_mode" for _, _, r in hard), iso


@pytest.mark.parametrize("channel", [1, 2])
def test_small_soft_bias_below_the_per_sample_cross_check_is_isolated(channel: int) -> None:
    # Envelope case: a bias of 1.3 x tau_min * sigma_a is 4.1 sigma on ngg, under the raw
    # cross-check threshold of 4.5, and a model error of 1 sigma_a against it keeps the faulty
    # channel's residual under tau_min: before the filtered cross-check nothing was declared.
    d = diagnoser()
    rng = np.random.default_rng(11)
    feed_model(d, 100, rng, model_error=2.0)
    bias = 1.3 * 4.0 * 2.0 * 0.8  # 4.2 sigma, 4.2 sigma_a: r_a = |4.2 - 1| < tau_min
    steps = feed_model(d, 300, rng, b1=bias if channel == 1 else 0.0,
                        b2=bias if channel == 2 else 0.0, model_error=-2.0)
    iso = [(i, x.channel, x.state) for i, s in enumerate(steps) for x in s.isolated]
    assert [x[1:] for x in iso] == [(channel, "soft")]
    assert iso[0][0] <= 300  # within 3 s at 100 Hz
    assert not any(s.unresolved for s in steps)


def test_disagreement_that_cannot_be_placed_is_reported() -> None:
    # Model error opposing the bias by half of it: both channels are as far from the model,
    # so isolation cannot say which one; after unplaced_s it is reported, not left silent.
    d = diagnoser()
    rng = np.random.default_rng(12)
    feed_model(d, 100, rng)
    steps = feed_model(d, 400, rng, b1=6.0, model_error=-3.0)  # e = +1.5, -1.5 sigma_a
    assert d.state == ["ok", "ok"]
    unres = [i for i, s in enumerate(steps) if s.unresolved]
    assert len(unres) == 1 and d.unresolved
    assert unres[0] >= SupervisorConfig().unplaced_s * 100 - 1


def test_protected_signal_is_not_overruled_by_the_model() -> None:
    # Both npt channels agree; the model is off by far more than tau_max: no fault.
    th = SignalThresholds(sigma=1.0, sigma_a=2.0, tau_min=4.0, tau_max=10.0)
    d = SignalDiagnoser("npt", th, SupervisorConfig())
    rng = np.random.default_rng(13)
    steps = feed_model(d, 300, rng, model_error=40.0)
    assert d.state == ["ok", "ok"] and not any(s.isolated for s in steps)
    assert d.model_disagreement and d.common_pattern
    other = diagnoser()  # the same on texh is a common-mode fault (once seen agreeing)
    feed_model(other, 100, rng)
    feed_model(other, 300, rng, model_error=40.0)
    assert other.state == ["hard", "hard"]


def test_model_wide_disagreement_declares_no_common_mode() -> None:
    d = diagnoser()
    rng = np.random.default_rng(14)
    steps = feed_model(d, 300, rng, model_error=40.0, model_wide=True)
    assert d.state == ["ok", "ok"] and not any(s.isolated for s in steps)
    # A one-channel fault is still isolated while the model is off elsewhere (cross-check).
    d = diagnoser()
    steps = feed_model(d, 20, rng, b1=60.0, model_error=8.0, model_wide=True)
    assert [(x.channel, x.state) for s in steps for x in s.isolated] == [(1, "hard")]

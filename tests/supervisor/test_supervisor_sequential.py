"""The sequential test on the channels' difference (supervisor/sequential.py) and its hook in
the residual logic, on synthetic data with fixed seeds; and its settings' validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bus.errors import ConfigError
from supervisor.config import SequentialConfig, SignalThresholds, SupervisorConfig
from supervisor.isolation import place_soft
from supervisor.logic import SignalDiagnoser
from supervisor.node import make_supervisor
from supervisor.sequential import (
    Cusum,
    History,
    SequentialTest,
    arl,
    place_change,
    threshold_for_arl,
)

NU = 2.0 / math.sqrt(2.0)  # a 2 sigma bias on one channel, over the difference's sqrt(2) sigma
H = SequentialConfig().threshold


def _delay(shift: float, rng: np.random.Generator, before: int = 300) -> tuple[int, int]:
    """Frames from the change to the alarm, and the onset estimate's error [frames]."""
    c = Cusum(NU, H)
    for x in rng.normal(0.0, 1.0, before):
        assert not c.step(float(x))
    for k, x in enumerate(rng.normal(shift, 1.0, 5000)):
        if c.step(float(x)):
            return k, (k - c.onset_age)
    raise AssertionError("no alarm")


def test_cusum_detects_the_design_shift_in_the_expected_time() -> None:
    rng = np.random.default_rng(11)
    delays, onsets = zip(*(_delay(NU, rng) for _ in range(200)), strict=True)
    expected = arl(H, NU, NU)  # Siegmund's mean detection delay, about 23 frames
    assert 15.0 < expected < 35.0
    assert abs(np.mean(delays) - expected) < 0.2 * expected
    assert max(delays) < 3.0 * expected
    # The change time estimate (last zero of the decision function) is near the true one.
    assert np.median(np.abs(onsets)) <= 3


def test_cusum_delay_grows_as_the_shift_shrinks_and_either_sign_is_seen() -> None:
    rng = np.random.default_rng(12)
    small = np.mean([_delay(1.5 / math.sqrt(2.0), rng)[0] for _ in range(100)])
    large = np.mean([_delay(-3.0 / math.sqrt(2.0), rng)[0] for _ in range(100)])
    design = np.mean([_delay(NU, rng)[0] for _ in range(100)])
    assert large < design < small < 100  # 1.5 sigma still within a second at 100 Hz


def test_cusum_does_not_fire_on_noise_of_the_documented_level() -> None:
    # Two healthy channels: the difference over sqrt(2) sigma is N(0, 1). Half a million
    # frames (1.4 engine-hours of one signal at 100 Hz), fixed seed: no alarm, and the
    # largest decision function stays well under the threshold.
    rng = np.random.default_rng(13)
    c = Cusum(NU, H)
    top = 0.0
    for block in range(5):
        for x in rng.normal(0.0, 1.0, 100_000):
            assert not c.step(float(x)), f"alarm in block {block}"
            top = max(top, c.statistic)
    assert top < 0.85 * H
    assert top > 5.0  # the statistic does move: the test is not blind


def test_arl_and_its_inverse() -> None:
    h = threshold_for_arl(1e9, NU)
    assert arl(h, NU) == pytest.approx(1e9, rel=1e-6)
    assert arl(H, NU) > 1e10  # the shipped threshold: over 1e10 frames per side
    assert arl(H, NU, 2 * NU) < arl(H, NU, NU) < arl(H, NU, 0.5 * NU)


def test_history_window_means() -> None:
    h = History(10, width=2)
    for k in range(25):
        h.add(None if k == 20 else (float(k), -float(k)))
    # Frames 24, 23, 22, 21 (ages 0-3), frame 20 had no values.
    assert h.means(4, 0) == pytest.approx((22.5, -22.5))
    assert h.means(6, 3) == pytest.approx((20.0, -20.0))  # frames 21 and 19 (20 missing)
    assert h.means(11, 0) is None  # older than the ring holds
    assert h.means(2, 0, least=3) is None


def test_place_change_names_the_channel_that_moved_not_the_model() -> None:
    # Channel 2 moves by +2; the model's error moved by +0.3 on both: channel 2.
    assert place_change((0.0, 0.0, 100.0), (0.3, 2.3, 100.0), 0.25, place_soft) == 1
    # Channel 1 by -2, model error +0.3: channel 1.
    assert place_change((0.0, 0.0, 100.0), (-1.7, 0.3, 100.0), 0.25, place_soft) == 0
    # The model moved by about the change (-1 with channel 1 +2): not placeable.
    assert place_change((0.0, 0.0, 100.0), (1.0, -1.0, 100.0), 0.25, place_soft) is None
    # The engine (the model's value) moved by far more than the change: wait.
    assert place_change((0.0, 0.0, 100.0), (0.0, 2.0, 110.0), 0.25, place_soft) is None


def _residual_run(seed: int, b1: float, b2: float, model=lambda k: 0.0, n0: int = 400,
                  n1: int = 300) -> tuple[list[int | None], SequentialTest]:
    """A sequential test fed a bias from frame n0, noise sigma 1, a common model error."""
    rng = np.random.default_rng(seed)
    t = SequentialTest(NU, H, 100, 50, 10, 0.25, 2000, place_soft)
    out = []
    for k in range(n0 + n1):
        on = k >= n0
        m = model(k)
        z1 = 500.0 + rng.normal() + (b1 if on else 0.0)
        z2 = 500.0 + rng.normal() + (b2 if on else 0.0)
        zv = 500.0 - m
        out.append(t.step((z1 - z2) / math.sqrt(2.0), z1 - zv, z2 - zv, zv))
    return out, t


@pytest.mark.parametrize(("b1", "b2", "channel"), [(2.0, 0.0, 0), (0.0, -2.0, 1),
                                                    (0.0, 1.5, 1)])
def test_sequential_test_places_a_small_bias_on_its_channel(b1, b2, channel) -> None:
    slow = lambda k: 3.0 * math.sin(k / 3000.0)  # noqa: E731 - a slow model error, 3 sigma
    out, t = _residual_run(21, b1, b2, slow)
    assert all(x is None for x in out[:400])
    placed = [k - 400 for k, x in enumerate(out) if x is not None]
    assert placed and placed[0] <= 150  # within 1.5 s at 100 Hz
    assert {out[k + 400] for k in placed} == {channel}
    assert t.alarm


def test_sequential_test_places_nothing_on_two_agreeing_channels() -> None:
    # A common bias (both channels): the difference does not move.
    out, t = _residual_run(22, 3.0, 3.0)
    assert all(x is None for x in out) and not t.alarm


def _drift_run(seed: int, hold_level: float, settle: int, min_gap: float) -> list[int | None]:
    """A drift of 0.1 sigma/s on channel 2 from frame 500, at 100 Hz, noise sigma 1, and a
    model that follows the channels' mean (as the tuner does) until the test holds."""
    rng = np.random.default_rng(seed)
    t = SequentialTest(NU, H, 100, 50, 10, 0.25, 2000, place_soft, hold_level, settle,
                       min_gap, 100)
    out, zv = [], 500.0
    for k in range(4000):
        b = max(k - 500, 0) * 0.001
        z1, z2 = 500.0 + rng.normal(), 500.0 + b + rng.normal()
        if not t.held:
            zv = 500.0 + 0.5 * b  # the model follows the mean of the two channels
        out.append(t.step((z1 - z2) / math.sqrt(2.0), z1 - zv, z2 - zv, zv))
    return out


@pytest.mark.parametrize("seed", [41, 42, 43])
def test_a_drift_is_placed_on_its_channel_against_a_held_model(seed: int) -> None:
    out = _drift_run(seed, 13.5, 12, 1.0)
    placed = [k for k, x in enumerate(out) if x is not None]
    assert placed, "never placed"
    assert {out[k] for k in placed} == {1}
    assert placed[0] < 500 + 3000  # before the drift reached 3 sigma


def test_a_drift_against_a_model_that_follows_it_is_a_coin_toss() -> None:
    # The same drift, the model held only at the alarm and the change placed at once, as
    # before the hold: across seeds the healthy channel is named too.
    named = set()
    for seed in range(41, 53):
        out = _drift_run(seed, H, 0, 0.0)
        named |= {x for x in out if x is not None}
    assert 0 in named


def _moving_run(seed: int, path, err, b2: float = 2.0,
                while_moving: bool = True) -> list[int | None]:
    """A bias b2 on channel 2 from frame 400; the engine's value ``path(k)`` (the model's
    value moves with it) and a common model error ``err(k)``; 100 Hz, noise sigma 1."""
    rng = np.random.default_rng(seed)
    t = SequentialTest(NU, H, 100, 50, 10, 0.25, 2000, place_soft, 13.5, 12, 1.0, 100, 100,
                       while_moving=while_moving)
    out = []
    for k in range(1400):
        y = path(k)
        z1, z2 = y + rng.normal(), y + rng.normal() + (b2 if k >= 400 else 0.0)
        zv = y - err(k)
        out.append(t.step((z1 - z2) / math.sqrt(2.0), z1 - zv, z2 - zv, zv))
    return out


def test_a_bias_during_a_monotonic_move_is_placed_once_every_window_names_it() -> None:
    # The engine rises by 60 sigma over 4 s from frame 300: far more than 3x the bias.
    ramp = lambda k: 500.0 + 60.0 * min(max(k - 300, 0), 400) / 400  # noqa: E731
    out = _moving_run(51, ramp, lambda k: 0.0)
    placed = [k for k, x in enumerate(out) if x is not None]
    assert placed and {out[k] for k in placed} == {1}
    # Not before the hold (~14 frames after the onset) + settle + the latest window +
    # moving_s of windows that all named it.
    assert 400 + 12 + 50 + 100 <= placed[0] < 400 + 400
    # A load-led signal (npt) names nothing while the engine moves.
    assert all(x is None for x in _moving_run(51, ramp, lambda k: 0.0, while_moving=False))


def test_nothing_is_placed_when_the_engine_went_up_and_back() -> None:
    # Up by 60 sigma and back down in 6 s, and a model error that follows the engine's rate
    # (-1.5 sigma on the way up, +1.5 on the way down): against a window before the onset it
    # would name channel 1 on the way down.
    def path(k: int) -> float:
        u = min(max(k - 300, 0), 600)
        return 500.0 + 60.0 * (u / 300 if u < 300 else 2.0 - u / 300)

    def err(k: int) -> float:
        return 0.0 if not 300 <= k < 900 else (-1.5 if k < 600 else 1.5)

    out = _moving_run(52, path, err, b2=0.0)
    assert all(x is None for x in out)
    out = _moving_run(52, path, err, b2=2.0)
    assert 0 not in out


def test_an_echoed_value_places_a_bias_whatever_the_engine_does() -> None:
    # The fuel flow's virtual value is the applied flow (no engine model, no model error
    # that follows the engine): a bias during the same up-and-back move is placed.
    def path(k: int) -> float:
        u = min(max(k - 300, 0), 600)
        return 500.0 + 60.0 * (u / 300 if u < 300 else 2.0 - u / 300)

    rng = np.random.default_rng(53)
    t = SequentialTest(NU, H, 100, 50, 10, 0.25, 2000, place_soft, 13.5, 12, 1.0, 100, 100,
                       engine_model=False)
    out = []
    for k in range(1400):
        y = path(k)
        z1, z2 = y + rng.normal(), y + rng.normal() + (2.0 if k >= 400 else 0.0)
        out.append(t.step((z1 - z2) / math.sqrt(2.0), z1 - y, z2 - y, y))
    placed = [k for k, x in enumerate(out) if x is not None]
    assert placed and {out[k] for k in placed} == {1} and placed[0] < 400 + 200


def _diagnoser(**seq) -> SignalDiagnoser:
    th = SignalThresholds(sigma=1.0, sigma_a=2.0, tau_min=4.0, tau_max=10.0)
    seq = {"enabled": True, **seq}  # the default, said here
    return SignalDiagnoser("texh", th, SupervisorConfig(sequential=SequentialConfig(**seq)))


def _feed(d: SignalDiagnoser, n: int, rng, b1=0.0, b2=0.0):
    steps = []
    for _ in range(n):
        z1 = 700.0 + rng.normal() + b1
        z2 = 700.0 + rng.normal() + b2
        steps.append(d.step((z1, z2), 700.0))
    return steps


@pytest.mark.parametrize("channel", [1, 2])
def test_a_2_sigma_bias_is_isolated_soft_on_its_channel(channel: int) -> None:
    # 2 sigma = 1 sigma_a: far under tau_min (4), under the cross-check's 4.5 sigma.
    d = _diagnoser()
    rng = np.random.default_rng(31)
    _feed(d, 300, rng)
    steps = _feed(d, 400, rng, b1=2.0 if channel == 1 else 0.0, b2=2.0 if channel == 2 else 0.0)
    iso = [(i, x.channel, x.state, x.reason) for i, s in enumerate(steps) for x in s.isolated]
    assert [x[1:] for x in iso] == [(channel, "soft", "sequential")]
    assert iso[0][0] < 250  # 2.5 s
    conf = [s for s in steps if s.confirmed]
    assert [s.confirmed_by for s in conf] == ["sequential"]
    # Without the test the same fault is never declared.
    d = _diagnoser(enabled=False)
    rng = np.random.default_rng(31)
    _feed(d, 300, rng)
    steps = _feed(d, 400, rng, b1=2.0 if channel == 1 else 0.0, b2=2.0 if channel == 2 else 0.0)
    assert not any(s.isolated for s in steps) and d.state == ["ok", "ok"]


def test_healthy_channels_raise_no_sequential_alarm() -> None:
    d = _diagnoser()
    steps = _feed(d, 30_000, np.random.default_rng(32))
    assert not any(s.confirmed or s.isolated for s in steps) and not d.sequential_alarm


def test_a_hard_bias_is_still_hard_first() -> None:
    d = _diagnoser()
    rng = np.random.default_rng(33)
    _feed(d, 300, rng)
    steps = _feed(d, 50, rng, b2=30.0)
    iso = [(x.channel, x.state, x.reason) for s in steps for x in s.isolated]
    assert iso == [(2, "hard", "triplex")]
    assert [s.confirmed_by for s in steps if s.confirmed] == ["cross_check"]


def test_duplex_the_hard_channel_witnesses_a_small_fault_of_the_live_one() -> None:
    d = _diagnoser()
    rng = np.random.default_rng(34)
    _feed(d, 300, rng)
    _feed(d, 200, rng, b1=40.0)  # channel 1 hard (an in-range bias)
    assert d.state == ["hard", "ok"]
    steps = _feed(d, 400, rng, b1=40.0, b2=2.5)
    iso = [(x.channel, x.state, x.reason) for s in steps for x in s.isolated]
    assert iso == [(2, "soft", "sequential")]
    d = _diagnoser(duplex=False)
    rng = np.random.default_rng(34)
    _feed(d, 300, rng)
    _feed(d, 200, rng, b1=40.0)
    steps = _feed(d, 400, rng, b1=40.0, b2=2.5)
    assert not any(s.isolated for s in steps)


@pytest.mark.parametrize(("field", "value", "expected"), [
    ("threshold", -1.0, "sequential.threshold must be a finite number > 0"),
    ("near_frac", 0.6, r"sequential.near_frac must be in \(0, 0.5\)"),
    ("history_s", 0.5, "sequential.history_s must be >= before_s"),
    ("shift_sigma", "x", "a number"),
    ("hold_level", 30.0, r"sequential.hold_level must be <= threshold \(27.0\)"),
    ("min_gap_sigma", -1.0, "sequential.min_gap_sigma must be a finite number >= 0"),
])
def test_sequential_settings_in_a_scenario_are_validated(field, value, expected) -> None:
    with pytest.raises(ConfigError, match=rf"scen\.toml.*sequential.*{expected}"):
        make_supervisor({"sequential": {field: value}}, "scen.toml")
    with pytest.raises(ConfigError, match=r"scen\.toml.*sequential\.nope"):
        make_supervisor({"sequential": {"nope": 1}}, "scen.toml")
    s = make_supervisor({"sequential": {"threshold": 30.0, "duplex": False}}, "scen.toml")
    assert s.config.sequential.threshold == 30.0 and not s.config.sequential.duplex

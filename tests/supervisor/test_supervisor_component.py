"""Component faults told from sensor faults (supervisor/component/): the bounded fit, and
the rig on a component step and on a bias common to both channels."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from deploy.rig.inprocess import build_rig
from plant.scenario import load_scenario, scenario_from_table
from supervisor.component import BOUNDS, FIT_SIGNALS, Jacobian, bounded_lsq, fit_health
from supervisor.config import load_thresholds

SENSOR_EVENTS = ("fault_confirmed", "fault_isolated", "lane_switched")


def test_bounded_lsq_is_lsq_linear() -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        n = int(rng.integers(1, 3))
        A = rng.normal(size=(5, n))
        r = rng.normal(size=5) * 3
        bounds = [tuple(sorted(rng.uniform(-2, 2, size=2))) for _ in range(n)]
        x, rss = bounded_lsq([list(A[:, j]) for j in range(n)], list(r), bounds)
        ref = lsq_linear(A, r, bounds=([b[0] for b in bounds], [b[1] for b in bounds]))
        assert rss == pytest.approx(float(np.sum((A @ ref.x - r) ** 2)), rel=1e-6, abs=1e-9)
        assert x == pytest.approx(list(ref.x), abs=1e-5)


def _jacobian() -> list[list[float]]:
    th = load_thresholds()
    J = Jacobian().at(0.6 * 15e6, 288.15, 101325.0, {}, [th.signals[s].sigma_a
                                                         for s in FIT_SIGNALS])
    assert J is not None
    return J


def test_a_health_change_is_explained_and_a_single_signal_is_not() -> None:
    J = _jacobian()
    rows = [0, 2, 3, 4]  # npt out, as the supervisor fits
    sig = [2.0] * 4
    for pair in itertools.combinations(range(6), 2):
        params = [("comp_eff", "comp_flow", "ct_eff", "ct_flow", "comb_eff", "pt_eff")[j]
                  for j in pair]
        if "comb_eff" in params:
            continue
        dh = [max(BOUNDS[p][0], -0.02) for p in params]
        r = [sum(J[i][j] * d for j, d in zip(pair, dh, strict=True)) for i in rows]
        fit = fit_health([J[i] for i in rows], r, [1.0] * 4, 0.3, sig, rows=rows)
        assert fit.explained, (params, fit)
    # One signal alone (a bias both channels share), 12 sigma_a: not a health change.
    for i in range(4):
        r = [0.0] * 4
        r[i] = 12.0
        fit = fit_health([J[j] for j in rows], r, [1.0] * 4, 0.3, sig, rows=rows)
        assert not fit.explained, (FIT_SIGNALS[rows[i]], fit)


HOT_DAY = load_scenario("component_hot_day")


def _run(sc: object) -> list:
    rig = build_rig(sc, with_virtual=True, with_supervisor=True)  # type: ignore[arg-type]
    events = []
    for _ in range(rig.scenario.frames):
        events += rig.step().events
    return events


def test_a_component_step_is_a_component_fault_and_no_sensor_is_blamed() -> None:
    sc = HOT_DAY.with_duration(30.0)
    events = _run(sc)
    assert not [e for e in events if e.kind in SENSOR_EVENTS], [
        (e.t, e.kind, e.detail) for e in events if e.kind in SENSOR_EVENTS]
    assert not [e for e in events if e.kind == "mode_changed"]
    calls = [e for e in events if e.kind == "component_fault"]
    assert calls and 20.0 <= calls[0].t <= 25.0
    d = calls[0].detail
    assert set(d["losses_pct"]) <= {"comp_eff", "ct_flow", "comp_flow"}
    assert all(v > 0 for v in d["losses_pct"].values())
    assert d["evidence"]["chi2"] <= d["evidence"]["gate"]


def test_a_bias_on_both_channels_stays_a_sensor_fault() -> None:
    table = {"name": "cm_p3", "description": "p3 -1.5 % on both channels", "duration_s": 24.0,
             "seed": 31, "ambient": {"t0_k": 305.0, "p0_pa": 97000.0},
             "health": {"comp_eff": 0.98, "ct_eff": 0.98}, "load": {"initial_frac": 0.65},
             "sensor_faults": [{"signal": "p3", "channel": "both", "kind": "bias",
                                "start_s": 20.0, "value_pct": -1.5}]}
    events = _run(scenario_from_table(table, "cm_p3"))
    assert not [e for e in events if e.kind == "component_fault"]
    iso = [e for e in events if e.kind == "fault_isolated"]
    assert {(e.detail["signal"], e.detail["channel"], e.detail["reason"]) for e in iso} == {
        ("p3", 1, "common_mode"), ("p3", 2, "common_mode")}
    assert iso[0].t <= 20.1  # as fast as without the test: one signal alone opens none


def _diagnose_stale_model(anchored: bool) -> set[int]:
    """t3 on both channels 8 sigma_a above a stale model (a component fault the tuner is
    re-acquiring), then a hard bias on channel 1: the channels declared."""
    from supervisor.config import SupervisorConfig
    from supervisor.logic import SignalDiagnoser

    th = load_thresholds().signals["t3"]
    d = SignalDiagnoser("t3", th, SupervisorConfig())
    rng = np.random.default_rng(5)
    declared: set[int] = set()
    for k in range(900):
        offset = 8.0 * th.sigma_a if k >= 200 else 0.0
        bias = 20.0 * th.sigma_a if k >= 600 else 0.0
        z = 650.0 + offset
        st = d.step((z + bias + rng.normal(0, th.sigma), z + rng.normal(0, th.sigma)), 650.0,
                    hold_common=k >= 200, anchored=anchored and k >= 200)
        declared |= {i.channel for i in st.isolated}
    return declared


def test_a_stale_model_does_not_place_a_one_channel_fault_when_anchored() -> None:
    assert _diagnose_stale_model(anchored=True) == {1}
    # Judged against the stale model, the healthy channel is over tau_max too.
    assert _diagnose_stale_model(anchored=False) == {1, 2}


def test_a_step_of_the_readings_is_abrupt_and_a_lagged_move_is_not() -> None:
    from supervisor.component import ComponentTest
    from supervisor.config import ComponentConfig

    th = load_thresholds()
    sa = [th.signals[s].sigma_a for s in FIT_SIGNALS]
    tm = [th.signals[s].tau_min for s in FIT_SIGNALS]
    for lag_frames, abrupt in ((0.0, True), (4.0, False), (70.0, False)):
        ct = ComponentTest(sa, tm, 100.0, ComponentConfig())
        y = 0.0
        for k in range(60):
            target = 12.0 * sa[3] if k >= 50 else 0.0  # t3, 12 sigma_a
            y = target if lag_frames == 0.0 else y + (target - y) / lag_frames
            ct.filter([0.0, 0.0, 0.0, y, 0.0])
            if k == 53:  # three frames after the change began: when the test judges it
                break
        assert ct.abrupt(3) is abrupt, lag_frames


def _absorbed_calls(step_at_s: float | None, load_step_at_s: float | None = None,
                    declined_at_s: float | None = None, eff_share: float = 0.5,
                    single: frozenset[int] = frozenset()) -> list[dict]:
    """The tuned health of an engine the tuner is still acquiring (comp_flow recovering
    0.1 %/s, ct_flow 0.08 %/s, pt_eff falling 0.3 %/s, as fault-free acquisitions do),
    residuals quiet (the tuner follows), and optionally a foreign-object step it takes up
    within a second (comp_flow -1.4 %, comp_eff -0.7 %), a load step, or a declined test."""
    from supervisor.component import ComponentTest
    from supervisor.config import ComponentConfig

    th = load_thresholds()
    sa = [th.signals[s].sigma_a for s in FIT_SIGNALS]
    tm = [th.signals[s].tau_min for s in FIT_SIGNALS]
    ct = ComponentTest(sa, tm, 100.0, ComponentConfig())
    calls = []
    for k in range(3000):
        t = k / 100.0
        f = 0.0 if step_at_s is None else min(max((t - step_at_s) / 1.0, 0.0), 1.0)
        health = {"comp_eff": 0.98 - 0.014 * eff_share * f,
                  "comp_flow": 0.97 + 0.001 * t - 0.014 * f,
                  "ct_eff": 0.99, "ct_flow": 0.99 + 0.0008 * t, "comb_eff": 1.0,
                  "pt_eff": 1.0 - 0.003 * t}
        load = 0.6 * 15e6 if load_step_at_s is None or t < load_step_at_s else 0.4 * 15e6
        ct.filter([0.0] * len(FIT_SIGNALS))
        if declined_at_s is not None and k == round(declined_at_s * 100):
            ct._decline(k, [0])
        d = ct.absorbed(k, True, (load, 288.15, 101325.0), health, single)
        if d is not None:
            calls.append({"t": t, **d})
    return calls


def test_a_step_the_tuner_took_up_is_called_and_its_trend_is_not() -> None:
    calls = _absorbed_calls(15.0)
    assert len(calls) == 1, calls
    c = calls[0]
    assert c["module"] == "compressor" and c["by"] == "tuner_step"
    assert 15.0 < c["t"] <= 17.0
    assert c["losses_pct"].get("comp_flow", 0.0) > 0.7
    # The acquisition's own trend (1.5 % of pt_eff in 5 s, comp_flow back 0.1 %/s) is not.
    assert _absorbed_calls(None) == []
    # Nor a step that follows a load change (the model's transient error), nor one right
    # after a test the residuals declined (a sensor's pattern the tuner may have taken up).
    assert _absorbed_calls(15.0, load_step_at_s=14.0) == []
    assert _absorbed_calls(15.0, declined_at_s=14.5) == []


def test_a_change_beyond_its_bound_is_not_explained_and_a_tiny_partner_is_dropped() -> None:
    J = _jacobian()
    rows = [0, 2, 3, 4]
    sig = [2.0] * 4
    ct_eff = 2  # HEALTH_PARAMS index

    def fit_of(loss: float, partner: float = 0.0) -> object:
        r = [J[i][ct_eff] * -loss + J[i][0] * -partner for i in rows]
        return fit_health([J[i] for i in rows], r, [1.0] * 4, 0.3, sig, rows=rows)

    fit = fit_of(0.03)
    assert fit.explained and fit.params == ("ct_eff",), fit
    # 9 % of ct_eff: the box (6 %) pins the fit at its bound, which explains nothing.
    assert not fit_of(0.09).explained
    # ct_eff 3 % with comp_eff 0.2 %: the single parameter, not `several`.
    fit = fit_of(0.03, 0.002)
    assert fit.explained and fit.params == ("ct_eff",), fit


class _FixedJacobian:
    """J of the real model at one operating point, for every call (no trims per call)."""

    def __init__(self, J: list[list[float]]) -> None:
        self.J = J
        self.model = Jacobian().model

    def at(self, *args: object) -> list[list[float]]:
        return self.J


def _drift_calls(move: dict[str, float], load_ramp: bool = False,
                 config: object = None) -> list[dict]:
    """60 s of a quiet engine (residuals 0: the tuner follows) whose tuned health moves
    linearly by ``move`` (multiplier units) from 30 s to 50 s, at a steady load or with
    the load ramped from 30 % to 90 % of rated over the same 20 s."""
    from supervisor.component import ComponentTest
    from supervisor.config import ComponentConfig

    th = load_thresholds()
    sa = [th.signals[s].sigma_a for s in FIT_SIGNALS]
    tm = [th.signals[s].tau_min for s in FIT_SIGNALS]
    ct = ComponentTest(sa, tm, 100.0, config or ComponentConfig(),
                       jacobian=_FixedJacobian(_jacobian()))
    calls = []
    base = {"comp_eff": 0.98, "comp_flow": 0.98, "ct_eff": 0.98, "ct_flow": 0.98,
            "comb_eff": 1.0, "pt_eff": 0.98}
    for k in range(6000):
        t = k / 100.0
        f = min(max((t - 30.0) / 20.0, 0.0), 1.0)
        health = {p: v + f * move.get(p, 0.0) for p, v in base.items()}
        load = (0.3 + 0.6 * f if load_ramp else 0.6) * 15e6
        op = (load, 288.15, 101325.0)
        ct.filter([0.0] * len(FIT_SIGNALS))
        d = ct.step(k, [], True, op, health)
        if d is None:
            d = ct.drift(k, True, op, health)
        if d is not None:
            calls.append({"t": t, **d})
    return calls


def test_a_drift_is_called_when_the_measurements_see_it_and_not_otherwise() -> None:
    # A ct_eff loss of 2 % over 20 s: the residuals it would have shown are explained by
    # ct_eff alone.
    calls = _drift_calls({"ct_eff": -0.02})
    assert [c["by"] for c in calls] == ["tuner_drift"], calls
    assert calls[0]["module"] == "gas_generator_turbine"
    assert 40.0 <= calls[0]["t"] <= 51.0
    assert calls[0]["losses_pct"]["ct_eff"] >= 0.99  # drift_pct, 10 s into the ramp
    # The same move of the tuned health along what the five signals do not see (the null
    # space of J's rows): 2 % of ct_flow and more, no call.
    J = np.array(_jacobian())
    null = np.linalg.svd(J)[2][-1]
    null = null * (0.02 / abs(null[3])) * (1.0 if null[3] > 0 else -1.0)
    move = dict(zip(("comp_eff", "comp_flow", "ct_eff", "ct_flow", "comb_eff", "pt_eff"),
                    null.tolist(), strict=True))
    assert abs(J @ null).max() < 1e-6 and move["ct_flow"] > 0.01
    assert _drift_calls(move) == []
    # The ct_eff loss while the load ramps: no steady second, no drift call.
    assert _drift_calls({"ct_eff": -0.02}, load_ramp=True) == []


def test_at_a_new_operating_point_a_small_change_is_not_called() -> None:
    from supervisor.component import ComponentTest, HealthFit
    from supervisor.config import ComponentConfig

    ct = ComponentTest([1.0] * 5, [1.0] * 5, 100.0, ComponentConfig())
    rated = ct.jacobian.model.params.rated_power_w

    def fit(p: str, loss_pct: float) -> HealthFit:
        return HealthFit((p,), (-loss_pct / 100.0,), 0.0, 3, (0.0,) * 5, True)

    for k in range(1000):  # 10 s at 20 % load, then a step to 60 %
        ct.visit(k, (0.2 * rated, 288.15, 101325.0))
    assert ct.plausible(999, fit("ct_flow", 0.5))
    for k in range(1000, 1500):
        ct.visit(k, (0.6 * rated, 288.15, 101325.0))
    assert not ct.plausible(1499, fit("ct_flow", 0.5))
    assert ct.plausible(1499, fit("ct_flow", 1.5))
    assert not ct.plausible(1499, fit("pt_eff", 2.0))
    # Nor 4 % of PT efficiency there (worn engines in a governor transient fit 3.2-4.4 %).
    assert not ct.plausible(1499, fit("pt_eff", 4.0))
    # Once the load has been held there for new_point_s: any change.
    for k in range(1500, 4000):
        ct.visit(k, (0.6 * rated, 288.15, 101325.0))
    assert ct.plausible(3999, fit("ct_flow", 0.5)) and ct.plausible(3999, fit("pt_eff", 2.0))


def test_a_power_turbine_loss_the_tuner_follows_is_called_from_npt() -> None:
    # pt_eff moves only npt (and texh a little): the drift is fitted on npt too (over a
    # steady load npt is at its quasi-steady value) and pt_eff is one of the drift
    # parameters; a 1.5 % loss over 20 s is the power turbine's.
    from supervisor.config import ComponentConfig

    calls = _drift_calls({"pt_eff": -0.015})
    assert [(c["by"], c["module"]) for c in calls] == [("tuner_drift", "power_turbine")], calls
    assert calls[0]["losses_pct"]["pt_eff"] >= 0.99
    # Without npt in the drift fit, texh alone does not see it (under its level): no call.
    assert _drift_calls({"pt_eff": -0.015}, config=ComponentConfig(
        drift_fit_exclude=("npt",))) == []


def test_a_pair_over_two_modules_with_a_small_partner_is_the_single_loss() -> None:
    # comp_eff 2 % with ct_flow 0.7 % (a partner the quasi-steady J barely tells from the
    # dynamics it leaves out): over two modules a partner under pair_several_min is
    # dropped when the single explains it; at 0.5 % (one module's threshold) it is kept.
    J = _jacobian()
    rows = [0, 2, 3, 4]
    r = [J[i][0] * -0.02 + J[i][3] * -0.007 for i in rows]

    def fit(several_min: float) -> object:
        return fit_health([J[i] for i in rows], r, [1.0] * 4, 0.3, [2.0] * 4, rows=rows,
                          pair_min_several=several_min)

    assert fit(0.005).params == ("comp_eff", "ct_flow")
    f = fit(0.01)
    assert f.params == ("comp_eff",) and f.explained, f


def test_a_pair_of_losses_has_no_rise() -> None:
    # A compressor flow loss of 2.5 % that the tuner split with a ct_flow rise of 0.4 %:
    # fitted as is, the rise is a partner; a pair of losses only has none.
    J = _jacobian()
    rows = [0, 2, 3, 4]
    r = [J[i][1] * -0.025 + J[i][3] * 0.004 for i in rows]

    def fit(losses_only: bool) -> object:
        return fit_health([J[i] for i in rows], r, [1.0] * 4, 0.3, [2.0] * 4, rows=rows,
                          min_moved=1, pair_losses_only=losses_only)

    assert fit(False).params == ("comp_flow", "ct_flow")
    f = fit(True)
    assert f.explained and "comp_flow" in f.params and all(v <= 0.0 for v in f.change), f


def _deferred_call(fits: list) -> tuple[float, tuple[str, ...]]:
    """The time [s] after the test opened and the parameters of the call of a departure
    (ngg and p3 over their levels from 1 s) whose successive fits are ``fits`` (the last
    repeated)."""
    import supervisor.component.departure as dep
    from supervisor.component import ComponentTest
    from supervisor.config import ComponentConfig

    th = load_thresholds()
    sa = [th.signals[s].sigma_a for s in FIT_SIGNALS]
    tm = [th.signals[s].tau_min for s in FIT_SIGNALS]
    ct = ComponentTest(sa, tm, 100.0, ComponentConfig(), jacobian=_FixedJacobian(_jacobian()))
    seq = iter(fits)
    last = [fits[-1]]

    def fake(*args: object, **kw: object) -> object:
        last[0] = next(seq, last[0])
        return last[0]

    orig, dep.fit_health = dep.fit_health, fake
    try:
        health = dict.fromkeys(("comp_eff", "comp_flow", "ct_eff", "ct_flow", "comb_eff",
                                "pt_eff"), 1.0)
        for k in range(1000):
            e = [0.0] * 5 if k < 100 else [10.0 * sa[0], 0.0, 10.0 * sa[2], 0.0, 0.0]
            ct.filter(e)
            d = ct.step(k, [], True, (0.6 * 15e6, 288.15, 101325.0), health)
            if d is not None:
                return (k - ct.k_start) / 100.0, tuple(d["losses_pct"])
    finally:
        dep.fit_health = orig
    raise AssertionError("no call")


def test_a_weak_pair_over_two_modules_is_deferred_until_it_settles() -> None:
    from supervisor.component import HealthFit

    def fit(params: tuple[str, ...], change: tuple[float, ...]) -> HealthFit:
        return HealthFit(params, change, 1.0, 4 - len(params), (0.0,) * 5, True)

    weak = fit(("comp_flow", "ct_eff"), (-0.03, -0.005))
    single = fit(("comp_flow",), (-0.03,))
    # Weak for the first 25 fits (2.5 s): the call waits and is the single.
    t, params = _deferred_call([weak] * 25 + [single])
    assert params == ("comp_flow",) and 2.4 <= t <= 2.7, (t, params)
    # Weak throughout: called as it is once decide_s + defer_s (3.5 s) have passed.
    t, params = _deferred_call([weak])
    assert params == ("comp_flow", "ct_eff") and 3.4 <= t <= 3.6, (t, params)
    # A clear pair (both changes over defer_pair_pct) is called at decide_s (1.5 s).
    t, params = _deferred_call([fit(("comp_flow", "ct_eff"), (-0.03, -0.015))])
    assert params == ("comp_flow", "ct_eff") and 1.4 <= t <= 1.6, (t, params)


def test_a_drift_the_fit_explains_by_other_parameters_is_not_called() -> None:
    # The tuner still acquiring a worn engine at 40 s (fault-free and sensor-fault cases):
    # PT efficiency down 1.5 % with the flows and efficiencies up 0.5-1 % along what no
    # signal sees (the null space of J), and a small rest the fit explains by ct_flow
    # 0.4 % and comb_eff 0.5 %, neither of which the tuner moved by drift_pct: no call.
    J = np.array(_jacobian())
    null = np.linalg.svd(J)[2][-1]
    null = null * (-0.015 / null[5])
    names = ("comp_eff", "comp_flow", "ct_eff", "ct_flow", "comb_eff", "pt_eff")
    rest = {"ct_flow": -0.004, "comb_eff": -0.005}
    move = {p: float(null[i]) + rest.get(p, 0.0) for i, p in enumerate(names)}
    assert _drift_calls(move) == []
    # The same rest alone is under drift_pct: no call either; 1.5 % of ct_flow alone is
    # called, as the loss of the parameter the tuner moved.
    assert _drift_calls(rest) == []
    calls = _drift_calls({"ct_flow": -0.015})
    assert [c["module"] for c in calls] == ["gas_generator_turbine"], calls


def test_a_step_seen_only_by_a_signal_left_with_one_channel_is_not_called() -> None:
    # A compressor flow-capacity step of 1.4 % the tuner took up moves ngg alone: called.
    calls = _absorbed_calls(15.0, eff_share=0.0)
    assert [c["module"] for c in calls] == ["compressor"], calls
    # The same move with ngg down to one channel is what a bias of that channel does (the
    # tuner takes it up, nothing cross-checks it): not called.
    assert _absorbed_calls(15.0, eff_share=0.0, single=frozenset({0})) == []
    # Foreign-object damage moves p3, t3 and texh too: called with ngg on one channel.
    calls = _absorbed_calls(15.0, single=frozenset({0}))
    assert [c["module"] for c in calls] == ["compressor"], calls

"""Transient behaviour of the engine model: step integration, rejection, flame-out."""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from plant.engine import Ambient, EngineModel, Health

DT = 0.01  # 100 Hz frames


@pytest.fixture(scope="module")
def model() -> EngineModel:
    return EngineModel()


def _run(model: EngineModel, x, wf: float, load: float, seconds: float, **kw):
    xs = [x]
    out = None
    for _ in range(round(seconds / DT)):
        x, out = model.step(x, wf, load, dt_s=DT, **kw)
        xs.append(x)
    return xs, out


@pytest.mark.parametrize("frac", [0.05, 0.5, 1.0])
def test_trim_is_a_fixed_point_of_step(model: EngineModel, frac: float) -> None:
    op = model.trim(frac * model.params.rated_power_w)
    xs, out = _run(model, op.x, op.wf_kgps, op.load_w, 5.0)
    for a, b in zip(op.x, xs[-1], strict=True):
        assert b == pytest.approx(a, rel=1e-7)
    assert out["pe"] == pytest.approx(op.load_w, rel=1e-6)


def test_fuel_step_rises_and_settles(model: EngineModel) -> None:
    op = model.trim(0.6 * model.params.rated_power_w)
    xs, _ = _run(model, op.x, 1.05 * op.wf_kgps, op.load_w, 15.0)
    ngg = [x[0] for x in xs]
    final = ngg[-1]
    assert final > ngg[0] + 50.0
    # First-order-like: no overshoot, monotonic, 90 % of the rise within 3 s, settled by 10 s.
    assert max(ngg) <= final + 1e-6 * final
    assert all(b >= a - 1e-9 for a, b in itertools.pairwise(ngg))
    assert ngg[round(3.0 / DT)] - ngg[0] > 0.9 * (final - ngg[0])
    assert abs(ngg[-1] - ngg[round(10.0 / DT)]) < 1e-3 * (final - ngg[0])
    # More fuel than the load needs: the free power turbine speeds up.
    assert xs[-1][1] > op.x[1]


def test_step_is_deterministic_and_substep_consistent(model: EngineModel) -> None:
    op = model.trim(0.7 * model.params.rated_power_w)
    a, out_a = _run(model, op.x, 0.9 * op.wf_kgps, 0.5 * op.load_w, 2.0)
    b, out_b = _run(model, op.x, 0.9 * op.wf_kgps, 0.5 * op.load_w, 2.0)
    assert a == b and out_a == out_b
    # One 50 ms call equals five 10 ms calls (internal sub-steps of max_substep_s).
    x5 = a[0]
    for _ in range(5):
        x5, o5 = model.step(x5, 0.9 * op.wf_kgps, 0.5 * op.load_w, dt_s=0.01)
    x1, o1 = model.step(a[0], 0.9 * op.wf_kgps, 0.5 * op.load_w, dt_s=0.05)
    assert x1 == pytest.approx(x5, rel=1e-12)
    assert o1 == pytest.approx(o5, rel=1e-12)


def test_open_loop_load_rejection_overspeeds_the_power_turbine(model: EngineModel) -> None:
    p = model.params
    op = model.trim(p.rated_power_w)
    xs, out = _run(model, op.x, op.wf_kgps, 0.1 * p.rated_power_w, 2.0)
    npt = [x[1] for x in xs]
    assert all(b > a for a, b in itertools.pairwise(npt[:51]))
    # Initial acceleration = surplus power / (J w): H = 2.5 s gives 0.9 / (2 H) ~ 18 %/s.
    accel0 = (npt[1] - npt[0]) / DT / p.npt_rated_rpm
    expected = (1.0 - 0.1) * (1 / (p.eta_gearbox * p.eta_generator)) / (2 * p.h_pt_train_s)
    assert accel0 == pytest.approx(expected, rel=0.1)
    assert npt[-1] > 1.15 * p.npt_rated_rpm
    assert out["flameout"] == 0.0


def test_governed_load_rejection_stays_below_110_percent(model: EngineModel) -> None:
    """A PI speed governor (5 % droop-equivalent gain) with a ratio-unit deceleration limit
    (Wf / p3 >= 1.6 far_lbo W_d / p3_d) keeps a 100 % -> 10 % block load rejection below
    110 % speed without flame-out."""
    p = model.params
    op = model.trim(p.rated_power_w)
    ratio_min = 1.6 * p.far_lbo * op.outputs["w_air"] / op.outputs["p3"]
    x, out = op.x, op.outputs
    wf_int = op.wf_kgps
    peak = 0.0
    for _ in range(round(30.0 / DT)):
        err = (x[1] - p.npt_rated_rpm) / p.npt_rated_rpm
        wf_lo = ratio_min * out["p3"]
        wf_int = min(max(wf_int - 10.0 * err * DT, wf_lo), p.wf_full_load_kgps)
        wf = min(max(wf_int - 20.0 * err, wf_lo), p.wf_full_load_kgps)
        x, out = model.step(x, wf, 0.1 * p.rated_power_w, dt_s=DT)
        peak = max(peak, x[1])
        assert out["flameout"] == 0.0
    assert p.npt_rated_rpm * 1.03 < peak < 1.10 * p.npt_rated_rpm
    assert x[1] == pytest.approx(p.npt_rated_rpm, rel=0.01)


def test_lean_blow_out_is_latched(model: EngineModel) -> None:
    p = model.params
    op = model.trim(p.rated_power_w)
    lean = 0.5 * p.far_lbo * op.outputs["w_air"]
    x, out = model.step(op.x, lean, op.load_w, dt_s=DT)
    assert out["flameout"] == 1.0 and x[4] == 0.0
    assert out["t4"] == pytest.approx(out["t3"], rel=1e-9)
    xs, out = _run(model, x, op.wf_kgps, op.load_w, 1.0)
    assert out["flameout"] == 1.0
    assert xs[-1][0] < op.x[0] - 500.0


def test_over_fuelling_burns_at_most_stoichiometric(model: EngineModel) -> None:
    p = model.params
    x = model.design_state()
    for _ in range(300):
        x, out = model.step(x, 3.0 * p.wf_full_load_kgps, p.rated_power_w, dt_s=DT)
        # Adiabatic flame temperature bound: all the heat of a stoichiometric mixture.
        bound = out["t3"] + p.far_stoich * p.fuel_lhv_j_per_kg / 1100.0
        assert out["t4"] < bound
    assert out["ngg"] > p.ngg_design_rpm and out["flameout"] == 0.0


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_inputs_are_refused(model: EngineModel, bad: float) -> None:
    x = model.design_state()
    with pytest.raises(ValueError):
        model.step(x, bad, 1e6)
    with pytest.raises(ValueError):
        model.step(x, 0.5, bad)
    with pytest.raises(ValueError):
        model.step(x, 0.5, 1e6, dt_s=bad)


def test_negative_fuel_and_load_are_clamped(model: EngineModel) -> None:
    x = model.design_state()
    _, out = model.step(x, -1.0, -5e6)
    assert out["wf"] == 0.0 and out["pe"] == 0.0 and out["flameout"] == 1.0


@settings(max_examples=60, deadline=None)
@given(
    wf=st.floats(0.0, 2.0), load=st.floats(0.0, 3e7),
    scale=st.tuples(*[st.floats(0.0, 1.4)] * 4), t0=st.floats(220.0, 330.0),
    health=st.tuples(*[st.floats(0.8, 1.2)] * 6), dt=st.floats(1e-3, 0.2),
)
def test_step_stays_finite_anywhere(model: EngineModel, wf, load, scale, t0, health,
                                    dt) -> None:
    ref = model.design_state()
    x = (*(r * s for r, s in zip(ref[:4], scale, strict=True)), 1.0)
    amb, h = Ambient(t0_k=t0), Health(*health)
    for _ in range(20):
        x, out = model.step(x, wf, load, amb, h, dt)
    assert all(math.isfinite(v) for v in x)
    assert all(math.isfinite(v) for v in out.values())
    assert x[0] >= 0.0 and x[1] >= 0.0 and x[2] > 0.0 and x[3] > 0.0

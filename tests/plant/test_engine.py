"""Steady-state behaviour of the engine model: trim, operating line, design point, health."""

from __future__ import annotations

import itertools
import math

import pytest

from bus.signals import HEALTH_PARAMS, SIGNAL_SPECS
from plant.engine import Ambient, EngineModel, EngineParams, Health, TrimError
from plant.engine.gas import (
    AIR_CP_COEFFS,
    PRODUCTS_CP_COEFFS,
    cp_air_j_per_kg_k,
    cp_gas_j_per_kg_k,
)

RATED = EngineParams().rated_power_w


@pytest.fixture(scope="module")
def model() -> EngineModel:
    return EngineModel()


@pytest.fixture(scope="module")
def line(model: EngineModel):
    return [model.trim(RATED * f) for f in (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)]


def test_gas_polynomials_match_the_published_coefficients() -> None:
    for t in (250.0, 500.0, 900.0, 1400.0, 1900.0):
        tz = t / 1000.0
        air = sum(a * tz**i for i, a in enumerate(AIR_CP_COEFFS))
        corr = sum(b * tz**i for i, b in enumerate(PRODUCTS_CP_COEFFS))
        assert cp_air_j_per_kg_k(t) == pytest.approx(1000.0 * air, rel=1e-12)
        far = 0.02
        assert cp_gas_j_per_kg_k(t, far) == pytest.approx(
            1000.0 * (air + far / (1 + far) * corr), rel=1e-12)
    # Textbook values of dry air: 1005 J/(kg K) at 300 K, about 1141 at 1000 K.
    assert cp_air_j_per_kg_k(300.0) == pytest.approx(1005.0, rel=3e-3)
    assert cp_air_j_per_kg_k(1000.0) == pytest.approx(1141.0, rel=3e-3)
    assert cp_gas_j_per_kg_k(1200.0, 0.02) > cp_air_j_per_kg_k(1200.0)


@pytest.mark.parametrize("frac", [0.0, 0.15, 0.5, 0.85, 1.0])
def test_trim_balances_shafts_and_zeroes_derivatives(model: EngineModel, frac: float) -> None:
    op = model.trim(RATED * frac)
    gg, pt = model.shaft_power_errors(op.outputs)
    assert abs(gg) < 1e-3 and abs(pt) < 1e-3
    # Compressor power = CT power x mechanical efficiency, explicitly.
    o = op.outputs
    assert o["pw_comp"] == pytest.approx(model.params.eta_mech_gg * o["pw_ct"], rel=1e-3)
    d = model.derivatives(op.x, op.wf_kgps, op.load_w)
    assert abs(d[0]) < 1e-6 * model.params.ngg_design_rpm
    assert abs(d[1]) < 1e-6 * model.params.npt_rated_rpm
    assert abs(d[2]) < 1e-6 * o["p3"] and abs(d[3]) < 1e-6 * o["p45"]
    assert o["pe"] == pytest.approx(RATED * frac, abs=1.0)
    assert o["flameout"] == 0.0
    # Mass balance through the volumes.
    assert o["w4"] == pytest.approx(o["w_air"] + o["wf"], rel=1e-6)
    assert o["w45"] == pytest.approx(o["w4"], rel=1e-6)


def test_operating_line_is_monotonic(line) -> None:
    for key in ("wf", "ngg", "t4", "p3", "w_air", "pr", "t3", "pe"):
        values = [op.outputs[key] for op in line]
        assert all(b > a for a, b in itertools.pairwise(values)), (key, values)
    # Pressures fall through the engine at every point.
    for op in line:
        o = op.outputs
        assert o["p3"] > o["p4"] > o["p45"] > o["p5"] > o["p0"] > o["p2"]
        assert o["t4"] > o["t45"] > o["texh"] > o["t3"] > o["t2"]


def test_design_point_is_in_the_class_ranges(model: EngineModel) -> None:
    p = model.params
    op = model.trim(p.rated_power_w)
    o = op.outputs
    assert o["ngg"] == pytest.approx(p.ngg_design_rpm, rel=1e-4)
    assert op.wf_kgps == pytest.approx(p.wf_full_load_kgps, rel=1e-4)
    assert 13.0 <= o["pr"] <= 18.0
    assert 1300.0 <= o["t4"] <= 1450.0
    assert 720.0 <= o["texh"] <= 800.0
    for key in ("eta_comp", "eta_ct", "eta_pt"):
        assert 0.83 <= o[key] <= 0.90
    assert 45.0 <= o["w_air"] <= 52.0
    assert 0.8 <= op.wf_kgps <= 1.0
    assert 13e6 <= o["pw_pt"] <= 17e6
    assert 45e6 <= p.fuel_lhv_j_per_kg <= 50e6
    eta = o["pe"] / (op.wf_kgps * p.fuel_lhv_j_per_kg)
    assert 0.30 <= eta <= 0.40
    # Sensor ranges cover the design point, and 110 % overspeed of both shafts.
    for sig in ("p3", "t3", "texh", "wf"):
        spec = SIGNAL_SPECS[sig]
        assert spec.range_min < o[sig] < spec.range_max
    assert 1.1 * p.ngg_design_rpm < SIGNAL_SPECS["ngg"].range_max
    assert 1.1 * p.npt_rated_rpm < SIGNAL_SPECS["npt"].range_max


def test_idle_is_above_lean_blow_out(line, model: EngineModel) -> None:
    idle = line[0].outputs
    assert idle["far"] > 1.4 * model.params.far_lbo
    assert idle["ngg"] > 0.4 * model.params.ngg_design_rpm


def _at_load(model: EngineModel, health: Health, ambient: Ambient | None = None):
    return model.trim(0.8 * RATED, ambient or Ambient(), health).outputs


def test_lower_compressor_efficiency_costs_fuel_and_heats_exhaust(model: EngineModel) -> None:
    new = _at_load(model, Health())
    worn = _at_load(model, Health(comp_eff=0.97))
    assert worn["wf"] > new["wf"] * 1.005
    assert worn["texh"] > new["texh"] + 2.0
    assert worn["t3"] > new["t3"]


@pytest.mark.parametrize("name", ["ct_eff", "pt_eff", "comb_eff"])
def test_other_efficiency_losses_cost_fuel(model: EngineModel, name: str) -> None:
    new = _at_load(model, Health())
    worn = _at_load(model, Health().replace(**{name: 0.97}))
    assert worn["wf"] > new["wf"] * 1.003
    if name != "comb_eff":
        assert worn["texh"] > new["texh"]


def test_lower_compressor_flow_capacity_at_same_speed(model: EngineModel) -> None:
    op = model.trim(0.8 * RATED)
    new = model.outputs(op.x, op.wf_kgps, op.load_w)
    worn = model.outputs(op.x, op.wf_kgps, op.load_w, health=Health(comp_flow=0.97))
    assert worn["w_air"] == pytest.approx(0.97 * new["w_air"], rel=1e-9)
    # And at the same load the fouled compressor must spin faster for its air.
    trimmed = _at_load(model, Health(comp_flow=0.97))
    assert trimmed["ngg"] > new["ngg"]


def test_ct_flow_capacity_moves_the_match(model: EngineModel) -> None:
    new = _at_load(model, Health())
    big = _at_load(model, Health(ct_flow=1.03))
    # A larger CT nozzle lowers the compressor operating line (lower PR at a given flow).
    assert big["pr"] / big["w_air"] < new["pr"] / new["w_air"]


def test_hot_day_needs_a_hotter_turbine(model: EngineModel) -> None:
    iso = _at_load(model, Health())
    hot = _at_load(model, Health(), Ambient(t0_k=308.15))
    assert hot["t4"] > iso["t4"] and hot["texh"] > iso["texh"]
    assert hot["w_air"] < iso["w_air"]


def test_health_api() -> None:
    h = Health.from_mapping({"ct_eff": 0.98, "comp_flow": 0.99})
    assert h.as_tuple() == (1.0, 0.99, 0.98, 1.0, 1.0, 1.0)
    assert tuple(h.as_dict()) == HEALTH_PARAMS
    assert h.replace(pt_eff=0.95).pt_eff == 0.95 and h.pt_eff == 1.0
    assert Health.from_tuple(h.as_tuple()) == h
    with pytest.raises(ValueError, match="unknown"):
        Health.from_mapping({"comp_eff": 1.0, "fan_eff": 1.0})
    for bad in (math.nan, math.inf, 0.0, -1.0, "1.0", True):
        with pytest.raises(ValueError):
            Health(comp_eff=bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        Ambient(t0_k=math.nan)


def test_trim_rejects_impossible_requests(model: EngineModel) -> None:
    for kwargs in ({"load_w": -1.0}, {"load_w": math.nan}, {"load_w": 1e12},
                   {"load_w": RATED, "npt_rpm": 10.0}, {"load_w": RATED, "npt_rpm": math.inf}):
        with pytest.raises(TrimError):
            model.trim(**kwargs)
    # Twice the rating on a hot day at altitude: no steady state within the model.
    with pytest.raises(TrimError, match="no steady state"):
        model.trim(2.0 * RATED, Ambient(t0_k=330.0, p0_pa=5e4))


def test_bad_params_are_refused() -> None:
    with pytest.raises(ValueError, match="pr_design"):
        EngineParams(pr_design=math.nan)
    with pytest.raises(ValueError, match="eta_ct_design"):
        EngineParams(eta_ct_design=1.2)


def test_outputs_have_the_documented_keys(model: EngineModel) -> None:
    from plant.engine import OUTPUT_KEYS, STATE_NAMES

    out = model.outputs(model.design_state(), 0.8, 1e7)
    assert tuple(out) == OUTPUT_KEYS
    required = {"ngg", "npt", "p2", "p3", "p4", "p45", "p5", "t2", "t3", "t4", "t45", "texh",
                "wf", "w_air", "far", "pw_comp", "pw_ct", "pw_pt", "pe", "flameout"}
    assert required <= set(out)
    assert model.state_names == STATE_NAMES
    assert STATE_NAMES[:2] == ("ngg_rpm", "npt_rpm")
    assert len(model.derivatives(model.design_state(), 0.8, 1e7)) == len(STATE_NAMES)

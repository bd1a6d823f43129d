"""LaneConfig: TOML loading, validation, schedules, and consistency with the engine model."""

from __future__ import annotations

import dataclasses
import functools
import math
from pathlib import Path

import pytest

from bus.config import load_dataclass
from bus.errors import ConfigError
from bus.signals import HEALTH_PARAMS
from lanes import LaneConfig, LaneSettings, load_lane_config
from lanes.config import ConservativeSettings
from lanes.evaluation import (
    lbo_line,
    operating_line,
    surge_health_sensitivity,
    surge_limit_line,
)
from lanes.law import accel_schedule, decel_schedule
from lanes.schedule import Table
from plant.engine import Ambient, EngineModel, EngineParams, Health

CFG = LaneConfig()


@functools.cache
def engine_line():
    model = EngineModel(EngineParams())
    line = operating_line(model, Ambient(), Health())
    lbo = lbo_line(model, Ambient(), Health(), CFG.op_line_ngc_rpm)
    return model, line, lbo


def test_table_interpolates_and_holds_ends() -> None:
    t = Table((1.0, 2.0, 4.0), (10.0, 20.0, 0.0))
    assert t(1.5) == pytest.approx(15.0)
    assert t(3.0) == pytest.approx(10.0)
    assert t(0.0) == 10.0 and t(9.0) == 0.0
    with pytest.raises(ValueError):
        Table((1.0, 1.0), (0.0, 1.0))
    with pytest.raises(ValueError):
        Table((1.0, 2.0), (0.0,))


def test_load_from_toml_partial_tables_keep_set_defaults(tmp_path: Path) -> None:
    f = tmp_path / "lane.toml"
    f.write_text("[lane]\nframe_rate_hz = 50.0\n[lane.normal]\ngov_kp = 30.0\n"
                 "[lane.conservative]\np3_max_pa = 1.7e6\n")
    cfg = load_lane_config(f)
    assert cfg.frame_rate_hz == 50.0
    assert cfg.normal.gov_kp == 30.0 and cfg.normal.gov_ki == LaneSettings().gov_ki
    # A partial conservative table keeps the conservative defaults, not the normal ones.
    assert cfg.conservative.p3_max_pa == 1.7e6
    assert cfg.conservative.accel_margin == ConservativeSettings().accel_margin
    assert cfg.conservative.accel_margin < cfg.normal.accel_margin


@pytest.mark.parametrize(
    ("table", "field"),
    [
        ({"frame_rate_hz": -1.0}, "<table>"),
        ({"frame_rate_hz": "fast"}, "frame_rate_hz"),
        ({"wf_min_kgps": 2.0}, "<table>"),
        ({"normal": {"gov_kp": -3.0}}, "normal"),
        ({"normal": {"texh_ki": 0.0}}, "normal"),
        ({"op_line_ngc_rpm": [1.0, 3.0, 2.0]}, "<table>"),
        ({"lbo_wf_p3": [0.1]}, "<table>"),
        ({"conservative": {"decel_margin": 1.5}}, "conservative"),
        ({"default_active": "C"}, "<table>"),
        ({"no_such_field": 1}, "no_such_field"),
        ({"surge_health": {"floor": 0.0}}, "surge_health"),
        ({"surge_health": {"ct_flow": [[1.0, 2.0]] * 3}}, "<table>"),
        ({"surge_health": {"t0_k": [300.0, 250.0]}}, "surge_health"),
    ],
)
def test_bad_config_names_file_and_field(table: dict, field: str) -> None:
    with pytest.raises(ConfigError) as exc:
        load_dataclass(LaneConfig, table, "lanes.toml")
    assert exc.value.path == "lanes.toml"
    assert exc.value.field == field


def test_missing_toml_file_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError):
        load_lane_config(tmp_path / "absent.toml")


def test_defaults_follow_the_engine_design_point() -> None:
    p = EngineParams()
    assert CFG.npt_ref_rpm == CFG.npt_rated_rpm == p.npt_rated_rpm
    assert CFG.ngg_design_rpm == p.ngg_design_rpm
    assert CFG.wf_full_load_kgps == pytest.approx(p.wf_full_load_kgps, rel=0.01)
    model, line, _ = engine_line()
    no_load = model.trim(0.0, Ambient(), Health())
    assert CFG.wf_no_load_kgps == pytest.approx(no_load.wf_kgps, rel=0.05)
    # The limits sit above the full-load steady state, the conservative ones closer to it.
    full = line.load_frac.index(1.0)
    for s in (CFG.normal, CFG.conservative):
        assert s.ngg_max_rpm > line.ngg_rpm[full]
        assert s.p3_max_pa > line.p3_pa[full]
        assert s.texh_max_k > line.texh_k[full]
    assert CFG.wf_min_kgps < min(line.wf_kgps) and CFG.wf_max_kgps > max(line.wf_kgps)


def test_schedule_tables_match_the_engine_operating_line() -> None:
    _, line, lbo = engine_line()
    steady = Table(CFG.op_line_ngc_rpm, CFG.op_line_wf_p3)
    for ngc, wf_p3 in zip(line.ngc_rpm, line.wf_p3, strict=True):
        assert steady(ngc) == pytest.approx(wf_p3, rel=0.02)
    for mine, engine in zip(CFG.lbo_wf_p3, lbo, strict=True):
        assert mine == pytest.approx(engine, rel=0.03)


def test_surge_ceiling_is_the_engine_s_and_lies_above_both_schedules() -> None:
    """The ratio unit that holds sm_min_pct on an acceleration (the engine's surge line), and
    the defaults leave it to the schedules: it acts only on a schedule set beyond it."""
    model, _, _ = engine_line()
    line = surge_limit_line(model, Ambient(), Health(), CFG.op_line_ngc_rpm, CFG.op_line_wf_p3,
                            CFG.sm_min_pct)
    for mine, engine in zip(CFG.surge_wf_p3, line, strict=True):
        assert mine == pytest.approx(engine, rel=0.01)
    cap = Table(CFG.op_line_ngc_rpm, CFG.surge_wf_p3)
    for mode in ("normal", "conservative"):
        acc = accel_schedule(CFG, mode)
        assert all(cap(n) > acc(n) * 1.1 for n in CFG.op_line_ngc_rpm)
    # A stricter minimum margin is a lower ceiling.
    strict_line = surge_limit_line(model, Ambient(), Health(), CFG.op_line_ngc_rpm,
                                   CFG.op_line_wf_p3, 15.0)
    assert all(a < b for a, b in zip(strict_line, line, strict=True))


def test_the_ceiling_s_wear_sensitivity_is_the_engine_s_and_predicts_a_worn_ceiling() -> None:
    """The shipped rows are the engine's (2 % loss of one parameter, at each row's T0), and
    their log-linear sum, taken between the rows at 265 K, predicts the ceiling of an engine
    worn in several components at once."""
    model, _, _ = engine_line()
    sh = CFG.surge_health
    for r, t0 in enumerate(sh.t0_k):
        sens = surge_health_sensitivity(model, Ambient(t0_k=t0), Health(), CFG.op_line_ngc_rpm,
                                        CFG.op_line_wf_p3, CFG.sm_min_pct, HEALTH_PARAMS)
        for name in HEALTH_PARAMS:
            assert getattr(sh, name)[r] == pytest.approx(sens[name], abs=0.03)
        assert all(v > 3.0 for v in sens["ct_flow"])  # turbine capacity costs the most
    assert sh.comp_eff[0][-1] > 1.2 * sh.comp_eff[-1][-1]  # a cold day costs more
    t0 = 265.0
    w = (t0 - sh.t0_k[0]) / (sh.t0_k[1] - sh.t0_k[0])
    loss = {"comp_eff": 0.03, "comp_flow": 0.02, "ct_eff": 0.01, "ct_flow": 0.025}
    worn = Health(**{k: 1.0 - v for k, v in loss.items()})
    new = surge_limit_line(model, Ambient(t0_k=t0), Health(), CFG.op_line_ngc_rpm,
                           CFG.op_line_wf_p3, CFG.sm_min_pct)
    true = surge_limit_line(model, Ambient(t0_k=t0), worn, CFG.op_line_ngc_rpm,
                            CFG.op_line_wf_p3, CFG.sm_min_pct)
    for i in range(1, len(new)):
        s = {k: (1 - w) * getattr(sh, k)[0][i] + w * getattr(sh, k)[1][i] for k in loss}
        pred = new[i] * math.exp(-sum(s[k] * v for k, v in loss.items()))
        assert pred == pytest.approx(true[i], rel=0.02)
        assert true[i] < 0.9 * new[i]  # the wear matters: 10 % and more off the ceiling


@pytest.mark.parametrize("mode", ["normal", "conservative"])
def test_accel_above_steady_decel_between_steady_and_blowout(mode: str) -> None:
    _, line, _ = engine_line()
    acc, dec = accel_schedule(CFG, mode), decel_schedule(CFG, mode)
    lbo = Table(CFG.op_line_ngc_rpm, CFG.lbo_wf_p3)
    for ngc, wf_p3 in zip(line.ngc_rpm, line.wf_p3, strict=True):
        assert acc(ngc) > wf_p3 * 1.1  # room to accelerate
        assert dec(ngc) < wf_p3 * 0.9  # room to decelerate
        assert dec(ngc) >= lbo(ngc) * (1.0 + CFG.lbo_margin) * 0.999  # flame-out margin


def test_conservative_set_has_lower_gains_and_limits() -> None:
    n, c = CFG.normal, CFG.conservative
    assert c.gov_kp < n.gov_kp and c.gov_ki < n.gov_ki
    assert c.ngg_max_rpm < n.ngg_max_rpm
    assert c.p3_max_pa < n.p3_max_pa
    assert c.texh_max_k < n.texh_max_k
    assert c.accel_margin < n.accel_margin


def test_config_is_frozen() -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        CFG.frame_rate_hz = 10.0  # type: ignore[misc]

"""The three load kinds on a 50 % load step (40 % -> 90 % of rated power at 5 s), and the
island generator's under-frequency protection (docs/scenarios.md "Loads")."""

from __future__ import annotations

import tomllib
from functools import cache

import numpy as np
import pytest

from bus.errors import ConfigError
from deploy.outputs.files import ColumnSink
from deploy.rig.inprocess import run_scenario
from plant.scenario import scenario_from_table

RATED_W, NPT_RATED = 15.0e6, 7500.0


@cache
def _run(kind: str, extra: str = "", to: float = 0.9, load: str = "") -> tuple[dict, list[dict]]:
    text = f"""name = "load_{kind}"
description = "50 % load step"
duration_s = 40.0
frame_rate_hz = 50.0
seed = 3
[load]
kind = "{kind}"
initial_frac = 0.4
changes = [{{ t_s = 5.0, frac = {to} }}]
{load}
""" + extra
    rec = ColumnSink()
    run_scenario(scenario_from_table(tomllib.loads(text), "loads.toml"), rec)
    return rec.timeseries()["plant/truth"], rec.events


def _kinds(events: list[dict]) -> list[str]:
    return [e["kind"] for e in events if e["kind"] in ("load_shed", "power_limited", "surge")]


def test_island_generator_power_follows_speed_and_nothing_sheds_on_a_held_step() -> None:
    tr, events = _run("island_generator")
    u = tr["values.npt"] / NPT_RATED
    after = tr["t"] > 5.0
    assert u[after].min() < 0.97  # the step pulls the speed down ...
    # ... and the electrical power is the demand times speed (constant torque), every frame.
    np.testing.assert_allclose(tr["values.pe"][after], tr["values.load_w"][after] * u[after],
                               rtol=1e-9)
    assert tr["values.load_w"][-1] == pytest.approx(0.9 * RATED_W)
    assert abs(u[-1] - 1.0) < 0.002 and _kinds(events) == []


def test_island_generator_sheds_load_under_sustained_under_speed() -> None:
    """A hot day, a worn compressor, a step to 120 %: the exhaust limit caps the power, the
    power turbine runs down; under 60 % speed for 2 s the protection sheds half the load, then
    half again, and the speed comes back."""
    hard = "[ambient]\nt0_k = 320.0\n[health]\ncomp_eff = 0.96\ncomp_flow = 0.96\n"
    tr, events = _run("island_generator", hard, 1.2)
    sheds = [e for e in events if e["kind"] == "load_shed"]
    assert sheds and sheds[0]["detail"]["connected_frac"] == pytest.approx(0.5)
    assert sheds[0]["detail"]["npt"] < 0.6 * NPT_RATED
    t, npt = tr["t"], tr["values.npt"]
    under = npt < 0.6 * NPT_RATED
    first_under = t[np.argmax(under)]
    assert sheds[0]["t"] == pytest.approx(first_under + 2.0, abs=0.05)
    limited = [e for e in events if e["kind"] == "power_limited"]
    assert limited and limited[0]["detail"]["limit"] == "texh_max"
    assert limited[0]["t"] < sheds[0]["t"]
    assert npt[-1] > 0.99 * NPT_RATED
    left = sheds[-1]["detail"]["connected_frac"]
    assert tr["values.load_w"][-1] == pytest.approx(1.2 * RATED_W * left)
    # The same run with the protection out of reach runs the power turbine down instead.
    tr2, _ = _run("island_generator", hard, 1.2, "shed_speed_frac = 0.05")
    assert tr2["values.npt"].min() < 0.05 * NPT_RATED < npt.min()


def test_mechanical_drive_torque_goes_as_speed_squared() -> None:
    tr, events = _run("mechanical_drive")
    u = tr["values.npt"] / NPT_RATED
    after = tr["t"] > 5.0
    assert u[after].min() < 0.97
    # Power ~ speed^3: the torque P / omega ~ speed^2.
    np.testing.assert_allclose(tr["values.pe"][after], tr["values.load_w"][after] * u[after] ** 3,
                               rtol=1e-9)
    island, _ = _run("island_generator")
    k = int(np.argmin(u))
    # At the dip the drive takes less power than the island load at the same speed would.
    assert tr["values.pe"][k] < tr["values.load_w"][k] * u[k]
    assert island["values.npt"].min() < tr["values.npt"].min()  # a softer dip for the drive
    assert _kinds(events) == []


def test_grid_holds_the_speed_and_the_power_follows_the_dispatch() -> None:
    tr, events = _run("grid")
    t, u, pe = tr["t"], tr["values.npt"] / NPT_RATED, tr["values.pe"]
    assert np.abs(u - 1.0).max() < 0.015  # the grid holds the speed through the step
    assert pe[t < 5.0][-1] == pytest.approx(0.4 * RATED_W, rel=0.01)
    assert pe[-1] == pytest.approx(0.9 * RATED_W, rel=0.01)  # the governor trims the power
    assert pe[np.searchsorted(t, 6.0)] < 0.8 * RATED_W  # ... through the spool, not at once
    assert _kinds(events) == []


def test_bad_load_kind_is_one_clear_error() -> None:
    with pytest.raises(ConfigError, match=r"load\.kind.*island_generator, mechanical_drive, grid"):
        scenario_from_table(tomllib.loads(
            'name = "x"\ndescription = ""\nduration_s = 1.0\nseed = 1\n[load]\nkind = "pump"\n'),
            "bad.toml")

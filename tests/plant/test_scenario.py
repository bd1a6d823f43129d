"""Scenario files: shipped scenarios follow seed 1's manoeuvre; bad files give one clear line."""

from __future__ import annotations

from pathlib import Path

import pytest

from bus.errors import ConfigError
from deploy.cli import main as cli
from plant.scenario import (
    SCENARIO_DIR,
    LoadChange,
    ambient_at,
    load_at,
    load_scenario,
    resolve_scenario_path,
)

SHIPPED = ("no_fault", "texh_drift_both", "cdp_texh_abrupt", "single_channel_hard",
           "combined_component_sensor")

GOOD = """\
name = "t"
description = "test"
duration_s = 1.0
seed = 1
[load]
initial_frac = 1.0
changes = [{ t_s = 0.5, frac = 0.1 }]
[[sensor_faults]]
signal = "t3"
kind = "bias"
start_s = 0.2
value = 3.0
"""


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scenarios_follow_the_seed1_manoeuvre(name: str) -> None:
    sc = load_scenario(name)
    assert sc.name == name
    assert sc.load.initial_frac == 1.0
    fracs = [c.frac for c in sc.load.changes]
    assert fracs == [0.1, 1.0]  # block rejection, then acceptance
    reject, accept = (c.t_s for c in sc.load.changes)
    # at least 10 s for each transient to settle before the next event
    assert reject >= 5.0 and accept - reject >= 20.0 and sc.duration_s - accept >= 10.0
    for f in (*sc.sensor_faults, *sc.component_faults):
        assert reject + 10.0 <= f.start_s <= accept - 10.0, f  # in the steady state between


def test_name_resolves_to_repo_scenarios_and_path_stays(tmp_path: Path) -> None:
    assert resolve_scenario_path("no_fault") == SCENARIO_DIR / "no_fault.toml"
    p = tmp_path / "mine.toml"
    p.write_text(GOOD)
    assert load_scenario(str(p)).name == "t"
    assert load_scenario(p).sensor_faults[0].signal == "t3"


def test_an_unknown_name_lists_the_shipped_scenarios() -> None:
    with pytest.raises(ConfigError, match="not found") as err:
        resolve_scenario_path("no_such_scenario")
    assert "no_fault" in str(err.value) and "single_channel_hard" in str(err.value)
    assert len(str(err.value).splitlines()) == 1


def test_ambient_schedule_moves_each_quantity_it_names(tmp_path: Path) -> None:
    p = tmp_path / "amb.toml"
    p.write_text(GOOD + "[ambient]\nt0_k = 288.0\nchanges = [\n"
                 "  { t_s = 1.0, t0_k = 298.0, ramp_s = 10.0 },\n"
                 "  { t_s = 2.0, p0_pa = 95000.0 },\n]\n")
    amb = load_scenario(p).ambient
    assert ambient_at(0.5, amb) == (288.0, 101_325.0)
    assert ambient_at(6.0, amb) == pytest.approx((293.0, 95_000.0))
    assert ambient_at(20.0, amb) == pytest.approx((298.0, 95_000.0))


def test_load_schedule_steps_ramps_and_changes_mid_ramp() -> None:
    ch = (LoadChange(t_s=1.0, frac=0.1), LoadChange(t_s=2.0, frac=0.9, ramp_s=4.0),
          LoadChange(t_s=4.0, frac=0.5, ramp_s=1.0))
    assert load_at(0.5, 1.0, ch) == 1.0
    assert load_at(1.0, 1.0, ch) == 0.1
    assert load_at(3.0, 1.0, ch) == pytest.approx(0.1 + 0.8 * 0.25)
    mid = 0.1 + 0.8 * 0.5  # where the second ramp was when the third change began
    assert load_at(4.5, 1.0, ch) == pytest.approx(mid + (0.5 - mid) * 0.5)
    assert load_at(10.0, 1.0, ch) == 0.5


BAD = {
    "missing_field": (GOOD.replace('seed = 1\n', ''), "seed"),
    "wrong_type": (GOOD.replace('duration_s = 1.0', 'duration_s = "long"'), "duration_s"),
    "unknown_signal": (GOOD.replace('signal = "t3"', 'signal = "egt"'),
                       "sensor_faults[0].signal"),
    "negative_time": (GOOD.replace('start_s = 0.2', 'start_s = -0.2'),
                      "sensor_faults[0].start_s"),
    "nan": (GOOD.replace('value = 3.0', 'value = nan'), "sensor_faults[0].value"),
    "nan_in_node_table": (GOOD + "[lanes]\ngov_kp = nan\n", "lanes.gov_kp"),
    "inf_duration": (GOOD.replace('duration_s = 1.0', 'duration_s = inf'), "duration_s"),
    "unknown_table": (GOOD + "[weather]\nrain = true\n", "weather"),
    "bad_load": (GOOD.replace('frac = 0.1', 'frac = 3.0'), "load.changes[0].frac"),
    "negative_load_time": (GOOD.replace('t_s = 0.5', 't_s = -1.0'), "load.changes[0].t_s"),
    "bad_health": (GOOD + "[health]\npt_eff = 0.0\n", "health.pt_eff"),
    "unknown_health": (GOOD + "[health]\nfan_eff = 1.0\n", "health.fan_eff"),
    "zero_duration": (GOOD.replace('duration_s = 1.0', 'duration_s = 0.0'), "duration_s"),
    "not_toml": ("name = \n", "<file>"),
    "ambient_too_hot": (GOOD + "[ambient]\nt0_k = 400.0\n", "ambient.t0_k"),
    "ambient_change_empty": (GOOD + "[ambient]\nchanges = [{ t_s = 1.0 }]\n",
                             "ambient.changes[0].t0_k"),
    "ambient_change_bad_p0": (GOOD + "[ambient]\nchanges = [{ t_s = 1.0, p0_pa = 1.0 }]\n",
                              "ambient.changes[0].p0_pa"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_scenario_is_one_line_and_exit_2(case: str, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    text, field = BAD[case]
    p = tmp_path / f"{case}.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_scenario(p)
    assert exc.value.field == field
    out_dir = tmp_path / "out"
    code = cli(["run", str(p), "--out", str(out_dir), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert str(p) in lines[0] and f"'{field}'" in lines[0]
    assert "Traceback" not in err
    assert not out_dir.exists()  # nothing was run, nothing written


def test_out_of_range_pct_inside_the_range_is_exit_2(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "oor.toml"
    p.write_text(GOOD.replace('kind = "bias"', 'kind = "out_of_range"')
                 .replace("value = 3.0", "value_pct = 50.0"))
    code = cli(["run", str(p), "--out", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "'sensor_faults[0].value_pct'" in err and str(p) in err
    assert len(err.strip().splitlines()) == 1


def test_unwritable_out_is_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "good.toml"
    p.write_text(GOOD)
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    code = cli(["run", str(p), "--out", str(blocker / "sub"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "--out" in err and len(err.strip().splitlines()) == 1


def test_missing_scenario_file_is_exit_2(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    code = cli(["run", str(tmp_path / "nope.toml"), "--quiet"])
    assert code == 2
    assert "not found" in capsys.readouterr().err


@pytest.mark.parametrize("args", [["--duration", "nan"], ["--duration", "-1"], ["--seed", "-3"]])
def test_bad_overrides_are_exit_2(args: list[str], tmp_path: Path,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "good.toml"
    p.write_text(GOOD)
    code = cli(["run", str(p), "--out", str(tmp_path / "o"), "--quiet", *args])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err

"""The plant's engine from an FMI 2.0 co-simulation FMU, and the engine exported as one.

The FMU is built once per session (``duallane fmu export``), then: fmpy finds no problem in
it; the rig on it gives the native rig's events and series (round trip, in process and in
lockstep); and each bad FMU or map is one line naming it, exit 2, nothing started.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import zipfile
from pathlib import Path
from typing import Any

import msgspec
import pytest

pytest.importorskip("fmpy")
pytest.importorskip("pythonfmu")

from bus.errors import ConfigError, UserError
from bus.messages import FaultRequest
from bus.session import free_port
from deploy.cli import main as cli
from deploy.rig.inprocess import run_scenario
from plant.fmu import open_fmu_plant
from plant.node import Plant, PlantInputs
from plant.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]
MAP = ROOT / "docs" / "examples" / "duallane_engine.map.toml"
REL_TOL = 1e-9  # docs/running.md "Your own engine": the round trip's tolerance in process

SHORT = """
name = "fmu_short"
description = "FMU test: a hard p3 bias on channel 1"
duration_s = 1.0
frame_rate_hz = 100.0
seed = 7

[[sensor_faults]]
signal = "p3"
channel = "1"
kind = "bias"
start_s = 0.6
value_pct = -20.0
"""


@pytest.fixture(scope="session")
def engine_fmu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``duallane fmu export``'s FMU, built once for the session."""
    out = tmp_path_factory.mktemp("fmu") / "duallane_engine.fmu"
    assert cli(["fmu", "export", "--out", str(out)]) == 0
    return out


def _one_line_error(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    assert cli(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    return err


def _map(tmp_path: Path, edit: tuple[str, str]) -> Path:
    """The example map with one line changed (old, new)."""
    text = MAP.read_text()
    assert edit[0] in text
    p = tmp_path / "map.toml"
    p.write_text(text.replace(edit[0], edit[1], 1))
    return p


def _rezip(src: Path, dst: Path, drop: str = "", edit: tuple[str, str] | None = None) -> Path:
    """A copy of the FMU without the members starting with ``drop``, or with its
    modelDescription.xml edited."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            if drop and item.filename.startswith(drop):
                continue
            data = zin.read(item.filename)
            if edit is not None and item.filename == "modelDescription.xml":
                text = data.decode()
                assert edit[0] in text
                data = text.replace(edit[0], edit[1]).encode()
            zout.writestr(item, data)
    return dst


# ------------------------------------------------------------------------------- export


def test_the_exported_fmu_validates_and_declares_its_interface(engine_fmu: Path) -> None:
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(engine_fmu)) == []
    md = read_model_description(str(engine_fmu))
    assert md.fmiVersion == "2.0" and md.coSimulation is not None
    var = {v.name: v for v in md.modelVariables}
    inputs = {n for n, v in var.items() if v.causality == "input"}
    assert {"wf_kgps", "load_demand_w", "t0_k", "p0_pa", "comp_eff", "pt_eff"} <= inputs
    assert var["t3"].causality == "output" and var["t3"].unit == "K"
    assert var["ngg"].unit == "rpm" and var["p3"].unit == "Pa"


def test_export_validate_flag_reports_no_problem(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "e.fmu"
    assert cli(["fmu", "export", "--out", str(out), "--validate"]) == 0
    assert "0 problems" in capsys.readouterr().out
    assert zipfile.is_zipfile(out)


# ---------------------------------------------------------------------------- round trip


def _stream(scenario: Any, plant_fmu: Any = None) -> list[tuple[str, dict[str, Any]]]:
    msgs: list[tuple[str, dict[str, Any]]] = []

    def sink(key: str, msg: Any) -> None:
        d = msgspec.to_builtins(msg)
        d.pop("t_wall", None)
        msgs.append((key, d))

    run_scenario(scenario, sink, with_virtual=True, with_supervisor=True, plant_fmu=plant_fmu)
    return msgs


def _close(a: Any, b: Any, where: str) -> None:
    if isinstance(a, float) and isinstance(b, float):
        assert math.isclose(a, b, rel_tol=REL_TOL, abs_tol=1e-12), (where, a, b)
    elif isinstance(a, dict) and isinstance(b, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            if k not in ("t_wall", "t_wall_sample"):
                _close(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list) and isinstance(b, list):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _close(x, y, f"{where}[{i}]")
    else:
        assert a == b, (where, a, b)


def test_the_rig_on_the_exported_fmu_is_the_native_rig(engine_fmu: Path) -> None:
    """single_channel_hard up to just after its fault: every message of the stream, the
    events included, equal within REL_TOL (the FMU runs the same engine code on doubles)."""
    scenario = load_scenario("single_channel_hard").with_duration(31.0)
    native = _stream(scenario)
    fmu = _stream(scenario, open_fmu_plant(engine_fmu, MAP))
    assert [k for k, _ in native] == [k for k, _ in fmu]
    events = [(m["k"], m["kind"]) for k, m in fmu if k.endswith("supervisor/event")]
    assert (3002, "lane_switched") in events and (3002, "fault_isolated") in events
    for i, ((key, a), (_, b)) in enumerate(zip(native, fmu, strict=True)):
        if key.endswith("supervisor/event"):
            a.get("detail", {}).pop("t_wall", None)
            b.get("detail", {}).pop("t_wall", None)
        _close(a, b, f"{key}#{i}")


def test_component_faults_reach_the_fmu_through_its_health_inputs(engine_fmu: Path) -> None:
    """combined_component_sensor's compressor-efficiency step at 20 s, plant and lanes: the
    FMU plant's truth follows the native one through the step (it would not if the health
    change did not reach the FMU)."""
    scenario = load_scenario("combined_component_sensor").with_duration(21.0)

    def truth(plant_fmu: Any) -> list[dict[str, Any]]:
        rows: list[dict[str, Any]] = []
        run_scenario(scenario, lambda key, msg: rows.append(msgspec.to_builtins(msg))
                     if key.endswith("plant/truth") else None, plant_fmu=plant_fmu)
        return rows

    native, fmu = truth(None), truth(open_fmu_plant(engine_fmu, MAP))
    assert native[-1]["health"]["comp_eff"] == pytest.approx(0.98)
    before, after = native[1999]["values"]["t3"], native[-1]["values"]["t3"]
    assert abs(after - before) > 0.5  # the step moved the engine
    for a, b in zip(native, fmu, strict=True):
        _close({**a, "t_wall": 0.0}, {**b, "t_wall": 0.0}, f"truth k={a['k']}")


def test_a_lockstep_rig_on_the_fmu_isolates_and_switches_as_the_native_one(
        engine_fmu: Path, tmp_path: Path) -> None:
    """single_channel_hard to just after its fault (30 s), one process per node."""

    def events(out: Path) -> list[tuple[int, str, str]]:
        rows = [json.loads(x) for x in (out / "events.jsonl").read_text().splitlines()]
        return [(e["k"], e["src"], e["kind"]) for e in rows if e["kind"] != "node_report"]

    base = ["run", "single_channel_hard", "--duration", "30.1", "--no-plots", "--quiet",
            "--out"]
    proc = subprocess.run(
        [sys.executable, "-m", "deploy.cli", *base, str(tmp_path / "fmu"), "--mode", "lockstep",
         "--endpoint", f"tcp/127.0.0.1:{free_port()}", "--prefix", f"test/fmu{free_port()}",
         "--plant-fmu", str(engine_fmu), "--fmu-map", str(MAP)],
        capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert cli([*base, str(tmp_path / "native")]) == 0
    got, want = events(tmp_path / "fmu"), events(tmp_path / "native")
    assert got == want
    assert (3002, "supervisor", "fault_isolated") in got
    assert (3002, "supervisor", "lane_switched") in got
    report = json.loads((tmp_path / "fmu" / "nodes" / "plant.json").read_text())
    assert report["node_stats"]["engine"] == "FmuEngine"
    assert report["node_stats"]["engine_steps"] == 3010
    assert report["node_stats"]["engine_step_mean_us"] > 0


# ------------------------------------------------------------------------------ lifecycle

EXIT_SCRIPT = """
import gc, sys, weakref
from pathlib import Path

class Sentinel:
    pass

sentinel, dirs = Sentinel(), []


def check() -> None:  # made before the engines' finalizers, so it runs after them at exit
    gc.collect()  # a slave object is in reference cycles (its variables' getters)
    alive = [o for o in gc.get_objects() if type(o).__name__ == "DuallaneEngine"
             and type(o).__module__ == "duallane_engine"]
    print(f"alive={len(alive)} left={sum(Path(d).exists() for d in dirs)}", flush=True)


weakref.finalize(sentinel, check)

from plant.engine import Ambient, Health
from plant.engine.model import TrimError
from plant.fmu import open_fmu_plant

spec = open_fmu_plant(sys.argv[1], sys.argv[2])
engines = [spec.engine() for _ in range(4)]
dirs += [e._dir for e in engines]
for e in engines:
    for load in (5e6, 10e6):
        e.trim(load, Ambient(), Health())
try:
    engines[0].trim(1e12, Ambient(), Health())  # no steady state: fmi2Fatal
except TrimError as exc:
    print("trim error:", exc, flush=True)
op = engines[0].trim(7.5e6, Ambient(), Health())
engines[0].step(op.x, op.wf_kgps, 7.5e6, Ambient(), Health(), 0.01)
print("end", flush=True)  # exits with four engines holding an instance each
"""


def test_a_process_with_fmu_engines_frees_them_before_it_exits(engine_fmu: Path) -> None:
    """Several engines (one library copy each), re-trimmed, one after a failed
    initialisation, never closed: the process exits 0, having freed every FMU instance (no
    slave object left) and removed every extracted folder while Python still ran. Left
    loaded at exit, pythonfmu's library corrupts the heap in exit() (plant/fmu/engine.py
    _reset_pythonfmu); after fmi2Fatal, freeing the instance drops its objects twice."""
    for _ in range(2):
        proc = subprocess.run([sys.executable, "-c", EXIT_SCRIPT, str(engine_fmu), str(MAP)],
                              capture_output=True, text=True, timeout=120, cwd=ROOT)
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert "corrupted" not in proc.stderr and "free()" not in proc.stderr
        assert "fmi2ExitInitializationMode failed with status 4 (fatal)" in proc.stdout
        assert proc.stdout.splitlines()[-2:] == ["end", "alive=0 left=0"], proc.stdout


def test_an_engine_is_freed_when_it_goes_and_release_is_final(engine_fmu: Path) -> None:
    import gc

    from plant.engine import Ambient, Health

    def slaves() -> int:
        gc.collect()
        return sum(type(o).__name__ == "DuallaneEngine" and type(o).__module__ ==
                   "duallane_engine" for o in gc.get_objects())

    before = slaves()
    engine = open_fmu_plant(engine_fmu, MAP).engine()
    folder = Path(engine._dir)
    engine.trim(7.5e6, Ambient(), Health())
    assert slaves() == before + 1 and folder.is_dir()
    engine.release()
    assert slaves() == before and not folder.exists()
    engine.release()  # once only
    other = open_fmu_plant(engine_fmu, MAP).engine()
    other.trim(7.5e6, Ambient(), Health())
    folder = Path(other._dir)
    del other  # the last reference: freed at once
    assert slaves() == before and not folder.exists()


# ------------------------------------------------------------------------------ bad input


def test_a_file_that_is_not_a_zip_is_not_an_fmu(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "engine.fmu"
    bad.write_text("not a zip")
    out = tmp_path / "out"
    err = _one_line_error(capsys, ["run", "no_fault", "--plant-fmu", str(bad), "--fmu-map",
                                   str(MAP), "--out", str(out)])
    assert f"{bad}: not an FMU (expected a zip archive" in err
    assert not out.exists()  # nothing started


def test_a_zip_without_a_model_description_is_not_an_fmu(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "engine.fmu"
    with zipfile.ZipFile(bad, "w") as zf:
        zf.writestr("readme.txt", "hello")
    err = _one_line_error(capsys, ["run", "no_fault", "--plant-fmu", str(bad), "--fmu-map",
                                   str(MAP), "--out", str(tmp_path / "out")])
    assert f"{bad}: not an FMU (no modelDescription.xml" in err


def test_a_model_exchange_only_fmu_is_refused(engine_fmu: Path, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    bad = _rezip(engine_fmu, tmp_path / "me.fmu", edit=("<CoSimulation", "<ModelExchange"))
    err = _one_line_error(capsys, ["run", "no_fault", "--mode", "realtime", "--plant-fmu",
                                   str(bad), "--fmu-map", str(MAP), "--out",
                                   str(tmp_path / "out")])
    assert f"{bad}: model exchange only; expected an FMU for co-simulation" in err
    assert not (tmp_path / "out").exists()


def test_an_fmu_without_a_binary_for_this_platform_is_refused(
        engine_fmu: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import fmpy

    bad = _rezip(engine_fmu, tmp_path / "win.fmu", drop=f"binaries/{fmpy.platform}/")
    err = _one_line_error(capsys, ["run", "no_fault", "--plant-fmu", str(bad), "--fmu-map",
                                   str(MAP)])
    assert f"{bad}: no binary for this platform; expected binaries/{fmpy.platform}/" in err
    assert "(the FMU has win64)" in err


def test_a_map_naming_a_variable_the_fmu_lacks_is_refused(
        engine_fmu: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fmap = _map(tmp_path, ('t3 = { name = "t3"', 't3 = { name = "T3_rake"'))
    err = _one_line_error(capsys, ["run", "no_fault", "--plant-fmu", str(engine_fmu),
                                   "--fmu-map", str(fmap)])
    assert f"{engine_fmu}: no variable 'T3_rake' (named by {fmap} outputs.t3)" in err


@pytest.mark.parametrize("edit, why", [
    (('t3 = { name = "t3", unit = "K" }', 't3 = { name = "t3", unit = "degC" }'),
     "variable 't3' (outputs.t3): the FMU declares unit 'K', the map expects 'degC'"),
    (('p3 = { name = "p3", unit = "Pa" }', 'p3 = { name = "p3", unit = "Pa", scale = 1e5 }'),
     "variable 'p3' (outputs.p3): scale 100000, offset 0 do not convert 'Pa' to 'Pa'; "
     "expected scale 1, offset 0"),
    (('t0 = { name = "t0_k", unit = "K" }', 't0 = { name = "wf_kgps" }'),
     "variable 'wf_kgps' (inputs.t0): unit 'kg/s' has no known conversion to 'K'"),
])
def test_a_unit_mismatch_the_map_cannot_fix_is_refused(
        engine_fmu: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
        edit: tuple[str, str], why: str) -> None:
    fmap = _map(tmp_path, edit)
    err = _one_line_error(capsys, ["run", "no_fault", "--plant-fmu", str(engine_fmu),
                                   "--fmu-map", str(fmap)])
    assert f"{engine_fmu}: {why}" in err


def test_a_map_missing_a_required_output_names_it(engine_fmu: Path, tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    fmap = _map(tmp_path, ('texh = { name = "texh", unit = "K" }\n', ""))
    err = _one_line_error(capsys, ["run", "no_fault", "--plant-fmu", str(engine_fmu),
                                   "--fmu-map", str(fmap)])
    assert f"{fmap}: field 'outputs.texh': expected the FMU variable of this output" in err


def test_component_faults_the_fmu_cannot_take_are_refused(
        engine_fmu: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fmap = _map(tmp_path, ('ct_eff = "ct_eff"\n', ""))
    scenario = tmp_path / "cf.toml"
    scenario.write_text(SHORT + '\n[[component_faults]]\nparam = "ct_eff"\nkind = "step"\n'
                        'start_s = 0.5\nfactor = 0.97\n')
    err = _one_line_error(capsys, ["run", str(scenario), "--plant-fmu", str(engine_fmu),
                                   "--fmu-map", str(fmap), "--out", str(tmp_path / "out")])
    assert (f"{scenario}: field 'component_faults[0].param': expected a health parameter "
            "the engine takes") in err
    assert not (tmp_path / "out").exists()  # nothing started
    # one injected while the rig runs is refused with a reason, and the plant goes on
    spec = open_fmu_plant(engine_fmu, fmap)
    plant = Plant(load_scenario("no_fault"), params=spec.engine_params(), model=spec.engine())
    plant.step(PlantInputs())
    out = plant.step(PlantInputs(requests=[FaultRequest(k=1, t=0.01, src="test", fault={
        "type": "component", "param": "ct_eff", "kind": "step", "factor": 0.97})]))
    assert not out.answers[0].accepted
    assert "a health parameter the engine takes" in out.answers[0].why
    plant.model.close()


def test_a_scenario_health_the_fmu_cannot_take_is_a_config_error(
        engine_fmu: Path, tmp_path: Path) -> None:
    fmap = _map(tmp_path, ('pt_eff = "pt_eff"\n', ""))
    scenario = tmp_path / "h.toml"
    scenario.write_text(SHORT + "\n[health]\npt_eff = 0.98\n")
    spec = open_fmu_plant(engine_fmu, fmap)
    with pytest.raises(ConfigError, match=r"field 'health.pt_eff': expected 1.0"):
        Plant(load_scenario(str(scenario)), params=spec.engine_params(), model=spec.engine())


def test_half_of_the_options_or_a_missing_extra_is_one_line(
        engine_fmu: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    err = _one_line_error(capsys, ["run", "no_fault", "--plant-fmu", str(engine_fmu)])
    assert "--plant-fmu and --fmu-map: expected both" in err
    monkeypatch.setitem(sys.modules, "fmpy", None)  # as if duallane[fmi] were not installed
    err = _one_line_error(capsys, ["run", "no_fault", "--plant-fmu", str(engine_fmu),
                                   "--fmu-map", str(MAP)])
    assert "pip install 'duallane[fmi]'" in err
    monkeypatch.setitem(sys.modules, "pythonfmu.builder", None)
    err = _one_line_error(capsys, ["fmu", "export", "--out", "x.fmu"])
    assert "pip install 'duallane[fmi]'" in err


def test_calibrate_on_the_fmu_plant_gives_the_native_thresholds(engine_fmu: Path,
                                                                 tmp_path: Path) -> None:
    """The thresholds of fault-free cases on the exported FMU are the built-in engine's (the
    same engine), and its cases are stored apart from the built-in engine's."""
    from instruments.calibrate import calibrate
    from instruments.campaign.spec import spec_from_table

    table = {"name": "calfmu", "description": "one short case", "n_cases": 1, "seed": 7,
             "duration_s": 16.0, "ambient": {"t0_k": [250.0, 310.0], "p0_kpa": [88.0, 102.0]},
             "load": {"initial_frac": [0.3, 0.7], "steps": [1, 1], "ramps": [0, 0],
                      "start_s": 12.0, "spacing_s": 2.0, "capability_cap": True},
             "deterioration": {"comp_eff": [0.0, 4.0], "pt_eff": [0.0, 4.0]},
             "timing": {"start_s": [13.0, 14.0]}, "faults": {"fault_free": {"weight": 1}}}
    spec = spec_from_table(table, "calfmu.toml")
    data = tmp_path / "cal"
    native, _ = calibrate(spec, data, workers=1)
    fmu, report = calibrate(spec, data, workers=1,
                            plant_fmu=open_fmu_plant(engine_fmu, MAP))
    assert report["session"]["cases_run"] == 1  # not the built-in engine's stored case
    assert fmu.signals == native.signals
    assert fmu.meta["plant_fmu"] == engine_fmu.name and "plant_fmu" not in native.meta
    no_health = _map(tmp_path, ('comp_eff = "comp_eff"\n', ""))
    with pytest.raises(ConfigError, match=r"component_faults|health.comp_eff"):
        calibrate(spec, data, workers=1, plant_fmu=open_fmu_plant(engine_fmu, no_health))


def test_the_notebook_api_runs_the_fmu_plant(engine_fmu: Path) -> None:
    from deploy.api import run

    native = run("no_fault", duration=2.0)
    fmu = run("no_fault", duration=2.0, plant_fmu=engine_fmu, fmu_map=MAP)
    col = ("plant/truth", "values.texh")
    assert fmu.series(*col).tolist() == native.series(*col).tolist()
    assert fmu.summary["plant_fmu"] == str(engine_fmu.resolve())
    assert "plant_fmu" not in native.summary
    with pytest.raises(UserError, match="expected both"):
        run("no_fault", duration=1.0, plant_fmu=engine_fmu)


def test_bench_plant_times_the_fmu_plant_against_the_native_one(
        engine_fmu: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "bench.json"
    assert cli(["bench", "plant", "--quick", "--plant-fmu", str(engine_fmu), "--fmu-map",
                str(MAP), "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["engine"] == "native" and res["fmu_plant"]["engine"] == "fmu"
    assert res["fmu_plant"]["frames"] == res["frames"] == 600
    assert 0 < res["fmu_plant"]["fmu_step_mean_us"] < res["fmu_plant"]["mean_us"]
    assert "FMU frame / native frame" in capsys.readouterr().out

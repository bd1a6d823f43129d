"""`duallane campaign`: spec validation, case generation, and small campaigns end to end,
locally, on a real Dask scheduler with two workers, and resumed after a Ctrl-C."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from deploy.cli import main
from instruments.campaign.execute import ROW_VERSION
from instruments.campaign.generate import generate, thresholds_of, write_cases
from instruments.campaign.score import score_row
from instruments.campaign.spec import load_spec
from plant.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent

# Cases of 2 s: faults at 1 s are seen by the cross-check (no virtual settle yet), so hard
# and out-of-range faults are detected and the campaign machinery is exercised cheaply.
TINY = """
name = "tiny"
description = "test campaign"
n_cases = 4
seed = 11
duration_s = 2.0

[load]
initial_frac = [0.7, 1.0]

[timing]
start_s = [0.8, 1.2]

[faults.fault_free]
weight = 1

[faults.out_of_range]
weight = 2

[faults.bias]
weight = 1
size_tau = [40.0, 60.0]
"""


def write(tmp: Path, text: str, name: str = "spec.toml") -> Path:
    p = tmp / name
    p.write_text(text)
    return p


def comparable(report: dict) -> dict:
    """The parts of a report that depend only on the cases' results."""
    return {k: v for k, v in report.items() if k not in ("throughput", "campaign", "worst")}


def result_rows(out: Path) -> dict:
    skip = {"wall_s", "cpu_s", "worker_pid"}
    rows = [json.loads(x) for x in (out / "results.jsonl").read_text().splitlines()]
    return {r["name"]: {k: v for k, v in r.items() if k not in skip} for r in rows}


# ------------------------------------------------------------------------ spec and cases


@pytest.mark.parametrize(("edit", "field"), [
    ('n_cases = 4', "n_cases = 0"),
    ("[faults.bias]\nweight = 1\nsize_tau = [40.0, 60.0]", "[faults.bias]\nweight = 1"),
    ("[faults.bias]", "[faults.bogus]"),
    ("size_tau = [40.0, 60.0]", "size_tau = [60.0, 40.0]"),
    ("size_tau = [40.0, 60.0]", "size_tau = [40.0, 60.0]\nloss_pct = [1.0, 2.0]"),
    ('[load]\n', '[load]\nsteps = "two"\n'),
    ("duration_s = 2.0", "duration_s = 2.0\ncolour = 3"),
])
def test_a_bad_spec_gives_one_line_and_exit_2(tmp_path, capsys, edit, field):
    text = TINY.replace(edit, field)
    assert text != TINY
    spec = write(tmp_path, text)
    rc = main(["campaign", str(spec), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1
    assert str(spec) in err and "field" in err and "expected" in err
    assert not (tmp_path / "out").exists()


def test_named_fields_in_errors(tmp_path, capsys):
    spec = write(tmp_path, TINY.replace("size_tau = [40.0, 60.0]", "size_tau = [60.0, 40.0]"))
    main(["campaign", str(spec), "--out", str(tmp_path / "out")])
    assert "faults.bias.size_tau" in capsys.readouterr().err


def test_cases_are_deterministic_and_do_not_depend_on_n_cases(tmp_path):
    spec = load_spec(write(tmp_path, TINY))
    more = load_spec(write(tmp_path, TINY.replace("n_cases = 4", "n_cases = 9"), "more.toml"))
    other = load_spec(write(tmp_path, TINY.replace("seed = 11", "seed = 12"), "other.toml"))
    a, b, c = generate(spec), generate(more)[:4], generate(other)
    assert [x.toml() for x in a] == [x.toml() for x in b]
    assert [x.toml() for x in a] != [x.toml() for x in c]
    assert len(generate(more)) == 9


def test_the_first_cases_cover_every_class_the_spec_names(tmp_path):
    from instruments.campaign.generate import iso_full_load, make_case

    smoke = load_spec(ROOT / "campaigns" / "smoke.toml")
    named = {c.name for c in smoke.classes if c.weight > 0}
    assert len(named) == smoke.n_cases == 4
    assert {c.fault_class for c in generate(smoke)} == named
    # Any seed: K cases cover the K classes; cases from K on keep the class drawn by weight.
    spec = load_spec(write(tmp_path, TINY.replace("n_cases = 4", "n_cases = 12")))
    th, full = thresholds_of(spec), iso_full_load()
    for seed in range(12):
        s = load_spec(write(tmp_path, TINY.replace("seed = 11", f"seed = {seed}")
                            .replace("n_cases = 4", "n_cases = 12"), f"s{seed}.toml"))
        cases = generate(s)
        assert {c.fault_class for c in cases[:3]} == {"fault_free", "out_of_range", "bias"}
        assert [c.toml() for c in cases[3:]] == [make_case(s, i, th, full).toml()
                                                 for i in range(3, 12)]
        assert [c.toml() for c in generate(s, 2)] == [c.toml() for c in cases[:2]]
    # the plan is the spec's, whatever its n_cases: a spec of 2 cases run with --cases 3
    two = load_spec(write(tmp_path, TINY.replace("n_cases = 4", "n_cases = 2"), "two.toml"))
    assert [c.toml() for c in generate(two, 3)] == [c.toml() for c in generate(spec, 3)]


def test_generated_cases_are_scenarios_with_the_drawn_faults(tmp_path):
    spec = load_spec(ROOT / "campaigns" / "envelope.toml")
    cases = generate(spec, 40)
    th = thresholds_of(spec)
    paths = write_cases(cases, tmp_path)
    assert {c.fault_class for c in cases} >= {"fault_free", "bias", "second_channel"}
    for case, path in zip(cases, paths, strict=True):
        sc = load_scenario(path)  # what `duallane run PATH --full` loads
        assert sc.name == case.name and sc.duration_s == spec.duration_s
        assert 240.0 <= sc.ambient.t0_k <= 320.0 and 85e3 <= sc.ambient.p0_pa <= 105e3
        assert all(0.96 <= v <= 1.0 for v in sc.health.as_dict().values())
        loads = [sc.load.initial_frac] + [c.frac for c in sc.load.changes]
        assert all(0.1 <= x <= 1.0 for x in loads)
        assert len(sc.sensor_faults) == len(case.faults)
        for f, rec in zip(sc.sensor_faults, case.faults, strict=True):
            assert (f.signal, int(f.channel), f.kind) == (rec["signal"], rec["channel"],
                                                          rec["kind"])
            if f.kind == "bias":  # size_tau: in multiples of tau_min * sigma_a
                t = th.signals[f.signal]
                assert abs(f.value) == pytest.approx(rec["size_tau"] * t.tau_min * t.sigma_a,
                                                     rel=1e-4)
                assert 0.5 <= rec["size_tau"] <= 30.0
        if case.fault_class == "second_channel":
            assert {int(f.channel) for f in sc.sensor_faults} == {1, 2}
            assert len({f.signal for f in sc.sensor_faults}) == 1
        if case.fault_class == "stuck":  # a load move follows the stuck reading
            t_f = sc.sensor_faults[0].start_s
            assert any(t_f < c.t_s <= t_f + 3.0 for c in sc.load.changes)


# ------------------------------------------------------------------------ end to end


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("campaign")
    spec = write(tmp, TINY)
    out = tmp / "local"
    rc = main(["campaign", str(spec), "--out", str(out), "--workers", "2", "--quiet"])
    return rc, spec, out


def test_a_small_campaign_end_to_end_locally(local_run):
    rc, _, out = local_run
    assert rc == 0
    for name in ("report.md", "report.json", "detection.png", "confusion.png", "latency.png"):
        assert (out / name).stat().st_size > 0
    rows = result_rows(out)
    assert len(rows) == 4 and len(list((out / "cases").glob("*.toml"))) == 4
    report = json.loads((out / "report.json").read_text())
    assert report["campaign"]["cases"] == 4 and report["campaign"]["errors"] == 0
    assert report["campaign"]["engine_hours"] == pytest.approx(4 * 2.0 / 3600, abs=1e-5)
    assert all(len(r["events"]) > 0 and r["row_v"] == ROW_VERSION for r in rows.values())
    for r in map(score_row, rows.values()):
        for f in r["faults"]:  # hard faults: the cross-check sees them at once
            assert f["detected"] and f["detection_latency_s"] < 0.2
            if f["kind"] == "out_of_range":
                assert f["isolated"] and f["isolated_class"] == "hard"
    session = report["throughput"]["sessions"][0]
    assert session["workers"] == 2 and session["cases_run"] == 4
    assert report["throughput"]["engine_hours_per_wall_hour"] > 0
    assert "duallane run" in (out / "report.md").read_text()


def test_a_rerun_with_nothing_left_gives_the_same_report(local_run):
    _, spec, out = local_run
    before = json.loads((out / "report.json").read_text())
    assert main(["campaign", str(spec), "--out", str(out), "--quiet"]) == 0
    after = json.loads((out / "report.json").read_text())
    assert after == dict(before, throughput=after["throughput"])
    assert len(after["throughput"]["sessions"]) == 1  # nothing ran


def test_the_same_campaign_on_a_dask_scheduler_with_two_workers(local_run, tmp_path):
    from instruments.benchmarks.campaign import loopback_cluster

    _, spec, local = local_run
    with loopback_cluster(2) as addr:
        out = tmp_path / "cluster"
        rc = main(["campaign", str(spec), "--out", str(out), "--scheduler", addr, "--quiet"])
    assert rc == 0
    report = json.loads((out / "report.json").read_text())
    session = report["throughput"]["sessions"][0]
    assert session["scheduler"] == addr and session["workers"] == 2
    assert len({r["worker_pid"] for r in map(json.loads, (out / "results.jsonl")
                                             .read_text().splitlines())}) <= 2
    assert result_rows(out) == result_rows(local)
    assert comparable(report) == comparable(json.loads((local / "report.json").read_text()))


def test_ctrl_c_keeps_what_finished_and_a_rerun_gives_the_same_report(tmp_path):
    # Longer cases than TINY's, so that an interrupt after the first row lands mid-campaign.
    text = TINY.replace("n_cases = 4", "n_cases = 3")
    text = text.replace("duration_s = 2.0", "duration_s = 30.0")
    spec = write(tmp_path, text)
    local = tmp_path / "reference"
    assert main(["campaign", str(spec), "--out", str(local), "--workers", "2", "--quiet"]) == 0
    out = tmp_path / "resumed"
    cmd = [str(BIN / "duallane"), "campaign", str(spec), "--out", str(out), "--workers", "1",
           "--quiet"]
    results = out / "results.jsonl"
    for _attempt in range(3):  # a loaded machine may hand back every row at once: try again
        shutil.rmtree(out, ignore_errors=True)
        proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True)
        try:
            t_end = time.monotonic() + 180
            while time.monotonic() < t_end and proc.poll() is None:
                if results.exists() and results.read_text().count("\n") >= 1:
                    break
                time.sleep(0.02)
            if proc.poll() is not None:
                proc.communicate()
                continue  # the campaign ended before it could be interrupted
            os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal does
            _, err = proc.communicate(timeout=120)
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        break
    else:
        pytest.fail("the campaign ended before it could be interrupted, three times")
    assert proc.returncode == 130, err
    assert "interrupted" in err
    kept = results.read_text().count("\n")
    assert 1 <= kept < 3
    assert main(["campaign", str(spec), "--out", str(out), "--workers", "2", "--quiet"]) == 0
    assert result_rows(out) == result_rows(local)
    report = json.loads((out / "report.json").read_text())
    assert comparable(report) == comparable(json.loads((local / "report.json").read_text()))
    assert sum(s["cases_run"] for s in report["throughput"]["sessions"]) == 3

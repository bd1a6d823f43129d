"""Each benchmark's quick mode runs and reports (not the numbers); the pure helpers."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest

from deploy.cli import main as duallane
from deploy.exitcodes import ExitCode


def _bench(tmp_path: Path, name: str, *extra: str) -> dict:
    """Run a quick benchmark; its exit code is 0, or 6 exactly when a target it wrote was
    judged not met (the numbers of a shared machine are not asserted)."""
    out = tmp_path / f"{name}.json"
    rc = duallane(["bench", name, "--quick", "--out", str(out), *extra])
    res = json.loads(out.read_text())
    missed = any(t["met"] is False for t in res.get("targets", {}).values())
    assert rc == (ExitCode.TARGET_MISSED if missed else ExitCode.OK)
    return res


def test_latency_quick_reports_the_loop_both_floors_and_a_histogram(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    res = _bench(tmp_path, "latency")
    rig = res["rig"]
    assert rig["frames"] == 201  # 2 s at 100 Hz, frame 0 included
    lat = rig["latency_ms"]
    samples = rig["samples_ms"]
    assert lat["n"] == len(samples) > 0 and min(samples) > 0.0
    assert lat["max"] == max(samples)  # the summary is of these samples
    # the two parts (sample -> sensors, sensors -> command) cover the same frames
    split = rig["latency_split"]
    assert split["sensors_to_command_ms"]["n"] == split["sample_to_sensors_ms"]["n"] == lat["n"]
    # the plant's own view: the applied lane's commands, stamped as they reached it
    plant = rig["at_plant_ms"]
    assert plant["n"] + plant["misses"] == 199  # frames 2..200 apply a previous command
    assert plant["p50"] > 0.0
    dl = rig["loop_deadline"]
    assert 0 <= dl["never_arrived"] <= dl["missed"] <= dl["judged"] <= 200
    # (which frames miss is test_loop_deadline_counts_late_and_missing_commands's: here the
    # deadline moves with the plant's own sample times, late ones included)
    for name in ("back_to_back", "paced"):
        pp = res["ping_pong"][name]
        assert pp["round_trips"] + pp["lost"] == 100 and pp["payload_bytes"] > 100
    assert res["ping_pong"]["paced"]["rate_hz"] == 100.0
    # every node's report gives what it cost: CPU share of a core, step times
    costs = rig["node_costs"]
    assert set(costs) == set(res["nodes"])
    assert all(0.0 < c["cpu_core_share"] <= res["machine"]["cpus"] for c in costs.values())
    assert res["ratios"]["p50_to_paced"] > 0
    assert (tmp_path / "latency.png").stat().st_size > 0
    text = capsys.readouterr().out
    assert "loop deadline misses" in text and "plant late frames" in text
    assert "sensor -> command at the plant" in text
    assert "ping-pong paced 100 Hz" in text


def _latency_report(plant_late: int, missed: int, p99: float, ratio: float) -> dict:
    """A ``bench latency`` result as :func:`instruments.benchmarks.latency.run` returns it, made
    from the measures its targets read."""
    from instruments.benchmarks.latency import targets

    at_plant = {"n": 100, "p50": 0.4, "p99": p99, "p99_9": p99, "max": p99, "misses": 0}
    deadlines = {"judged": 100, "missed": missed, "never_arrived": 0, "max_overrun_ms": 0.0}
    ts = targets(100.0, at_plant, {"n": 0, "p99": None}, deadlines, plant_late,
                 {"p50_to_paced": ratio})
    pct = {"n": 100, "p50": 0.4, "p99": 0.9, "p99_9": 0.9, "max": 0.9}
    floor = {"round_trips": 10, "lost": 0, "payload_bytes": 200, "rtt_ms": pct,
             "rate_hz": 100.0, "samples_ms": [0.2]}
    return {
        "rate_hz": 100.0, "nodes": ["plant", "lane_A"], "machine": {"cpus": 2},
        "rig": {"latency_ms": pct, "latency_split": {"sample_to_sensors_ms": pct,
                                                     "sensors_to_command_ms": pct},
                "frames": 101, "at_plant_ms": at_plant, "loop_deadline": deadlines,
                "fallback_frames": 0, "plant_late_frames": plant_late,
                "plant_max_lateness_ms": 1.0, "lost_messages": {}, "out_of_order": {},
                "skipped_frames": {}, "node_costs": {}, "samples_ms": [0.4]},
        "ping_pong": {"back_to_back": floor, "paced": floor},
        "ratios": {"p50_to_back_to_back": ratio, "p99_to_back_to_back": ratio,
                   "p50_to_paced": ratio, "p99_to_paced": ratio},
        "targets": {t.name: t.as_dict() for t in ts},
    }


@pytest.mark.parametrize("plant_late, missed, p99, ratio, failed", [
    (0, 0, 0.5, 1.5, []),
    # the case the table once contradicted: no plant late frame, but deadline misses
    (0, 3, 0.5, 1.5, ["no loop deadline miss"]),
    (2, 0, 0.5, 1.5, ["no plant late frame"]),
    (0, 0, 1.7, 4.0, ["p99 <= 1 ms", "ratio p50 / paced RTT p50 <= 3"]),
])
def test_latency_targets_read_the_measure_they_print_and_set_the_exit_code(
        plant_late: int, missed: int, p99: float, ratio: float, failed: list[str],
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    from instruments.benchmarks import latency

    res = _latency_report(plant_late, missed, p99, ratio)
    monkeypatch.setattr(latency, "run", lambda *a, **k: res)
    rc = duallane(["bench", "latency", "--duration", "1", "--pings", "10"])
    out = capsys.readouterr().out
    assert rc == (ExitCode.TARGET_MISSED if failed else ExitCode.OK)
    rows = {line.split(":", 1)[1].split("  ")[0].strip(): line
            for line in out.splitlines() if line.strip().startswith("target:")}
    assert sorted(n for n, line in rows.items() if "NOT met" in line) == sorted(failed)
    table = {line.strip().split("  ")[0]: line for line in out.splitlines()}
    # each target names its measure, and that measure's row in the table shows its value
    for name, t in res["targets"].items():
        assert f"({t['measure']}: {t['value']})" in rows[name]
    assert "plant late frames (outputs after the period)" in table
    assert re.search(rf"period\) +{plant_late} \(max lateness",
                     table["plant late frames (outputs after the period)"])
    assert f"{missed} of 100" in table["loop deadline misses (cmd k after sample k+1)"]
    assert res["targets"]["no plant late frame"]["value"] == plant_late
    assert res["targets"]["no loop deadline miss"]["value"] == missed


def test_the_lane_target_reads_the_cpu_per_step() -> None:
    from instruments.benchmarks.lane import step_target

    assert step_target({"cpu_us_per_step": 29.0, "target_us": 30.0}).met is True
    t = step_target({"cpu_us_per_step": 31.0, "target_us": 30.0, "us_per_step_p50": 5.0})
    assert (t.met, t.measure, t.value) == (False, "CPU per step [us]", 31.0)


def test_loop_deadline_counts_late_and_missing_commands() -> None:
    from instruments.benchmarks.latency import loop_deadlines

    sample = {k: k * 0.01 for k in range(6)}  # 100 Hz
    applied = {k: ("A", "assigned") for k in range(6)}
    applied[4] = ("", "hold")  # the plant held: lane A is still in charge
    arrival = {("A", 1): 0.015,  # in time
               ("A", 2): 0.032,  # 2 ms after sample 3
               # frame 3's command never came
               ("B", 3): 0.035,  # the other lane's does not count
               ("A", 4): 0.049}
    res = loop_deadlines(sample, arrival, applied)
    assert res == {"judged": 4, "missed": 2, "never_arrived": 1,
                   "max_overrun_ms": pytest.approx(2.0)}


def test_switching_quick_times_a_random_sensor_fault_and_a_lane_kill(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from supervisor.config import load_thresholds

    res = _bench(tmp_path, "switching", "--seed", "3")
    settle = load_thresholds().settle_s
    (trial,) = res["sensor_trials"]
    # a random hard bias after the settling time, 5-15 % of full load
    assert settle + 1.0 <= trial["start_s"] <= settle + 3.0
    assert 5.0 <= abs(trial["value_pct"]) <= 15.0
    assert trial["onset_k"] == round(trial["start_s"] * 100)
    # in process the chain is deterministic and ordered; a hard fault moves control to B
    assert trial["isolated_state"] == "hard" and trial["switched"]
    steps = [trial[f"{s}_ms"] for s in ("confirmed", "isolated", "decision", "applied")]
    assert steps == sorted(steps) and trial["fuel_step"] is not None
    (kill,) = res["kill_trials"]
    assert kill["killed_lane"] in ("A", "B") and kill["kill_frame"] >= 200
    if not kill.get("lane_faults_before"):
        # the supervisor saw the killed lane stop (its liveliness token can be gone by the
        # kill's own frame), and the other lane's command reached the plant a frame later
        assert kill["switched"] and 0 <= kill["detected_ms"] < kill["applied_ms"]
    assert (tmp_path / "switching.png").stat().st_size > 0
    text = capsys.readouterr().out
    assert "onset -> applied" in text and "kill -> applied" in text


def test_switching_actuator_trials_switch_on_an_open_driver_and_not_on_a_stuck_valve(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    res = _bench(tmp_path, "switching", "--trials", "0", "--kills", "0",
                 "--actuator-trials", "1", "--seed", "4")
    driver, stuck = res["actuator_trials"]
    assert (driver["kind"], stuck["kind"]) == ("driver_open", "stuck")
    assert 2.0 <= driver["start_s"] <= 4.0 and driver["onset_k"] == round(driver["start_s"] * 100)
    # in process the chain is deterministic: the open coil is found, lane B applied in time
    assert (driver["found_class"], driver["found_lane"], driver["switches"]) == ("driver", "A", 1)
    assert driver["found_ms"] <= driver["decision_ms"] < driver["applied_ms"] <= 100.0
    assert abs(driver["fuel_step"]["pct"]) <= 0.5 and driver["ok"]
    assert (stuck["found_class"], stuck["switches"], stuck["ok"]) == ("valve", 0, True)
    s = res["summary"]["actuator"]
    assert (s["driver_open"]["ok"], s["stuck"]["ok"], s["stuck"]["switched"]) == (1, 1, 0)
    assert "actuator trials: driver_open on lane A" in capsys.readouterr().out


def test_switching_draws_differ_but_repeat_with_the_seed() -> None:
    import numpy as np

    from instruments.benchmarks.switching import draw_fault

    def draws(seed: int) -> list[dict]:
        rng = np.random.default_rng(seed)
        return [draw_fault(rng, 10.0, 100.0) for _ in range(20)]

    a = draws(1)
    assert a == draws(1) and a != draws(2)
    assert len({d["signal"] for d in a}) > 1 and {d["value_pct"] > 0 for d in a} == {True, False}
    assert all(11.0 <= d["start_s"] <= 13.0 and 5.0 <= abs(d["value_pct"]) <= 15.0 for d in a)


def test_throughput_quick_reports_both_modes_and_a_profile(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    res = _bench(tmp_path, "throughput", "--top", "5")
    assert res["inprocess"]["frames"] == 101 and res["lockstep"]["frames"] == 101
    for mode in ("inprocess", "lockstep"):
        assert res[mode]["frames_per_s"] > 0 and res[mode]["realtime_factor"] > 0
    assert len(res["inprocess"]["profile_top"]) == 5
    # the collector's passes during the frames are counted and timed
    assert 0.0 <= res["inprocess"]["gc_share"] < 1.0 and len(res["inprocess"]["gc_passes"]) == 3
    parts = {p["part"]: p["share"] for p in res["inprocess"]["profile_by_part"]}
    assert {"plant", "lanes", "supervisor", "virtual_sensor"} <= set(parts)
    assert sum(parts.values()) == pytest.approx(1.0, abs=1e-3)
    assert "cProfile of the in-process rig" in capsys.readouterr().out


def test_requests_quick_counts_applied_and_answered_per_way(tmp_path: Path) -> None:
    res = _bench(tmp_path, "requests")
    rows = {r["way"]: r for r in res["rows"]}
    assert list(rows) == ["put peer", "put client", "get peer", "get client", "duallane inject"]
    assert all(r["n"] == 3 and 0 <= r["applied"] <= 3 for r in rows.values())
    # the ways docs/interfaces.md recommends: every request applied and answered
    for way in ("get client", "duallane inject"):
        assert rows[way]["applied"] == rows[way]["answered"] == 3, rows[way]
    assert rows["put client"]["answered"] is None  # a put has no answer
    assert res["rate_hz"] == 20.0 and res["machine"]["cpus"]


@pytest.mark.parametrize("argv", [["latency", "--rate", "0"], ["campaign", "--cases", "0"],
                                  ["switching", "--trials", "0", "--kills", "0",
                                   "--actuator-trials", "0"],
                                  ["switching", "--actuator-trials", "-1"],
                                  ["switching", "--out", "/nonexistent/dir/x.json"],
                                  ["throughput", "--duration", "-1"],
                                  ["requests", "--n", "0"], ["requests", "--rate", "0"]])
def test_bad_arguments_exit_2(argv: list[str]) -> None:
    assert duallane(["bench", *argv]) == 2


def test_campaign_quick_measures_three_configurations_and_projects(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from tests.deploy.test_campaign import TINY  # cases of 2 s

    spec = tmp_path / "tiny.toml"
    spec.write_text(TINY)
    res = _bench(tmp_path, "campaign", "--spec", str(spec), "--project", "8")
    runs = res["runs"]
    assert list(runs) == ["local_1", "local_2", "dask_2"]
    assert [runs[n]["workers"] for n in runs] == [1, 2, 2]
    assert runs["dask_2"]["scheduler"].startswith("tcp://127.0.0.1:")
    for r in runs.values():
        # every case ran, on at most as many processes as there were workers
        assert r["cases"] == 2 and 1 <= r["processes"] <= r["workers"]
        assert r["engine_hours"] == pytest.approx(2 * 2.0 / 3600)
        assert r["engine_hours_per_wall_hour"] == pytest.approx(
            r["engine_hours"] * 3600 / r["run_s"])
        assert 0.0 < r["busy"] <= 1.0
    assert res["ratio_to_local_1"]["local_1"] == 1.0
    proj = res["projection"]
    assert proj["cores"] == 8 and proj["cases"] == 80 and proj["tail_share"] == 1.0
    d = runs["dask_2"]
    assert proj["engine_hours_per_wall_hour"] == pytest.approx(8 * d["per_worker"] * d["busy"])
    text = capsys.readouterr().out
    assert "dask loopback, 2 workers" in text and "projection, 8 cores" in text


def test_tls_quick_runs_the_rig_and_the_ping_pong_both_ways(tmp_path: Path) -> None:
    if shutil.which("openssl") is None:
        pytest.skip("needs openssl")
    res = _bench(tmp_path, "tls", "--priority", "normal", "--pings", "20",
                 "--keep", str(tmp_path / "runs"))
    (pair,) = res["pairs"]
    for profile in ("tcp", "tls"):
        assert pair[profile]["exit_code"] == 0 and pair[profile]["frames"] == 201
        assert pair[profile]["p50_ms"] > 0.0 and pair[profile]["node_cpu_cores"] > 0.0
    summary = json.loads((tmp_path / "runs" / "0-tls" / "run" / "summary.json").read_text())
    assert summary["distributed"]["endpoint"].startswith("tls/")  # the TLS run was TLS
    assert (tmp_path / "runs" / "0-tls" / "pki" / "lane_A.json5").exists()
    delta = res["median_delta_tls_minus_tcp"]["p50_ms"]
    assert delta == pair["tls"]["p50_ms"] - pair["tcp"]["p50_ms"]
    assert sorted(res["ping_pong_ms"]) == sorted(
        f"{pace}_{p}" for pace in ("back_to_back", "paced") for p in ("tcp", "tls"))
    assert all(0 < v["n"] <= 20 for v in res["ping_pong_ms"].values())

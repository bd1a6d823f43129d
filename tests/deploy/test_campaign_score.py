"""Scoring of campaign cases on synthetic event streams (instruments/campaign/score.py,
report.py)."""

from __future__ import annotations

import pytest

from instruments.campaign.report import summarise
from instruments.campaign.score import (
    Truth,
    coefficient_truth,
    score_case,
    size_band,
    truth_from_series,
)
from instruments.campaign.tally import badness, cohen_kappa, poisson_upper

TAU_RATIO = {"ngg": 1.79, "npt": 1.78, "p3": 1.72, "t3": 1.78, "texh": 2.22, "wf": 1.75}


def ev(t: float, kind: str, src: str = "supervisor", **detail) -> dict:
    return {"k": round(t * 100), "t": t, "src": src, "kind": kind, "detail": detail}


def start() -> list[dict]:
    return [ev(0.0, "supervisor_started", critical_time_s=0.1),
            ev(0.0, "decision", epoch=1, active_lane="A", mode="normal")]


def stream(*events: dict) -> list[dict]:
    return [*start(), *events]


def info(faults: list[dict], cls: str = "bias") -> dict:
    return {"name": "c", "index": 0, "fault_class": cls, "faults": faults,
            "tau_ratio": TAU_RATIO, "band_edges_tau": [1.0, 2.0, 5.0, 20.0]}


def hard_p3_ch1(start_s: float = 20.0) -> dict:
    return {"signal": "p3", "channel": 1, "kind": "bias", "start_s": start_s, "size_tau": 10.0}


TRUTH = Truth(duration_s=40.0, dt_s=0.01)


def test_a_hard_fault_isolated_and_switched_in_time_scores_clean():
    events = stream(
        ev(20.02, "fault_confirmed", signal="p3", by="cross_check"),
        ev(20.02, "fault_isolated", signal="p3", channel=1, state="hard", reason="triplex"),
        ev(20.02, "lane_switched", frm="A", to="B"),
    )
    r = score_case(events, TRUTH, info([hard_p3_ch1()]))
    f = r["faults"][0]
    assert f["detected"] and f["isolated"] and f["class_ok"]
    assert f["detection_latency_s"] == pytest.approx(0.02)
    assert f["switch_needed"] and f["switch_in_time"]
    assert r["wrong_isolations"] == 0 and r["false_alarms"] == 0
    assert r["first_isolation_after_fault"] == "p3/1"
    assert badness(r)[0] < 1.0


def test_a_miss_is_scored_as_a_miss():
    # the supervisor saw nothing after the fault; an event before it does not count
    events = stream(ev(5.0, "fault_confirmed", signal="p3", by="cross_check"))
    r = score_case(events, TRUTH, info([hard_p3_ch1()]))
    f = r["faults"][0]
    assert not f["detected"] and not f["isolated"]
    assert f["detection_latency_s"] is None
    assert f["switch_needed"] and f["switch_in_time"] is False
    assert r["detected"] is False
    assert r["false_alarms"] == 1  # the early event was before any fault: a false alarm
    assert "missed bias p3/1" in badness(r)[1]


def test_a_wrong_isolation_names_the_wrong_channel():
    events = stream(
        ev(20.05, "fault_confirmed", signal="p3", by="cross_check"),
        ev(20.05, "fault_isolated", signal="p3", channel=2, state="hard", reason="triplex"),
    )
    r = score_case(events, TRUTH, info([hard_p3_ch1()]))
    assert r["faults"][0]["detected"] and not r["faults"][0]["isolated"]
    assert r["wrong_isolations"] == 1 and r["wrong"] == ["p3/2"]
    assert r["first_isolation_after_fault"] == "p3/2"
    assert r["false_alarms"] == 0


def test_false_alarms_are_episodes_in_the_fault_free_time():
    events = stream(
        ev(12.0, "fault_confirmed", signal="texh", by="soft"),
        ev(12.0, "fault_isolated", signal="texh", channel=1, state="soft", reason="triplex"),
        ev(12.01, "mode_changed", frm="normal", to="conservative"),
        ev(30.0, "mode_changed", frm="conservative", to="normal"),
    )
    r = score_case(events, TRUTH, info([], cls="fault_free"))
    assert r["false_alarms"] == 2  # 12.0-12.01 is one episode, 30.0 another
    assert r["fault_free_s"] == 40.0
    assert r["first_isolation"] == "texh/1"
    assert r["detected"] is None


def test_a_late_switch_is_not_in_time():
    events = stream(
        ev(20.05, "fault_isolated", signal="p3", channel=1, state="hard", reason="triplex"),
        ev(20.5, "lane_switched", frm="A", to="B"),
    )
    r = score_case(events, TRUTH, info([hard_p3_ch1()]))
    f = r["faults"][0]
    assert f["switch_needed"] and f["switch_latency_s"] == pytest.approx(0.5)
    assert f["switch_in_time"] is False
    assert any("late" in w for w in badness(r)[1])


def test_no_switch_needed_on_the_standby_channel_or_for_a_soft_fault():
    standby = dict(hard_p3_ch1(), channel=2)
    soft = dict(hard_p3_ch1(), size_tau=1.2)
    tiny = dict(hard_p3_ch1(), size_tau=0.5)  # below tau_min: no class expected
    r = score_case(start(), TRUTH, info([standby, soft, tiny]))
    assert [f["switch_needed"] for f in r["faults"]] == [False, False, False]
    assert [f["expected_class"] for f in r["faults"]] == ["hard", "soft", None]
    assert [f["band"] for f in r["faults"]] == ["5-20", "1-2", "0-1"]


def test_the_soft_class_is_checked_against_the_size():
    events = stream(
        ev(21.0, "fault_isolated", signal="p3", channel=1, state="soft", reason="triplex"))
    r = score_case(events, TRUTH, info([hard_p3_ch1()]))
    assert r["faults"][0]["isolated"] and r["faults"][0]["class_ok"] is False


def test_coefficient_truth_and_false_alarms():
    both = [{"signal": "p3", "channel": 1, "kind": "bias", "start_s": 10.0},
            {"signal": "p3", "channel": 2, "kind": "drift", "start_s": 15.0}]
    assert coefficient_truth(12.0, both, None) == "healthy"
    assert coefficient_truth(16.0, both, None) == "sensor_bias:p3"
    # A bias on a worn engine is a sensor bias; with a component fault in the run, both.
    assert coefficient_truth(16.0, both, 14.0) == "sensor_bias:p3"
    assert coefficient_truth(16.0, both, 14.0, 15.0) == "both"
    assert coefficient_truth(14.0, both, 14.0, 15.0) == "component"
    assert coefficient_truth(5.0, [], 0.0) == "component"
    events = stream(ev(8.0, "coefficient_call", call="sensor_bias:wf"),
                        ev(30.0, "coefficient_call", call="component"))
    r = score_case(events, Truth(duration_s=40.0, dt_s=0.01, t_component=20.0),
                   info([], cls="fault_free"))
    assert r["coef_false_alarms"] == 1  # the call at 8 s; at 30 s the engine is deteriorated
    assert r["coef_healthy_s"] == 20.0
    assert r["coef_call"] == "component" and r["coef_ok"]
    assert r["coef_wrong_bias_calls"] == 1  # wf has no bias
    events = stream(ev(17.0, "coefficient_call", call="sensor_bias:p3", signal="p3"),
                    ev(30.0, "coefficient_call", call="both", signal="texh"))
    r = score_case(events, Truth(duration_s=40.0, dt_s=0.01, t_component=0.0), info(both))
    assert r["coef_wrong_bias_calls"] == 1 and r["coef_expected"] == "sensor_bias:p3"


def test_an_undetermined_coefficient_call_is_neither_right_nor_a_false_alarm():
    from instruments.campaign.report import summarise

    worn = Truth(duration_s=40.0, dt_s=0.01, t_component=0.0)
    none = score_case(stream(), worn, info([], cls="fault_free"))
    assert none["coef_call"] == "undetermined" and not none["coef_ok"]
    called = score_case(stream(ev(20.0, "coefficient_call", call="component",
                                  previous="undetermined")), worn, info([], cls="fault_free"))
    assert called["coef_ok"] and called["coef_false_alarms"] == 0
    wrong = score_case(stream(ev(20.0, "coefficient_call", call="healthy",
                                 previous="undetermined")), worn, info([], cls="fault_free"))
    assert not wrong["coef_ok"]
    h = summarise([none, called, wrong])["headline"]
    assert h["coef_accuracy"] == 0.5 and h["coef_undetermined"] == 1


def test_fuel_step_and_npt_excursion_from_the_truth_series():
    wf = [0.5] * 2001 + [0.52] + [0.52] * 2000  # +0.02 kg/s at frame 2001
    npt = [7500.0] * 2100 + [7575.0] * 1902  # +1 % 1 s after the fault
    events = stream(ev(20.0, "lane_switched", frm="A", to="B"))
    truth = truth_from_series(40.0, 0.01, None, npt, wf, 1.0, events, 20.0)
    assert truth.npt_k0 == 2000 and len(truth.npt) == 501  # only the windows are kept
    assert list(truth.wf_windows) == [2000] and len(truth.wf_windows[2000]) == 7
    r = score_case(events, truth, info([hard_p3_ch1()]))
    assert r["fuel_step_pct"] == pytest.approx(2.0)
    assert r["npt_excursion_pct"] == pytest.approx(1.0)
    late = truth_from_series(40.0, 0.01, None, npt, [0.5] * 4002, 1.0, events, 20.0)
    assert score_case(events, late, info([hard_p3_ch1()]))["fuel_step_pct"] == 0.0


def test_size_bands():
    assert size_band(None, [1, 2]) == "n/a"
    assert size_band(0.5, [1, 2]) == "0-1"
    assert size_band(2.0, [1, 2]) == ">=2"


def test_kappa_and_poisson_bound():
    assert cohen_kappa([[5, 0], [0, 5]]) == pytest.approx(1.0)
    assert cohen_kappa([[5, 5], [5, 5]]) == pytest.approx(0.0)
    assert poisson_upper(0, 1.0) == pytest.approx(2.996, abs=1e-3)  # the 3/T rule
    assert poisson_upper(0, 10.0) == pytest.approx(0.2996, abs=1e-4)
    assert poisson_upper(4, 1.0) == pytest.approx(9.154, abs=1e-3)


def test_summary_counts_and_confusion():
    ok = score_case(stream(ev(20.02, "fault_isolated", signal="p3", channel=1,
                                  state="hard", reason="triplex")), TRUTH, info([hard_p3_ch1()]))
    miss = dict(score_case(start(), TRUTH, info([hard_p3_ch1()])), index=1, name="m")
    free = dict(score_case(start(), TRUTH, info([], cls="fault_free")), index=2, name="f")
    s = summarise([free, miss, ok], meta={"out": "OUT"})
    assert s["headline"]["detection_rate"] == 0.5
    assert s["confusion"]["labels"] == ["p3/1", "none"]
    assert s["confusion"]["matrix"] == [[1, 1], [0, 1]]
    assert s["false_alarms"]["residual_logic"]["exposure_h"] == pytest.approx(
        (20.0 + 20.0 + 40.0) / 3600.0, abs=1e-5)
    assert s["worst"][0]["name"] == "m"
    assert s["worst"][0]["rerun"] == "duallane run OUT/cases/m.toml --full"


def test_a_fault_on_a_channel_isolated_before_it_is_masked():
    events = stream(
        ev(12.0, "fault_isolated", signal="p3", channel=1, state="hard", reason="common_mode"))
    r = score_case(events, TRUTH, info([hard_p3_ch1()]))
    f = r["faults"][0]
    assert f["masked"] and not f["detected"]
    assert r["false_alarms"] == 1
    s = summarise([r])
    assert s["headline"]["masked_faults"] == 1
    assert s["headline"]["unmasked_detection_rate"] is None


def test_no_switch_needed_when_the_other_lane_channel_is_already_hard():
    # ngg channel 2 (lane B's) hard first; a hard p3 fault on channel 1 (lane A's, active)
    # then has no healthy lane to switch to.
    first = {"signal": "ngg", "channel": 2, "kind": "bias", "start_s": 15.0, "size_tau": 10.0}
    events = stream(
        ev(15.02, "fault_isolated", signal="ngg", channel=2, state="hard", reason="triplex"),
        ev(20.02, "fault_isolated", signal="p3", channel=1, state="hard", reason="triplex"),
    )
    r = score_case(events, TRUTH, info([first, hard_p3_ch1()], cls="two_signals"))
    assert [f["switch_needed"] for f in r["faults"]] == [False, False]
    # Without the earlier hard channel the same p3 fault needs its switch (and misses it).
    r = score_case(stream(events[-1]), TRUTH, info([hard_p3_ch1()]))
    assert r["faults"][0]["switch_needed"] and r["faults"][0]["switch_in_time"] is False


# ------------------------------------------------------------------------ the report's text


def _table_row(md: str, first: str, section: str = "") -> list[str]:
    """The cells of the markdown table row whose first cell is ``first`` (after the
    heading ``section``)."""
    md = md.split(f"## {section}", 1)[1] if section else md
    row = next(line for line in md.splitlines() if line.startswith(f"| {first} |"))
    return [c.strip() for c in row.strip("|").split("|")]


def _two_bias_cases() -> list[dict]:
    """p3/1 isolated (and switched), then a miss: one of two detected."""
    ok = score_case(stream(ev(20.02, "fault_isolated", signal="p3", channel=1, state="hard",
                              reason="triplex"), ev(20.02, "lane_switched", frm="A", to="B")),
                    TRUTH, info([hard_p3_ch1()]))
    miss = dict(score_case(start(), TRUTH, info([hard_p3_ch1()])), index=1, name="m")
    return [ok, miss]


def test_counts_and_rates_share_a_cell_as_n_of_m():
    from instruments.campaign.report_files import markdown

    md = markdown(summarise(_two_bias_cases(), meta={"out": "OUT"}))
    band = _table_row(md, "bias")  # class | band | faults | detected | isolated | class right
    assert band[2:6] == ["2", "1/2 (50 %)", "1/2 (50 %)", "1/1 (100 %)"]
    # class | cases | all detected | all isolated | wrong isolations | ...
    assert _table_row(md, "bias", "Per case class")[1:4] == ["2", "1/2 (50 %)", "1/2 (50 %)"]
    assert "1/2 (50 %)" in _table_row(md, "detected: all / hard / soft")[1]
    assert _table_row(md, "needed switches in the critical time")[1] == "1/2 (50 %)"


def test_isolated_faults_and_wrong_isolations_are_defined_and_add_up():
    from instruments.campaign.report_files import markdown

    # p3/1 faulty and isolated; t3/2 healthy and isolated soft, then hard: two wrong events
    # on one wrong signal/channel pair.
    events = stream(
        ev(20.02, "fault_isolated", signal="p3", channel=1, state="hard", reason="triplex"),
        ev(21.0, "fault_isolated", signal="t3", channel=2, state="soft", reason="triplex"),
        ev(22.0, "fault_isolated", signal="t3", channel=2, state="hard", reason="triplex"),
    )
    r = score_case(events, TRUTH, info([hard_p3_ch1()]))
    h = summarise([r])["headline"]
    assert h["isolation_accuracy"] == 1.0 and h["isolated_faults"] == 1
    assert h["wrong_isolations"] == 2 and h["wrong_isolation_pairs"] == 1
    assert h["cases_with_wrong_isolations"] == 1
    assert h["isolation_precision"] == 0.5
    md = markdown(summarise([r]))
    assert _table_row(md, "isolated: faults whose signal and channel were isolated")[1] \
        == "1/1 (100 %)"
    assert _table_row(md, "isolations right: of the signal/channel pairs isolated after a "
                          "fault, those with one")[1] == "1/2 (50 %)"
    wrong = next(line for line in md.splitlines() if line.startswith("| wrong isolations"))
    assert wrong.endswith("| 2 on 1 signal/channel pair(s) in 1 case(s) |")


def test_the_coefficient_truth_says_whether_wear_or_a_component_fault_made_it():
    worn = Truth(duration_s=40.0, dt_s=0.01, t_component=0.0)
    free = score_case(start(), worn, info([], cls="fault_free"))
    comp_info = dict(info([], cls="component"), t_component_fault=20.0, index=1)
    comp = score_case(start(), Truth(duration_s=40.0, dt_s=0.01, t_component=21.0), comp_info)
    calls = summarise([free, comp])["coefficient_calls"]
    assert {(c["truth"], c["cause"], c["cases"]) for c in calls} == {
        ("component", "engine wear (health >= 1 % below new)", 1),
        ("component", "component fault", 1)}


def test_throughput_figures_are_labelled_and_consistent():
    from instruments.campaign.report_files import markdown
    from instruments.campaign.tally import throughput

    rows = [{"index": i, "sim_s": 50.0, "wall_s": 20.0, "cpu_s": 10.0} for i in range(2)]
    sessions = [{"started_utc": "x", "workers": 2, "scheduler": "local", "cases_run": 2,
                 "sim_s": 100.0, "wall_s": 50.0}]
    tp = throughput(rows, sessions)
    assert tp["engine_hours_per_wall_hour"] == 2.0  # 100 s simulated in 50 s
    assert tp["engine_hours_per_worker_hour"] == 2.5  # in 40 s of case wall time
    assert tp["engine_hours_per_cpu_hour"] == 5.0
    assert tp["worker_busy"] == 0.4  # 40 s of 2 x 50 s
    per_session = tp["engine_hours_per_worker_hour"] * tp["worker_busy"] * 2
    assert per_session == pytest.approx(tp["engine_hours_per_wall_hour"])
    ok = score_case(start(), TRUTH, info([], cls="fault_free"))
    md = markdown(summarise([ok | rows[0], dict(ok, index=1) | rows[1]], sessions))
    assert _table_row(md, "engine-hours per session wall-hour, all workers (workers: 2; "
                          "start-up included)")[1] == "2"
    assert _table_row(md, "engine-hours per worker wall-hour, inside the cases")[1] == "2.5"
    assert _table_row(md, "engine-hours per worker CPU-hour, inside the cases")[1] == "5"
    assert "(2.5; 5)" not in md


def test_worst_cases_say_none_when_there_are_none():
    from instruments.campaign.report_files import markdown

    clean = score_case(start(), TRUTH, info([], cls="fault_free"))
    md = markdown(summarise([clean]))
    after = md.split("## Worst cases", 1)[1].split("##", 1)[0].strip()
    assert after.startswith("none: ")
    md = markdown(summarise(_two_bias_cases(), meta={"out": "OUT"}))
    after = md.split("## Worst cases", 1)[1].split("##", 1)[0]
    assert "| m | bias | missed bias p3/1; switch missing |" in after


def test_the_plant_s_surge_events_are_counted_per_case_and_in_the_headline():
    surge = ev(30.0, "surge", src="plant", surge_margin_pct=-1.2, episode=1)
    again = ev(31.0, "surge", src="plant", surge_margin_pct=-0.4, episode=2)
    surged = dict(score_case(stream(surge, again), TRUTH, info([], cls="fault_free")),
                  index=0, name="s")
    calm = dict(score_case(start(), TRUTH, info([], cls="fault_free")), index=1, name="c")
    assert surged["surge_events"] == 2 and calm["surge_events"] == 0
    assert surged["false_alarms"] == 0  # a plant event is not the supervisor's alarm
    h = summarise([surged, calm])["headline"]
    assert h["surge_events"] == 2 and h["cases_with_surge"] == 1


def _limits_truth(npt: list[float], sm_min: float) -> Truth:
    return truth_from_series(10.0, 0.5, None, npt, [0.1] * len(npt), 1.0, [], float("inf"),
                             surge_margin_min_pct=sm_min, shed_rpm=4500.0, shed_delay_s=2.0)


def test_a_run_down_under_the_shed_speed_counts_unless_the_load_was_shed():
    # 0.5 s frames: 5 frames (2.5 s) under 4500 rpm in a row, then a 1-frame dip (0.5 s).
    npt = [7500.0] * 4 + [4400.0] * 5 + [7000.0] * 3 + [4000.0] + [7400.0] * 7
    truth = _limits_truth(npt, 9.5)
    assert truth.npt_below_shed_s == pytest.approx(2.5)
    shed = ev(5.0, "load_shed", src="plant", npt=4400.0, stage=1)
    unshed = dict(score_case(start(), truth, info([], cls="fault_free")), index=0, name="u")
    answered = dict(score_case(stream(shed), truth, info([], cls="fault_free")), index=1,
                    name="a")
    brief = _limits_truth([7500.0] * 4 + [4400.0] * 3 + [7500.0] * 13, 14.0)
    dip = dict(score_case(start(), brief, info([], cls="fault_free")), index=2, name="d")
    assert unshed["rundown_unshed"] and not answered["rundown_unshed"]
    assert not dip["rundown_unshed"]  # 1.5 s under it: shorter than the protection's delay
    assert answered["load_sheds"] == 1 and answered["false_alarms"] == 0
    lim = summarise([unshed, answered, dip])["engine_limits"]
    assert lim["rundowns_unshed"] == ["u"]
    assert lim["cases_under_shed_speed"] == 3 and lim["cases_with_load_shed"] == 1
    assert lim["surge_margin_min_pct"]["min"] == pytest.approx(9.5)
    assert lim["cases_below_sm_min"] == 2  # 9.5 % twice, under the lanes' 11 %
    assert lim["lowest"][0]["surge_margin_min_pct"] == pytest.approx(9.5)


def test_rows_without_the_engine_limits_leave_the_section_out():
    old = dict(score_case(start(), TRUTH, info([], cls="fault_free")), index=0, name="o")
    assert old["surge_margin_min_pct"] is None
    assert summarise([old])["engine_limits"] is None

"""Recording completeness: the recording says which control messages it lacks (a realtime
rig beside a busy loop per core: tests/deploy/test_netns_rig.py)."""

from __future__ import annotations

from deploy.stream.stats import CONTROL_KEYS, recording_gaps


def test_gaps_are_what_the_nodes_published_and_the_recording_lacks() -> None:
    reports = {"plant": {"published": {"plant/actuator": 10, "plant/sensors/1": 10}},
               "lane_A": {"published": {"lane/A/command": 9}}, "lane_B": {}}
    gaps = recording_gaps(reports, {"plant/actuator": 8, "plant/sensors/1": 10,
                                    "lane/A/command": 12})
    assert gaps["plant/actuator"] == 2 and gaps["plant/sensors/1"] == 0
    assert gaps["lane/A/command"] == 0  # more recorded (a restarted lane's) is no gap
    assert gaps["lane/B/command"] is None  # nobody says what was published
    assert set(gaps) == set(CONTROL_KEYS)

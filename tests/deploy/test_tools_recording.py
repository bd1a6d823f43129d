"""MCAP recording: file round trip, live recording over zenoh, replay with timing."""

from __future__ import annotations

import argparse
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from bus.codec import encode
from bus.errors import UserError
from bus.keys import Keys
from bus.messages import Event, SensorFrame
from bus.session import free_port, open_session
from deploy.stream.mcap import (
    McapWriter,
    RecordedMessage,
    decoded_stream,
    read_metadata,
    read_recording,
    transcode,
)
from deploy.stream.recorder import BusRecorder
from deploy.tools import replay


def _frame(k: int, channel: int = 1) -> SensorFrame:
    return SensorFrame(k=k, t=k * 0.01, src="plant", t_wall=1.7e9 + k * 0.01, channel=channel,
                       values={"ngg": 9000.0 + k, "p3": 1.2e6})


def _messages(keys: Keys, n: int) -> list[RecordedMessage]:
    out = []
    for k in range(n):
        t = 1_000_000_000 + k * 10_000_000
        out.append(RecordedMessage(keys.sensors(1), encode(_frame(k)), t, t - 1000))
        out.append(RecordedMessage(keys.event, encode(Event(k=k, t=k * 0.01, src="plant",
                                                             kind="tick", detail={"k": k})),
                                   t + 1, t + 1))
    return out


@pytest.mark.parametrize("encoding", ["json", "msgpack"])
def test_file_round_trip_keeps_payloads_clocks_and_metadata(tmp_path: Path,
                                                            encoding: str) -> None:
    keys = Keys("lab/r1")
    msgs = _messages(keys, 20)
    path = tmp_path / "sub" / "rec.mcap"
    with McapWriter(path, metadata={"prefix": "lab/r1"}, encoding=encoding) as w:
        for m in msgs:
            w.write(m)
    assert read_metadata(path) == {"prefix": "lab/r1"}
    assert list(read_recording(path)) == msgs


def test_transcode_keeps_order_and_clocks_and_leaves_out_what_json_cannot_hold(
        tmp_path: Path) -> None:
    keys = Keys("lab/r1")
    msgs = _messages(keys, 5)
    # written out of log-time order, as two session threads may stamp them
    msgs[2], msgs[3] = msgs[3], msgs[2]
    garbage = RecordedMessage(keys.sensors(2), b"\xc1garbage", 2_000_000_000, 2_000_000_000)
    src, dst = tmp_path / "bus.mcap", tmp_path / "plot.mcap"
    with McapWriter(src, metadata={"prefix": keys.prefix}, encoding="msgpack") as w:
        for m in [*msgs, garbage]:
            w.write(m)
    out = transcode(src, dst, metadata={"prefix": keys.prefix}, encoding="json")
    assert out.count == len(msgs) and out.rejected == {keys.sensors(2): 1}
    assert list(read_recording(dst, log_time_order=False)) == msgs
    assert read_metadata(dst) == {"prefix": keys.prefix}
    with dst.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    assert {c.message_encoding for c in summary.channels.values()} == {"json"}


def test_decoded_stream_strips_prefix_and_counts_garbage() -> None:
    keys = Keys("lab/r1")
    good = _messages(keys, 3)
    bad = [
        RecordedMessage(keys.sensors(1), b"\xc1garbage", 5, 5),
        RecordedMessage(keys.sensors(2), encode(_frame(0, channel=1)), 6, 6),  # wrong channel
        RecordedMessage(keys.actuator, encode(_frame(0)), 7, 7),  # wrong type for the key
        RecordedMessage("other/rig/plant/actuator", b"x", 8, 8),  # another rig: ignored
    ]
    rejects: dict[str, int] = {}
    out = list(decoded_stream(good + bad, "lab/r1", rejects))
    assert [k for k, _, _ in out] == ["plant/sensors/1", "supervisor/event"] * 3
    assert [m.k for _, m, _ in out] == [0, 0, 1, 1, 2, 2]
    assert rejects == {"plant/sensors/1": 1, "plant/sensors/2": 1, "plant/actuator": 1}


def test_not_an_mcap_file_is_a_user_error(tmp_path: Path) -> None:
    p = tmp_path / "x.mcap"
    p.write_bytes(b"hello")
    with pytest.raises(UserError, match="not an MCAP file"):
        list(read_recording(p))
    with pytest.raises(UserError, match="cannot open"):
        list(read_recording(tmp_path / "missing.mcap"))


@pytest.mark.parametrize("encoding", ["json", "msgpack"])
def test_bus_recorder_records_what_is_published(tmp_path: Path, encoding: str) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    keys = Keys("test/rec")
    listener = open_session(endpoint=endpoint, listen=True)
    try:
        recorder = BusRecorder(listener, keys.everything, tmp_path / "r.mcap",
                               metadata={"prefix": keys.prefix}, encoding=encoding)
        talker = open_session(endpoint=endpoint)
        try:
            pub = talker.declare_publisher(keys.sensors(1))
            deadline = time.monotonic() + 10
            while not pub.matching_status.matching and time.monotonic() < deadline:
                time.sleep(0.02)
            payloads = [encode(_frame(k)) for k in range(50)]
            for p in payloads:
                pub.put(p)
            deadline = time.monotonic() + 10
            while recorder.count < len(payloads) and time.monotonic() < deadline:
                time.sleep(0.02)
            pub.undeclare()
        finally:
            talker.close()
        # while the run goes, a json recording keeps the bus payloads beside the file
        part = tmp_path / "r.mcap.part"
        assert part.exists() == (encoding == "json")
        assert recorder.to_transcode == (len(payloads) if encoding == "json" else 0)
        recorder.close()
        assert not part.exists()
        assert recorder.count == len(payloads) and recorder.rejected == {}
        assert recorder.to_transcode == 0
    finally:
        listener.close()
    recs = list(read_recording(tmp_path / "r.mcap"))
    assert [r.payload for r in recs] == payloads
    assert {r.key for r in recs} == {keys.sensors(1)}
    with (tmp_path / "r.mcap").open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    assert [c.message_encoding for c in summary.channels.values()] == [encoding]
    assert [s.name for s in summary.schemas.values()] == ["duallane.SensorFrame"]
    assert all(r.log_time_ns > 0 and r.publish_time_ns > 0 for r in recs)


class _Sample:
    """What :func:`deploy.stream.recorder.sample_to_message` reads of a zenoh sample."""

    def __init__(self, key: str, payload: bytes) -> None:
        self.key_expr, self.timestamp = key, None
        self.payload = type("Payload", (), {"to_bytes": lambda _: payload})()


class _Session:
    def declare_subscriber(self, key_expr: str, cb: Any) -> Any:
        self.cb = cb
        return type("Subscriber", (), {"undeclare": lambda _: None})()


def test_an_interrupted_json_transcode_leaves_the_bus_recording_and_no_half_file(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    keys = Keys("lab/r1")
    session = _Session()
    path = tmp_path / "r.mcap"
    recorder = BusRecorder(session, keys.everything, path, metadata={"prefix": keys.prefix})
    payloads = [encode(_frame(k)) for k in range(5)]
    for p in payloads:
        session.cb(_Sample(keys.sensors(1), p))

    def interrupted(src: Path, dst: Path, **_: Any) -> None:
        dst.write_bytes(b"\x89MCAP0\r\n half")
        raise KeyboardInterrupt

    monkeypatch.setattr("deploy.stream.recorder.transcode", interrupted)
    with pytest.raises(KeyboardInterrupt):
        recorder.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.mcap.part"]
    assert [r.payload for r in read_recording(tmp_path / "r.mcap.part")] == payloads
    with (tmp_path / "r.mcap.part").open("rb") as fh:
        part = make_reader(fh).get_summary()
    assert part is not None and part.schemas == {}  # the JSON file builds them at close
    monkeypatch.undo()
    recorder.close()  # a second close finishes the job
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.mcap"]
    assert [r.payload for r in read_recording(path)] == payloads


def test_replay_republishes_with_original_spacing(tmp_path: Path) -> None:
    src_keys, dst_keys = Keys("test/orig"), Keys("test/replayed")
    msgs = _messages(src_keys, 10)  # 10 ms apart: 90 ms in all
    src = tmp_path / "src.mcap"
    with McapWriter(src, metadata={"prefix": src_keys.prefix}) as w:
        for m in msgs:
            w.write(m)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    args = argparse.Namespace(recording=src, speed=0.5, endpoint=endpoint, connect=False,
                              prefix=dst_keys.prefix, config=None, wait_s=10.0)
    result: list[int] = []
    player = threading.Thread(target=lambda: result.append(replay.main(args)))
    player.start()
    time.sleep(0.3)  # let the replayer open its listening session first
    session = open_session(endpoint=endpoint)
    try:
        with BusRecorder(session, dst_keys.everything, tmp_path / "dst.mcap",
                         metadata={"prefix": dst_keys.prefix}) as recorder:
            player.join(timeout=30)
            deadline = time.monotonic() + 5
            while recorder.count < len(msgs) and time.monotonic() < deadline:
                time.sleep(0.02)
    finally:
        session.close()
    assert result == [0]
    got = list(read_recording(tmp_path / "dst.mcap"))
    assert [r.payload for r in got] == [m.payload for m in msgs]
    assert {r.key.rsplit("/plant", 1)[0].rsplit("/supervisor", 1)[0] for r in got} == {
        dst_keys.prefix}
    # speed 0.5: 90 ms of recording take about 180 ms
    span_s = (got[-1].log_time_ns - got[0].log_time_ns) * 1e-9
    assert 0.12 < span_s < 1.0


def test_replay_rejects_bad_speed(tmp_path: Path) -> None:
    args = argparse.Namespace(recording=tmp_path / "x.mcap", speed=0.0, endpoint="tcp/127.0.0.1:1",
                              connect=False, prefix=None, config=None, wait_s=0.0)
    with pytest.raises(UserError, match="--speed"):
        replay.main(args)

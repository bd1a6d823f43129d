"""The msgpack codec registered for zenoh-cli shows real rig payloads as JSON and back."""

from __future__ import annotations

import json
from importlib.metadata import entry_points

from bus.codec import decode, encode
from bus.messages import SensorFrame
from bus.zenoh_cli import decode_to_json, encode_from_json


def test_a_sensor_frame_reads_as_json_and_goes_back_to_the_same_payload() -> None:
    msg = SensorFrame(k=7, t=0.07, src="plant", t_wall=1.5, channel=2,
                      values={"ngg": 11200.0, "p3": 1.7e6})
    text = decode_to_json("duallane/rig0/plant/sensors/2", encode(msg))
    assert "\n" not in text
    data = json.loads(text)
    assert data["k"] == 7 and data["channel"] == 2 and data["values"]["p3"] == 1.7e6
    back = encode_from_json("duallane/rig0/plant/sensors/2", text)
    assert decode(back, SensorFrame) == msg


def test_the_codec_is_registered_for_zenoh_cli() -> None:
    dec = {e.name: e.value for e in entry_points(group="zenoh_cli.codecs.decoders")}
    enc = {e.name: e.value for e in entry_points(group="zenoh_cli.codecs.encoders")}
    assert dec.get("msgpack") == "bus.zenoh_cli:decode_to_json"
    assert enc.get("msgpack") == "bus.zenoh_cli:encode_from_json"

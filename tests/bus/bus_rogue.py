"""A rogue publisher: garbage on every key of a rig (for robustness tests; importable).

``garbage(keys, frame, epoch)`` lists ``(key, payload, expected reason)``: random bytes,
non-maps, schema breaks, NaN/inf, huge values, wrong version, wrong lane names and sources,
old frames and old epochs. Every payload that decodes at all carries ``t_wall = MARK`` so a
recorder can tell the rogue's messages from the rig's.
"""

from __future__ import annotations

import math
import random
import threading
from typing import Any

import msgpack
import zenoh
from msgspec.structs import replace

from bus.codec import MAX_PAYLOAD_BYTES, to_map
from bus.keys import Keys
from bus.messages import Assignment, Envelope, LaneCommand, SensorFrame
from bus.signals import SIGNALS

MARK = 4242.0
"""``t_wall`` of every rogue message that is well formed enough to carry one."""


def _pack(obj: Any) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def _valid_like(keys: Keys, key: str, frame: int, epoch: int) -> dict[str, Any]:
    """A well-formed map for ``key`` (then broken by the caller), frame ``frame``."""
    spec = keys.spec(key)
    assert spec is not None
    src = spec.origin.src or "tool"
    t = frame * 0.01
    msg: Envelope
    if spec.msg_type is SensorFrame:
        msg = SensorFrame(
            k=frame,
            t=t,
            src=src,
            t_wall=MARK,
            channel=spec.origin.channel or 1,
            values={s: 1.0 for s in SIGNALS},
        )
    elif spec.msg_type is LaneCommand:
        msg = LaneCommand(
            k=frame,
            t=t,
            src=src,
            t_wall=MARK,
            lane=spec.origin.lane or "A",
            wf_demand=0.1,
            mode="normal",
            role="active",
            epoch=epoch,
            limiter="rogue",
        )
    elif spec.msg_type is Assignment:
        msg = Assignment(
            k=frame,
            t=t,
            src=src,
            t_wall=MARK,
            epoch=epoch,
            active_lane="B",
            mode="conservative",
            sources={},
            kappa={},
            channels={},
        )
    else:
        return {"v": 1, "k": frame, "t": t, "src": src, "t_wall": MARK}
    return to_map(msg)


def garbage(keys: Keys, frame: int, epoch: int, seed: int = 0) -> list[tuple[str, bytes, str]]:
    """Bad payloads for every data key; ``frame``/``epoch``: values already superseded."""
    rng = random.Random(seed)
    out: list[tuple[str, bytes, str]] = []
    for spec in keys.catalog():
        key = spec.key
        base = _valid_like(keys, key, frame, epoch)
        out += [
            (key, bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 64))), "malformed"),
            (key, b"", "malformed"),
            (key, _pack([1, 2, 3]), "not_a_map"),
            (key, _pack("sensors"), "not_a_map"),
            (key, _pack({**base, "v": 99}), "wrong_version"),
            (key, _pack({k: v for k, v in base.items() if k != "k"}), "missing_field"),
            (key, _pack({**base, "rogue": 1}), "extra_field"),
            (key, _pack({**base, "k": "seven"}), "wrong_type"),
            (key, _pack({**base, "t": math.nan}), "non_finite"),
            (key, _pack({**base, "t": math.inf}), "non_finite"),
            (key, _pack({**base, "k": -5}), "out_of_range"),
            (key, b"\x80" * (MAX_PAYLOAD_BYTES + 10), "too_large"),
        ]
        if spec.msg_type is SensorFrame:
            out += [
                (key, _pack({**base, "values": {"ngg": 1e15}}), "out_of_range"),
                (key, _pack({**base, "values": {"ngg": math.nan}}), "non_finite"),
                (key, _pack({**base, "values": {"warp": 1.0}}), "unknown_signal"),
                (key, _pack({**base, "channel": 3 - base["channel"]}), "wrong_channel"),
                (key, _pack({**base, "src": "lane_A"}), "wrong_src"),
                (key, _pack(base), "stale_frame"),
            ]
        if spec.msg_type is LaneCommand:
            out += [
                (key, _pack({**base, "lane": "C"}), "wrong_lane"),
                (key, _pack({**base, "wf_demand": 1e9}), "out_of_range"),
                (key, _pack({**base, "mode": "turbo"}), "bad_value"),
                (key, _pack(base), "stale_frame"),
            ]
        if spec.msg_type is Assignment:
            out += [
                (key, _pack({**base, "active_lane": "Z"}), "wrong_lane"),
                (key, _pack(base), "stale_frame"),
            ]
    return out


def stale_epoch(keys: Keys, frame: int, epoch: int) -> tuple[str, bytes, str]:
    """An assignment of a current-or-later ``frame`` under an ``epoch`` already superseded."""
    msg = Assignment(
        k=frame,
        t=frame * 0.01,
        src="supervisor",
        t_wall=MARK,
        epoch=epoch,
        active_lane="B",
        mode="conservative",
        sources={},
        kappa={},
        channels={},
    )
    return keys.assignment, _pack(to_map(replace(msg))), "stale_epoch"


class Rogue:
    """Publishes garbage on a rig from its own session, once the rig is past ``after``."""

    def __init__(self, session: zenoh.Session, keys: Keys, after: int = 20) -> None:
        self.session, self.keys, self.after = session, keys, after
        self.sent: dict[str, int] = {}
        self._seen = threading.Event()
        self._sub = session.declare_subscriber(keys.sensors(1), self._cb)

    def _cb(self, sample: zenoh.Sample) -> None:
        try:
            k = msgpack.unpackb(sample.payload.to_bytes(), raw=False)["k"]
            if isinstance(k, int) and k >= self.after:
                self._seen.set()
        except Exception:
            pass

    def attack(self, rounds: int = 3, last_frame: int = 10_000, timeout_s: float = 30.0) -> None:
        """Wait until the rig is past frame ``after``, then publish ``rounds`` of garbage.

        ``last_frame``: the run's last frame, used for the old-epoch assignment (a frame
        not reached yet, so only the epoch check can catch it).
        """
        if not self._seen.wait(timeout_s):
            raise AssertionError("the rig never got past the frame the rogue waits for")
        for r in range(rounds):
            # An old epoch on a frame not seen yet: the epoch check must catch it.
            batch = [stale_epoch(self.keys, frame=last_frame, epoch=0)]
            batch += garbage(self.keys, frame=1, epoch=0, seed=r)
            for key, payload, reason in batch:
                self.session.put(key, payload)
                self.sent[reason] = self.sent.get(reason, 0) + 1
        self._sub.undeclare()

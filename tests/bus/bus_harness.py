"""Run toy nodes over zenoh in threads of one process (one session each), with a recorder."""

from __future__ import annotations

import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import bus_toy as toy
import zenoh

from bus.codec import Rejected, decode
from bus.graph import NodeBinding
from bus.keys import Keys
from bus.messages import Envelope
from bus.runner import NodeReport, RunnerConfig, run_node
from bus.session import free_port, open_session


@dataclass
class RigResult:
    reports: dict[str, NodeReport]
    stream: list[tuple[str, Envelope]]
    nodes: dict[str, Any] = field(default_factory=dict)
    undecodable: int = 0


class Recorder:
    """Subscribes to ``<prefix>/**`` (data keys only) and keeps the decoded stream."""

    def __init__(self, session: zenoh.Session, keys: Keys) -> None:
        self.keys = keys
        self.specs = {s.key: s for s in keys.catalog()}
        self.raw: list[tuple[str, bytes]] = []
        self.lock = threading.Lock()
        self.sub = session.declare_subscriber(keys.everything, self._cb)
        self.token = session.liveliness().declare_token(keys.alive("recorder"))

    def _cb(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.raw.append((str(sample.key_expr), sample.payload.to_bytes()))

    def stream(self) -> tuple[list[tuple[str, Envelope]], int]:
        out, bad = [], 0
        with self.lock:
            raw = list(self.raw)
        for key, payload in raw:
            spec = self.specs.get(key)
            if spec is None:
                continue
            try:
                out.append((key, decode(payload, spec.msg_type, spec.origin)))
            except Rejected:
                bad += 1
        return out, bad

    def close(self) -> None:
        self.token.undeclare()
        self.sub.undeclare()


def run_toy_rig(
    frames: int,
    nodes: Sequence[str],
    mode: str = "lockstep",
    *,
    keys: Keys | None = None,
    endpoint: str | None = None,
    config: RunnerConfig | None = None,
    during: Any = None,
    rate_hz: float = 100.0,
    overrides: dict[str, tuple[Any, type]] | None = None,
    config_files: dict[str, Any] | None = None,
    wait_for: tuple[str, ...] = ("recorder",),
) -> RigResult:
    """Run the toy nodes ``nodes`` for ``frames`` frames; ``during(session, keys)`` runs in
    the main thread while the rig runs (e.g. a rogue publisher); ``overrides`` replaces
    toy nodes by ``(node, inputs class)``."""
    keys = keys or Keys(f"test/rig{free_port()}")
    endpoint = endpoint or f"tcp/127.0.0.1:{free_port()}"
    config = config or RunnerConfig(lockstep_timeout_s=2.0, startup_timeout_s=10.0, linger_s=0.1)
    # ``config_files``: a zenoh config per node id and "hub" (e.g. the secure profile's).
    if config_files is not None:
        hub = open_session(config_file=config_files["hub"])
    else:
        hub = open_session(endpoint=endpoint, listen=True)
    sessions: list[zenoh.Session] = []
    reports: dict[str, NodeReport] = {}
    built: dict[str, Any] = {}
    stop = threading.Event()
    threads = []
    recorder = Recorder(hub, keys)
    try:
        for name in nodes:
            node, inputs = (overrides or {}).get(name) or toy.build(name)
            built[name] = node
            if config_files is not None:
                session = open_session(config_file=config_files[name])
            else:
                session = open_session(endpoint=endpoint)
            sessions.append(session)

            def target(
                name: str = name,
                node: Any = node,
                inputs: type = inputs,
                session: zenoh.Session = session,
            ) -> None:
                reports[name] = run_node(
                    name,
                    scenario_path=None,
                    mode=mode,
                    session=session,
                    keys=keys,
                    stop=stop,
                    binding=NodeBinding(node, inputs),
                    nodes=nodes,
                    frames=frames,
                    frame_rate_hz=rate_hz,
                    config=config,
                    wait_for=wait_for,
                )

            threads.append(threading.Thread(target=target, name=f"node-{name}"))
        for t in threads:
            t.start()
        if during is not None:
            during(hub, keys)
        for t in threads:
            t.join(timeout=60.0)
        stop.set()
        for t in threads:
            t.join(timeout=10.0)
        assert not any(t.is_alive() for t in threads), "a node thread did not stop"
        stream, bad = recorder.stream()
    finally:
        stop.set()
        recorder.close()
        for s in sessions:
            s.close()
        hub.close()
    return RigResult(reports, stream, built, bad)

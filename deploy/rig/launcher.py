"""The multi-process rig: one OS process per node, a recorder, and the run's outputs.

``duallane run SCENARIO --mode lockstep|realtime --out DIR`` comes here through
:func:`deploy.rig.run.run` (:func:`run_distributed`). The launcher

1. checks that nothing listens on the endpoint's port, then spawns one ``duallane node NAME``
   process per node of the run (the full rig unless ``nodes`` names a part of it; spawn
   first: no process is forked while a zenoh session is open), each in its own process group
   in the launcher's session;
2. opens its own zenoh session listening on the endpoint: on one machine it is the rendezvous
   peer every node connects to (no router binary, multicast scouting off);
3. records every message on ``<prefix>/**`` to ``DIR/recording.mcap`` (:mod:`deploy.stream.mcap`;
   JSON messages by default, ``--encoding msgpack`` for the bus payloads);
4. waits for the plant to finish the scenario, lets the other nodes finish, then derives the
   same outputs as an inprocess run from the recorded stream, plus what only a distributed run
   has (latency, late frames, per-node rejects and exit codes) in ``summary.json``.

On Ctrl-C (SIGINT) or SIGTERM every child gets SIGTERM, then SIGKILL after a grace period.
Children also get SIGTERM from the kernel if the launcher itself dies (Linux), so no process is
left behind. ``DIR/pids.json`` lists the children while the rig runs (for tests and tools).
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from bus.errors import UserError
from bus.keys import Keys
from bus.rig import DRIVER
from bus.runner import REALTIME_SWITCH_INTERVAL_S
from bus.session import (
    check_port_free,
    open_session,
    parse_endpoint,
    reserve_port,
)
from deploy.exitcodes import ExitCode
from deploy.outputs.recorded import messages_said, write_recorded_outputs
from deploy.priority import NODE_PRIORITY, RECORDER_PRIORITY, use_fifo, use_normal
from deploy.progress import FrameWatch, RunProgress
from deploy.rig.build import parse_nodes
from deploy.rig.options import DistributedOptions
from deploy.stopping import on_stop_signals
from deploy.stream.recorder import BusRecorder

RECORDER = "recorder"  # the launcher's liveliness name: the plant waits for it before frame 0


def secure_endpoint(endpoint: str) -> str:
    """The secure profile's endpoint: ``tls/``, the same host and port as ``tcp/`` would be."""
    proto, host, port = parse_endpoint(endpoint)
    if proto not in ("tcp", "tls"):
        raise UserError(f"--secure: endpoint {endpoint!r}: expected tls/<host>:<port>")
    return f"tls/{host}:{port}"


def run_timeout_s(mode: str, duration_s: float, frames: int) -> float:
    """A safety net, not a pace: realtime runs take their duration; a lockstep frame never
    waits more than the runner's per-frame timeout, and is normally milliseconds."""
    if mode == "realtime":
        return 120.0 + 2.0 * duration_s
    return 300.0 + 0.5 * frames


def _die_with_parent() -> None:  # runs in the child between fork and exec
    with contextlib.suppress(Exception):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def node_command(name: str, opts: DistributedOptions, nodes: Sequence[str]) -> list[str]:
    """The command line of one node process (``duallane node ...``)."""
    program = opts.node_program or (sys.executable, "-m", "deploy.cli", "node")
    return [
        *opts.node_prefix.get(name, ()), *program, name,
        "--scenario", str(opts.scenario),
        "--mode", opts.mode,
        *(("--zenoh-config", str(opts.secure / f"{name}.json5")) if opts.secure
          else ("--endpoint", opts.endpoint)),
        "--prefix", opts.prefix,
        "--nodes", ",".join(nodes),
        "--wait-for", RECORDER,
        "--report", str(opts.out / "nodes" / f"{name}.json"),
        *(("--progress", str(progress_file(opts))) if name == DRIVER and not opts.quiet
          else ()),
        *(("--duration", repr(opts.duration_s)) if opts.duration_s is not None else ()),
        *(("--plant-fmu", str(opts.plant_fmu), "--fmu-map", str(opts.fmu_map))
          if name == DRIVER and opts.plant_fmu is not None else ()),
        *(("--rt-priority", str(NODE_PRIORITY[name])) if opts.fifo else ()),
        *(("--zenoh-config", opts.zenoh_config) if opts.zenoh_config else ()),
        # the plant starts once the recorder is there, which waits for the external nodes
        *(("--startup-timeout", repr(opts.external_timeout_s + 30.0)) if opts.external else ()),
    ]


def progress_file(opts: DistributedOptions) -> Path:
    """Where the plant keeps its frames done and late frames (``duallane node --progress``)."""
    return opts.out / "nodes" / f"{DRIVER}.progress"


@dataclass
class Child:
    """One node process and what became of it."""

    name: str
    proc: subprocess.Popen[bytes]
    log: Path
    returncode: int | None = None
    ended_s: float | None = None  # seconds after start
    signalled: str | None = None  # "SIGTERM"/"SIGKILL" when the launcher had to stop it

    @property
    def pid(self) -> int:
        return self.proc.pid

    def poll(self, t0: float) -> int | None:
        if self.returncode is None:
            rc = self.proc.poll()
            if rc is not None:
                self.returncode, self.ended_s = rc, time.monotonic() - t0
        return self.returncode


@dataclass
class Launcher:
    """Spawn, watch and stop the node processes of one distributed run."""

    opts: DistributedOptions
    children: dict[str, Child] = field(default_factory=dict)
    deaths: list[dict[str, Any]] = field(default_factory=list)  # children that died mid-run
    t0: float = 0.0

    def say(self, text: str) -> None:
        if not self.opts.quiet:
            print(text, flush=True)

    def spawn(self) -> None:
        try:
            names = list(parse_nodes(self.opts.nodes))
        except UserError as exc:
            raise UserError(f"nodes: {exc}") from None
        logs = self.opts.out / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        reports = self.opts.out / "nodes"
        reports.mkdir(exist_ok=True)
        for stale in [*reports.glob("*.json"), *reports.glob("*.progress")]:  # an earlier run's
            stale.unlink()
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.t0 = time.monotonic()
        try:
            for name in (n for n in names if n not in self.opts.external):
                log = logs / f"{name}.log"
                with log.open("wb") as fh:
                    proc = subprocess.Popen(
                        node_command(name, self.opts, names), stdin=subprocess.DEVNULL, stdout=fh,
                        stderr=subprocess.STDOUT, env=env,
                        # own process group in the launcher's session: the terminal's Ctrl-C
                        # reaches the launcher only, which then stops the children in order;
                        # whoever started the launcher in a session of its own can reap the
                        # whole rig by that session
                        process_group=0,
                        preexec_fn=_die_with_parent if sys.platform == "linux" else None,
                    )
                self.children[name] = Child(name, proc, log)
        except BaseException:
            self.stop()
            raise
        self._write_pids()

    def _write_pids(self) -> None:
        pids = {"launcher": os.getpid(), **{n: c.pid for n, c in self.children.items()}}
        tmp = self.opts.out / "pids.json.tmp"
        tmp.write_text(json.dumps(pids, indent=1) + "\n")
        tmp.replace(self.opts.out / "pids.json")  # atomic: readers never see half a file

    def poll(self) -> None:
        """Note children that ended; report those that died before the plant finished."""
        driver_done = self.children[DRIVER].returncode is not None
        for child in self.children.values():
            if child.returncode is None and child.poll(self.t0) is not None and (
                child.returncode != 0 and not driver_done
            ):
                self.deaths.append({"node": child.name, "returncode": child.returncode,
                                    "at_s": round(child.ended_s or 0.0, 3)})
                # a warning, not progress: printed even when quiet
                print(f"node {child.name} died (exit code {child.returncode}, "
                      f"log {child.log})", file=sys.stderr, flush=True)

    def running(self) -> list[Child]:
        self.poll()
        return [c for c in self.children.values() if c.returncode is None]

    def wait(self, poll_s: float = 0.05,
             on_poll: Callable[[], None] | None = None) -> bool:
        """Wait for the plant to finish, then for the others (up to the grace period);
        ``on_poll`` is called every ``poll_s`` meanwhile (progress).

        Returns False on the run's timeout.
        """
        deadline = self.t0 + (self.opts.timeout_s or float("inf"))
        while self.children[DRIVER].poll(self.t0) is None:
            self.poll()
            if on_poll is not None:
                on_poll()
            if time.monotonic() > deadline:
                self.say(f"run timed out after {self.opts.timeout_s:g} s")
                return False
            time.sleep(poll_s)
        self.poll()
        linger = time.monotonic() + self.opts.grace_s
        while self.running() and time.monotonic() < linger:
            time.sleep(poll_s)
        return True

    def stop(self) -> None:
        """SIGTERM every running child, SIGKILL after the grace period, reap them all."""
        for sig in (signal.SIGTERM, signal.SIGKILL):
            alive = [c for c in self.children.values() if c.poll(self.t0) is None]
            if not alive:
                break
            for c in alive:
                with contextlib.suppress(ProcessLookupError):
                    c.proc.send_signal(sig)
                    c.signalled = sig.name
            end = time.monotonic() + self.opts.grace_s
            while any(c.poll(self.t0) is None for c in alive) and time.monotonic() < end:
                time.sleep(0.02)
        for c in self.children.values():
            if c.returncode is None:  # SIGKILL cannot be refused; reap it
                c.proc.wait()
                c.poll(self.t0)
        with contextlib.suppress(OSError):
            (self.opts.out / "pids.json").unlink()

    def exit_codes(self) -> dict[str, dict[str, Any]]:
        return {
            n: {"pid": c.pid, "returncode": c.returncode, "stopped_by": c.signalled,
                "ended_s": None if c.ended_s is None else round(c.ended_s, 3)}
            for n, c in self.children.items()
        }


def _raise_interrupt(signum: int, frame: object) -> None:
    """SIGTERM like Ctrl-C: both shut the rig down the same way."""
    raise KeyboardInterrupt


def run_distributed(opts: DistributedOptions) -> int:
    """Run ``opts.scenario`` with one process per node; write the run's outputs to
    ``opts.out``; the run's exit code (:class:`deploy.exitcodes.ExitCode`). Callers come
    through :func:`deploy.rig.run.run`, which makes the options."""
    from plant.scenario import load_scenario

    sc = load_scenario(opts.scenario)  # what every node will load: fail here, not five times
    if opts.duration_s is not None:
        sc = sc.with_duration(opts.duration_s)
    if opts.timeout_s is None:
        opts = replace(opts, timeout_s=run_timeout_s(opts.mode, sc.duration_s, sc.frames))
    if opts.secure:
        opts = replace(opts, endpoint=secure_endpoint(opts.endpoint))
    # fail before spawning anything: on a taken port the nodes would join whatever listens
    # there (another rig, perhaps on the same prefix)
    check_port_free(opts.endpoint, loopback_only=not (opts.secure or opts.zenoh_config))
    asked = opts.endpoint
    # port 0: a free port, held until the rendezvous peer listens on it, so that every node
    # is given the real one (bus.session.reserve_port)
    endpoint, reservation = reserve_port(opts.endpoint)
    made = not opts.out.exists()
    try:
        return _run_reserved(sc, replace(opts, endpoint=endpoint), reservation, asked)
    except UserError:
        if made:
            remove_if_empty(opts.out)  # a refused run leaves no empty output folder
        raise
    finally:
        if reservation is not None:
            reservation.close()


def remove_if_empty(folder: Path) -> None:
    """Remove ``folder`` when it holds no file (only empty folders, or nothing)."""
    import shutil

    if folder.is_dir() and not any(p.is_file() for p in folder.rglob("*")):
        shutil.rmtree(folder, ignore_errors=True)


def _run_reserved(sc: Any, opts: DistributedOptions, reservation: Any, asked: str) -> int:
    """:func:`run_distributed` once the endpoint is settled (``reservation``: the socket
    that holds a picked port until the launcher's session listens on it)."""
    opts.out.mkdir(parents=True, exist_ok=True)
    if asked != opts.endpoint and opts.quiet:
        # the tools need it to join the rig: said even when quiet (else the rig's line says it)
        print(f"endpoint {opts.endpoint} (a free port for {asked})", file=sys.stderr,
              flush=True)
    recorder_config = opts.zenoh_config
    if opts.secure:
        from bus.secure import RECORDER_CONFIG, rig_configs

        configs = rig_configs(opts.secure, parse_nodes(opts.nodes), endpoint=opts.endpoint,
                              prefix=opts.prefix)
        recorder_config = str(configs[RECORDER_CONFIG])
    launcher = Launcher(opts)
    recording = opts.out / "recording.mcap"
    recording.unlink(missing_ok=True)  # an earlier run's must not pass for this one's
    completed = interrupted = False
    recorder_priority = "normal"
    left_out: dict[str, int] = {}
    recorder: BusRecorder | None = None
    with on_stop_signals(_raise_interrupt):
        try:
            launcher.spawn()
            launcher.say(f"rig {opts.prefix} on {opts.endpoint}: "
                         f"{', '.join(launcher.children)} ({opts.mode})")
            # the recorder stamps arrivals: under real-time priority too when the nodes are,
            # set before its session opens so zenoh's threads inherit it
            switch = sys.getswitchinterval()
            if opts.fifo:
                recorder_priority = use_fifo(RECORDER_PRIORITY)
                sys.setswitchinterval(REALTIME_SWITCH_INTERVAL_S)  # the writer holds the GIL
                launcher.say(f"real-time priorities: nodes {NODE_PRIORITY} (SCHED_FIFO), "
                             f"recorder {recorder_priority}")
            # the rendezvous peer: listening on the endpoint, multicast scouting off
            # (the secure profile's recorder config listens on it already)
            session = open_session(endpoint=None if opts.secure else opts.endpoint,
                                   listen=True, config_file=recorder_config)
            if reservation is not None:
                reservation.close()  # the listener holds the port now
            try:
                meta = {"prefix": opts.prefix, "mode": opts.mode, "scenario": str(opts.scenario),
                        "endpoint": opts.endpoint}
                # the plant's frames, from the stream the recorder writes (its writer thread)
                watch = FrameWatch(opts.prefix, progress_file(opts), opts.mode == "realtime")
                with BusRecorder(session, f"{opts.prefix}/**", recording, metadata=meta,
                                 encoding=opts.encoding,
                                 on_message=None if opts.quiet else watch.on_message
                                 ) as recorder:
                    if opts.external:
                        from deploy.rig.external import wait_for_external

                        wait_for_external(session, Keys(opts.prefix).alive, opts.external,
                                          opts.external_timeout_s,
                                          f"{opts.endpoint}, prefix {opts.prefix}")
                    token = session.liveliness().declare_token(Keys(opts.prefix).alive(RECORDER))
                    shown = None if opts.quiet else RunProgress(sc.name, sc.frames,
                                                                sc.frame_rate_hz)
                    try:
                        completed = launcher.wait(
                            on_poll=None if shown is None else lambda: watch.report(shown))
                    finally:
                        token.undeclare()
                        if shown is not None:
                            watch.report(shown, force=True)
                            shown.close()
                    if recorder.to_transcode:
                        launcher.say(f"writing the JSON recording ({recorder.to_transcode} "
                                     "messages)")
                left_out = recorder.rejected
            finally:
                session.close()
                use_normal()  # outputs and plots are not time-critical
                sys.setswitchinterval(switch)
        except KeyboardInterrupt:
            interrupted = True
            launcher.say("interrupted: stopping the rig")
        finally:
            launcher.stop()
    codes = launcher.exit_codes()
    run_meta = {"scenario": sc.name, "description": sc.description,
                "scenario_path": sc.path, "seed": sc.seed, "mode": opts.mode,
                "duration_s": sc.duration_s, "frame_rate_hz": sc.frame_rate_hz,
                "wall_s": time.monotonic() - launcher.t0,
                **({"plant_fmu": str(opts.plant_fmu), "fmu_map": str(opts.fmu_map)}
                   if opts.plant_fmu is not None else {})}
    extra = {"endpoint": opts.endpoint, "prefix": opts.prefix, "nodes": codes,
             "secure": str(opts.secure) if opts.secure else None,
             "priority": {"asked": opts.priority if opts.fifo else "normal",
                          "recorder": recorder_priority},
             "node_deaths": launcher.deaths, "completed": completed,
             "external": list(opts.external),
             "interrupted": interrupted}
    if recording.exists():
        facts = write_recorded_outputs(recording, opts, run_meta, extra, left_out)
        received = recorder.received if recorder is not None else 0
        launcher.say(f"outputs in {opts.out} ({messages_said(received, facts)})")
    if interrupted:
        return ExitCode.INTERRUPTED
    if not completed or codes[DRIVER]["returncode"] != 0:
        launcher.say(f"run failed: plant exit code {codes[DRIVER]['returncode']}; "
                     f"see {opts.out / 'logs'}")
        return ExitCode.RUN_FAILED
    if launcher.deaths:
        # the rig ran on without them (a fault it handles), but the run is not clean
        died = ", ".join(d["node"] for d in launcher.deaths)
        print(f"run completed, but nodes died: {died}; see {opts.out / 'logs'}",
              file=sys.stderr, flush=True)
        return ExitCode.NODE_DIED
    return ExitCode.OK

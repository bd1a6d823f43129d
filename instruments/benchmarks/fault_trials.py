"""The faults of ``duallane bench faults`` (:data:`FAULTS`), their plan over a run, the
:class:`Controller` that applies them to a realtime rig's processes and links, and the analysis
of the run's recording (:func:`analyse`); the command is :mod:`instruments.benchmarks.faults`."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Final

from bus.keys import REL
from instruments.benchmarks import (
    wait_for_pids,
)
from instruments.netns import NetnsRig

RIG: Final = "rig"
"""A fault's target meaning every node of the rig at once (a host stall)."""



FIRST_S: Final = 3.0  # first fault: after the virtual sensor settled



SLOT_S: Final = 3.5  # one fault, its recovery and the lane rejoin hold-off (1 s)



RESTART_S: Final = 12.0
"""More slot for a restart: a node process takes seconds to start (imports: about 2.5 s of
CPU for the supervisor), many more on a loaded machine beside a realtime rig."""



TAIL_S: Final = 1.0



LINK_S: Final = 3.0
"""More slot for a link fault: a restored link carries data again only at each TCP
connection's next retransmission, whose back-off after a cut of a second or more is
seconds on a loaded machine (its timeout grows with the jitter it measured)."""



@dataclass(frozen=True, slots=True)
class Fault:
    """A planned fault: ``action`` on ``target`` for ``hold_s``, and what the rig must do."""

    name: str
    action: str  # "hang" | "kill_restart" | "cut" | "loss" (the last two: instruments/netns.py)
    target: str  # node id, or "active_lane" / "standby_lane" (resolved at the fault)
    hold_s: float  # hang length, kill -> restart, or cut/loss -> restore
    expected: str
    percent: float = 0.0  # loss: packets dropped in each direction [%]

    @property
    def on_link(self) -> bool:
        """A fault of the node's network link: the rig runs on hosts in namespaces."""
        return self.action in ("cut", "loss")



FAULTS: Final = {f.name: f for f in (
    Fault("supervisor_hang", "hang", "supervisor", 1.0,
          "plant and lanes raise supervisor_lost (assignment deadline); lanes hold the last "
          "assignment in conservative mode; supervisor_back on SIGCONT; no fallback frame"),
    Fault("supervisor_kill_restart", "kill_restart", "supervisor", 1.0,
          "supervisor_lost at once (token gone); the launcher keeps the rig and records the "
          "death; the restarted supervisor resumes the retained assignment, epoch above it"),
    Fault("active_lane_hang", "hang", "active_lane", 0.5,
          "the plant takes the other lane's command from the next frame (fallback chain); "
          "lane_fault + lane_switched at the command deadline; the lane rejoins as standby "
          "after the hold-off"),
    Fault("standby_lane_hang", "hang", "standby_lane", 0.5,
          "lane_fault (alarm, no switch); no fallback frame; rejoins as standby"),
    Fault("active_lane_kill_restart", "kill_restart", "active_lane", 1.0,
          "lane_fault at once (token gone), switch; the restarted lane rejoins as standby"),
    Fault("virtual_hang", "hang", "virtual_sensor", 1.0,
          "virtual_lost, conservative mode, cross-check only; virtual_restored after it"),
    Fault("virtual_kill_restart", "kill_restart", "virtual_sensor", 1.0,
          "virtual_lost; the restarted virtual sensor re-acquires (virtual_restored)"),
    Fault("active_lane_partition", "cut", "active_lane", 1.0,
          "handled like a crash: the plant takes the other lane's command from the next "
          "frame; lane_fault + lane_switched inside the critical time (100 ms); once the "
          "link is back the lane rejoins as standby after the hold-off"),
    Fault("standby_lane_partition", "cut", "standby_lane", 1.0,
          "lane_fault (alarm, no switch); no fallback frame; rejoins as standby after the "
          "hold-off once the link is back"),
    Fault("standby_lane_loss", "loss", "standby_lane", 3.0,
          "commands late by TCP retransmissions are flagged: lane_late (3 missed frames "
          "within 1 s), lane_fault if one is held past the command deadline; no switch, "
          "no fallback frame",
          percent=5.0),
    Fault("virtual_partition", "cut", "virtual_sensor", 1.0,
          "virtual_lost, conservative mode, cross-check only; virtual_restored after it"),
    Fault("rig_stall", "hang", RIG, 0.3,
          "a host stall (every node stopped at once): rig_overloaded, then rig_timing_ok; "
          "no lane fault, no sensor fault, no switch"),
)}



QUICK: Final = ("supervisor_hang", "supervisor_kill_restart", "active_lane_hang")



LINK_FAULTS: Final = tuple(n for n, f in FAULTS.items() if f.on_link)



RENDEZVOUS_PORT: Final = 7447  # the launcher's, on the plant's host (a namespace of the run)



NODE_OUTPUT: Final = {"supervisor": REL.assignment, "virtual_sensor": REL.virtual,
                      "lane_A": REL.lane_command("A"), "lane_B": REL.lane_command("B")}



OUTPUT_KEYS: Final = frozenset(NODE_OUTPUT.values())



class Controller:
    """Acts the planned faults on the rig's processes at their frames (own zenoh session)."""

    def __init__(self, out: Path, endpoint: str, prefix: str, rate_hz: float,
                 plan: list[tuple[int, Fault]], restart_command: Any,
                 hosts: NetnsRig | None = None, zenoh_config: str | None = None) -> None:
        self.out, self.endpoint, self.prefix, self.rate = out, endpoint, prefix, rate_hz
        self.plan, self.restart_command = plan, restart_command
        self.hosts, self.zenoh_config = hosts, zenoh_config
        self.stop = threading.Event()
        self.k = -1
        self.active = "A"
        self.log: list[dict[str, Any]] = []  # what was done, when (wall clock)
        self.restarted: list[subprocess.Popen[bytes]] = []
        self.stopped: set[int] = set()  # pids under SIGSTOP
        self.faulted: set[str] = set()  # nodes whose link is cut or lossy
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _signal(self, pid: int, sig: signal.Signals) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, sig)
        if sig == signal.SIGSTOP:
            self.stopped.add(pid)
        elif sig == signal.SIGCONT:
            self.stopped.discard(pid)

    def _run(self) -> None:
        from bus.codec import unpack
        from bus.session import open_session

        pids = wait_for_pids(self.out, self.stop)
        if pids is None:
            return
        session = open_session(endpoint=self.endpoint, config_file=self.zenoh_config)

        def on_sensors(sample: Any) -> None:
            with contextlib.suppress(Exception):
                self.k = max(self.k, int(unpack(sample.payload.to_bytes())["k"]))

        def on_assignment(sample: Any) -> None:
            with contextlib.suppress(Exception):
                self.active = str(unpack(sample.payload.to_bytes())["active_lane"])

        subs = [session.declare_subscriber(f"{self.prefix}/plant/sensors/1", on_sensors),
                session.declare_subscriber(f"{self.prefix}/supervisor/assignment",
                                           on_assignment)]
        # (frame, step, fault, node): the second step of each fault at its end
        todo: list[tuple[int, int, Fault, str]] = [(k, 0, f, "") for k, f in self.plan]
        try:
            while todo and not self.stop.wait(0.002):
                todo.sort(key=lambda x: x[0])
                k_at, step, fault, node = todo[0]
                if self.k < k_at:
                    continue
                todo.pop(0)
                t_act = time.time()  # before the signal: this process is busy recording
                t_done = None  # link faults: when their nft call returned
                if step == 0:
                    node = self._resolve(fault.target)
                    what = {"hang": "stop", "kill_restart": "kill"}.get(fault.action,
                                                                        fault.action)
                    if fault.on_link and self.hosts is not None:
                        self.faulted.add(node)
                        if fault.action == "cut":
                            self.hosts.cut(node)
                        else:
                            self.hosts.loss(node, fault.percent)
                        t_done = time.time()  # the rule is in, from some time before
                    else:
                        sig = signal.SIGSTOP if fault.action == "hang" else signal.SIGKILL
                        for pid in self._pids_of(node, pids):
                            self._signal(pid, sig)
                    # the hold counts from the fault being in (an nft call takes its time);
                    # a stopped rig has no frames to count: its end is due in wall time
                    todo.append((-1 if node == RIG else self.k + round(fault.hold_s * self.rate),
                                 1, fault, node))
                    if node == RIG:
                        self.stop.wait(fault.hold_s)
                elif fault.on_link and self.hosts is not None:
                    self.hosts.restore(node)
                    self.faulted.discard(node)
                    t_done = time.time()
                    what = "restore"
                elif fault.action == "hang":
                    for pid in self._pids_of(node, pids):
                        self._signal(pid, signal.SIGCONT)
                    what = "cont"
                else:
                    # The child execs at once (no preexec hook: subprocess uses vfork), so the
                    # open session is not carried into it.
                    log = (self.out / "logs" / f"{node}.restart.log").open("wb")
                    proc = subprocess.Popen(self.restart_command(node), stdin=subprocess.DEVNULL,
                                            stdout=log, stderr=subprocess.STDOUT,
                                            start_new_session=True,
                                            env=dict(os.environ, PYTHONUNBUFFERED="1"))
                    log.close()
                    self.restarted.append(proc)
                    pids[node] = proc.pid
                    what = "restart"
                self.log.append({"fault": fault.name, "node": node, "what": what,
                                 "wall": t_act, "seen_k": self.k,
                                 **({"done_wall": t_done} if t_done is not None else {})})
        finally:
            for s in subs:
                s.undeclare()
            session.close()
            for pid in list(self.stopped):  # never leave a process stopped
                self._signal(pid, signal.SIGCONT)
            for node in list(self.faulted):  # nor a link cut
                if self.hosts is not None:
                    self.hosts.restore(node)

    @staticmethod
    def _pids_of(node: str, pids: dict[str, int]) -> list[int]:
        """The node's process; for :data:`RIG` every node's (not the launcher: this one)."""
        return [p for n, p in pids.items() if n != "launcher"] if node == RIG else [pids[node]]

    def _resolve(self, target: str) -> str:
        if target == "active_lane":
            return f"lane_{self.active}"
        if target == "standby_lane":
            return f"lane_{'B' if self.active == 'A' else 'A'}"
        return target

    def cleanup(self, grace_s: float = 10.0) -> None:
        """Wait for the restarted nodes (they stop when the plant's token goes), then kill."""
        for proc in self.restarted:
            try:
                proc.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()



def slot_s(fault: Fault) -> float:
    """Run time given to one fault: its hold, its recovery, a restart's start-up."""
    return (SLOT_S + fault.hold_s + (RESTART_S if fault.action == "kill_restart" else 0.0)
            + (LINK_S if fault.on_link else 0.0))



def plan_faults(names: list[str], rate_hz: float,
                hold_s: float | None = None) -> tuple[list[tuple[int, Fault]], float]:
    """(frame, fault) of each fault, one slot each, and the run's duration [s];
    ``hold_s`` replaces every fault's hang or kill-to-restart time."""
    plan, t = [], FIRST_S
    for n in names:
        f = FAULTS[n] if hold_s is None else replace(FAULTS[n], hold_s=hold_s)
        plan.append((round(t * rate_hz), f))
        t += slot_s(f)
    return plan, t + TAIL_S



def _frame_of(wall: dict[int, float], t: float) -> int | None:
    before = [k for k, w in wall.items() if w <= t]
    return max(before) if before else None



def analyse(out: Path, prefix: str, rate_hz: float, log: list[dict[str, Any]],
            plan: list[tuple[int, Fault]]) -> list[dict[str, Any]]:
    """One row per fault from the recording and the controller's log (module docstring)."""
    from deploy.stream.mcap import decoded_stream, read_recording

    wall: dict[int, float] = {}
    arrived: dict[str, dict[int, float]] = {}  # node output key -> frame -> arrival [s]
    acts: dict[int, Any] = {}
    frames: dict[str, set[int]] = {}
    events: list[Any] = []
    epochs: list[tuple[int, int]] = []  # (frame, epoch) of each assignment
    active: list[tuple[int, str]] = []  # (frame, active lane) of each assignment
    for key, msg, rec in decoded_stream(read_recording(out / "recording.mcap"), prefix, {}):
        if key in OUTPUT_KEYS:
            arrived.setdefault(key, {}).setdefault(msg.k, rec.log_time_ns * 1e-9)
        if key == REL.sensors(1):
            wall[msg.k] = msg.t_wall
        elif key == REL.actuator:
            acts[msg.k] = msg
        elif key == REL.event:
            events.append(msg)
            continue
        if key == REL.assignment:
            epochs.append((msg.k, msg.epoch))
            active.append((msg.k, msg.active_lane))
        frames.setdefault(key, set()).add(msg.k)
    ms = 1e3 / rate_hz

    def late(key: str, frames: range) -> int:
        """Outputs of ``frames`` on ``key`` that reached the recorder (the plant's host) more
        than a frame period after their frame's sensors were sampled."""
        got = arrived.get(key, {})
        return sum(1 for k in frames if k in got and k in wall and got[k] - wall[k] > 1.0 / rate_hz)

    # before the first fault: what the rig does anyway (a loaded machine misses frames)
    quiet = range(round(rate_hz), plan[0][0]) if plan else range(0)
    rows: list[dict[str, Any]] = [{
        "fault": "none (before the first fault)", "expected": "no fallback frame",
        "frames": len(quiet),
        "fallback_frames": sum(1 for k in quiet if k in acts and acts[k].source != "assigned"),
        "late_lane_commands": sum(late(NODE_OUTPUT[n], quiet) for n in ("lane_A", "lane_B")),
        "plant_frames_lost": sum(1 for k in quiet if k not in acts)}]
    for k_plan, fault in plan:
        acts_of = [e for e in log if e["fault"] == fault.name]
        start = next((e for e in acts_of if e["what"] in ("stop", "kill", "cut", "loss")), None)
        end = next((e for e in acts_of if e["what"] in ("cont", "restart", "restore")), None)
        row: dict[str, Any] = {"fault": fault.name, "expected": fault.expected,
                               "hold_s": fault.hold_s}
        if start is None:
            rows.append({**row, "why": "not acted (the rig did not reach its frame)"})
            continue
        node = start["node"]
        k0 = _frame_of(wall, start["wall"])
        key = NODE_OUTPUT.get(start["node"])
        if start["what"] == "cut" and k0 is not None and key and end is not None:
            # The nft call takes tens of ms on a loaded machine, and the cut is in somewhere
            # within it: its frame is that of the node's last output to reach the plant's
            # host before the restore, between the frames of the call's start and end.
            got = [k for k, t in arrived.get(key, {}).items() if t < end["wall"]]
            k_done = _frame_of(wall, start["done_wall"]) or k0
            k0 = min(max(max(got, default=k0), k0), k_done)
        k1 = _frame_of(wall, end["wall"]) if end else None
        slot_end = k_plan + round(slot_s(fault) * rate_hz)
        row.update(node=node, fault_frame=k0, end_frame=k1)
        if k0 is None:
            rows.append({**row, "why": "no frame before the fault"})
            continue
        in_slot = [e for e in events if k0 <= e.k < slot_end]
        # lanes latched faulty when the fault came (a loaded machine's stall can do that):
        # that fault then meets a rig that has no healthy lane to switch to
        faulty: dict[str, bool] = {}
        for e in events:
            if e.k < k0 and e.kind in ("lane_fault", "lane_rejoined"):
                faulty[e.detail.get("lane")] = e.kind == "lane_fault"
        row["lanes_faulty_before"] = sorted(lane for lane, f in faulty.items() if f)
        # recovery is counted from the fault's end (a lossy lane can rejoin between misses)
        after_end = [e for e in in_slot if k1 is not None and e.k >= k1]

        def first(kind: str, _in: list[Any] = in_slot, **match: Any) -> Any:
            return next((e for e in _in if e.kind == kind and all(
                e.detail.get(a) == b for a, b in match.items())), None)

        lane = node[-1] if node.startswith("lane_") else None
        if node == "supervisor":
            det = [e for e in in_slot if e.kind == "supervisor_lost"]
            back = next((e for e in in_slot if e.kind == "supervisor_back" and e.src == "plant"),
                        None)
            row["lost_by"] = sorted({e.src for e in det})
            det_e = next((e for e in det if e.src == "plant"), None)
            before = [ep for k, ep in epochs if k < k0]
            after = [ep for k, ep in epochs if k1 is not None and k >= k1]
            row.update(epoch_before=max(before) if before else None,
                       epoch_after=min(after) if after else None)
        elif node == RIG:
            det_e = first("rig_overloaded")
            back = first("rig_timing_ok", after_end)
            row["lane_faults"] = sum(1 for e in in_slot if e.kind == "lane_fault")
            row["sensor_faults"] = sum(1 for e in in_slot if e.kind == "fault_isolated")
            row["switches"] = sum(1 for e in in_slot if e.kind == "lane_switched")
        elif node == "virtual_sensor":
            det_e = first("virtual_lost")
            back = first("virtual_restored", after_end)
        else:
            det_e = first("lane_fault", lane=lane)
            late_e = first("lane_late", lane=lane)
            row["late_flagged_ms"] = None if late_e is None else (late_e.k - k0) * ms
            if fault.action == "loss" and late_e is not None and (
                    det_e is None or late_e.k < det_e.k):
                det_e = late_e  # a lossy lane is flagged before (or without) a lane fault
            back = first("lane_rejoined", after_end, lane=lane)
            assigned = [a for k, a in active if k < k0]
            was_active = bool(assigned) and assigned[-1] == lane
            if was_active:
                sw = first("lane_switched", frm=lane)
                row["switched_ms"] = None if sw is None else (sw.k - k0) * ms
                other = next((k for k in range(k0 + 1, slot_end) if k in acts
                              and acts[k].lane not in ("", lane)), None)
                row["other_lane_applied_ms"] = None if other is None else (other - k0) * ms
            if back is not None:
                row["rejoined_role"] = back.detail.get("role")
            row["lane_faults"] = sum(1 for e in in_slot if e.kind == "lane_fault"
                                     and e.detail.get("lane") == lane)
        row["detected_ms"] = None if det_e is None else (det_e.k - k0) * ms
        row["recovered_ms"] = (None if back is None or k1 is None else (back.k - k1) * ms)
        row["fallback_frames"] = sum(1 for k in range(k0, slot_end)
                                     if k in acts and acts[k].source != "assigned")
        row["shed_frames"] = sum(1 for k in range(k0, slot_end)
                                 if k in acts and acts[k].source == "shed")
        key = NODE_OUTPUT.get(node)
        if key is not None:
            got = frames.get(key, set())
            row["frames_without_output"] = sum(1 for k in range(k0, slot_end) if k not in got)
            row["late_outputs"] = late(key, range(k0, slot_end))
        row["plant_frames_lost"] = sum(1 for k in range(k0, slot_end) if k not in acts)
        row["events"] = sorted({f"{e.src}:{e.kind}" for e in in_slot
                                if e.kind != "node_report"})
        rows.append(row)
    return rows

"""``duallane bench faults [--faults a,b,...]``: node faults on a realtime rig, and what it did.

One realtime five-process run (``duallane run`` through the launcher). A controller thread
watches the rig's frames on its own zenoh session and, at planned frames, acts on the node
processes: ``hang`` (SIGSTOP, then SIGCONT after the hang; of every node at once for
``rig_stall``, a host stall, whose row counts the lane and sensor faults and switches
of its slot), ``kill`` (SIGKILL) and
``restart`` (``duallane node NAME`` started into the running rig, the command the launcher
gives that node), or on their links: ``cut`` (nft drop-all on the node's host, then
restored) and ``loss`` (nft random loss in both directions). With a link fault in the run
the whole rig runs on four hosts, network namespaces made for it and removed after it
(:mod:`instruments.netns`: plant and supervisor on one, each lane and the virtual sensor on its
own; the ``peers`` zenoh profile, the launcher listening on the plant host's address), and
this process on the plant's host; without root the link faults are left out of the default
list, and named ones refused. The faults run one after the other, one slot of
:data:`SLOT_S` each, from :data:`FIRST_S` on (after the virtual sensor's settling). Each
becomes a row of the table in docs/reliability.md: fault, expected behaviour, measured from
the run's recording:

- *detected*: the fault's frame (the last sensors sampled before the action; after a link
  fault's rule is in) to the first event that names it (``supervisor_lost`` from the plant,
  ``lane_fault``, ``virtual_lost``; for loss also ``lane_late``, whose own time is given for
  every lane fault);
- *switched*: to the ``lane_switched`` decision, and to the first frame the plant applied the
  other lane's command (``plant/actuator``), active lane faults only;
- *fallback frames*: frames of the slot in which the plant did not apply the assigned lane's
  command (it used the other lane's, held or shed);
- *lost*: frames of the slot without the node's output (assignment, command, estimate),
  its outputs that reached the recorder (on the plant's host) more than a frame period after
  their frame's sensors were sampled (*late*), and plant frames missing from the recording;
- *recovered*: the hang's end, the restart or the link's restore to ``supervisor_back``,
  ``lane_rejoined`` or ``virtual_restored`` (a restart's includes the new process's
  start-up; a restored link's, TCP's retransmission back-off).

The node processes' scheduling follows ``--priority`` as in ``duallane run``, a restarted
node's too. Results carry the machine's load: on a shared machine the
detection times are pessimistic, frames are what the rig did.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
from typing import Any

from bus.errors import UserError
from bus.session import free_port
from deploy.exitcodes import ExitCode
from deploy.priority import add_priority_argument
from instruments.benchmarks import (
    full_rig,
    machine,
    rig_scenario,
    workdir,
    write_json,
)
from instruments.benchmarks.fault_trials import (
    FAULTS,
    LINK_FAULTS,
    QUICK,
    RENDEZVOUS_PORT,
    Controller,
    analyse,
    plan_faults,
)
from instruments.netns import Layout, NetnsRig, unavailable


def run(names: list[str], rate_hz: float, keep: str | None,
        priority: str = "fifo", hold_s: float | None = None) -> dict[str, Any]:
    """The run and its rows. With a link fault among ``names`` the whole rig runs on hosts
    in network namespaces (:mod:`instruments.netns`, the default layout, peers profile), and this
    process on the plant's host: call it in a process that has opened no zenoh session yet
    (the CLI), so that zenoh's threads start there too."""
    from deploy.rig.launcher import node_command
    from deploy.rig.options import RunOptions
    from deploy.rig.run import distributed_options, run

    plan, duration = plan_faults(names, rate_hz, hold_s)
    on_hosts = any(FAULTS[n].on_link for n in names)
    with workdir(keep) as folder, contextlib.ExitStack() as stack:
        scenario = rig_scenario(folder, "bench_faults", duration_s=duration, rate_hz=rate_hz,
                                load_step=False)
        out, prefix = folder / "faults", f"bench/faults{free_port()}"
        hosts: NetnsRig | None = None
        rig_kw: dict[str, Any] = {}
        if on_hosts:
            hosts = stack.enter_context(NetnsRig(Layout(name=f"bf{os.getpid() % 10**6}")))
            stack.enter_context(hosts.entered("plant"))
            endpoint = f"tcp/{hosts.address('plant')}:{RENDEZVOUS_PORT}"
            rig_kw = {"zenoh_config": "peers", "node_prefix": hosts.node_prefixes()}
        else:
            endpoint = f"tcp/127.0.0.1:{free_port()}"
        opts = RunOptions(mode="realtime", out=out, nodes=full_rig(), prefix=prefix,
                          endpoint=endpoint, priority=priority, collect=False, **rig_kw)

        def restart_command(node: str) -> list[str]:
            cmd = node_command(node, distributed_options(scenario, opts, out), full_rig())
            i = cmd.index("--report")
            cmd[i + 1] = str(out / "restarts" / f"{node}.json")
            return cmd

        ctl = Controller(out, endpoint, prefix, rate_hz, plan, restart_command, hosts,
                         rig_kw.get("zenoh_config"))
        ctl.thread.start()
        try:
            rc = run(scenario, opts).exit_code
        finally:
            ctl.stop.set()
            ctl.thread.join(timeout=10)
            ctl.cleanup()
        summary = json.loads((out / "summary.json").read_text()) if (
            out / "summary.json").exists() else {}
        dist = summary.get("distributed", {})
        rows = analyse(out, prefix, rate_hz, ctl.log, plan) if (
            out / "recording.mcap").exists() else []
        restarts = {}
        for p in sorted((out / "restarts").glob("*.json")) if (out / "restarts").is_dir() else ():
            with contextlib.suppress(ValueError, OSError):
                r = json.loads(p.read_text())
                restarts[p.stem] = {k: r.get(k) for k in (
                    "first_frame", "last_frame", "frames_stepped", "stopped_by",
                    "resumed_epoch", "step_errors")}
    return {"benchmark": "faults", "rate_hz": rate_hz, "priority": priority,
            "machine": machine(), "exit_code": rc, "faults": names, "actions": ctl.log,
            "hosts": None if hosts is None else {
                h: hosts.address(h) for h in hosts.layout.host_names},
            "rows": rows, "restarted_nodes": restarts,
            "node_deaths": dist.get("node_deaths"), "completed": dist.get("completed"),
            "late_frames": dist.get("late_frames"), "frames": dist.get("frames"),
            "lost_messages": dist.get("lost_messages"),
            "fallback_frames": dist.get("fallback_frames")}


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--faults", default=None,
                        help=f"comma-separated, in order (default all: {', '.join(FAULTS)}; "
                        f"--quick: {', '.join(QUICK)})")
    parser.add_argument("--rate", type=float, default=100.0, help="frame rate [Hz]")
    parser.add_argument("--hold", type=float, default=None, metavar="S",
                        help="every fault's hang (or kill-to-restart) time, 0.1..30 s "
                        "(default: each fault's own, 0.5-1 s)")
    parser.add_argument("--keep", default=None, help="keep the run in this folder")
    add_priority_argument(parser)


def _ms(x: float | None) -> str:
    return "-" if x is None else f"{x:.0f} ms"


def table_rows(res: dict[str, Any]) -> list[str]:
    """The markdown table of docs/reliability.md, one row per fault."""
    out = ["| fault | expected | detected | switch (plant / decision) | fallback frames | "
           "lost | recovered |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for r in res["rows"]:
        if "frames" in r:  # the baseline
            out.append(f"| {r['fault']}, {r['frames']} frames | {r['expected']} | - | - | "
                       f"{r['fallback_frames']} | {r['late_lane_commands']} lane commands "
                       f"late, plant {r['plant_frames_lost']} | - |")
            continue
        if "why" in r:
            out.append(f"| {r['fault']} | {r['expected']} | {r['why']} | | | | |")
            continue
        switch = "-"
        if "other_lane_applied_ms" in r:
            switch = f"{_ms(r['other_lane_applied_ms'])} / {_ms(r.get('switched_ms'))}"
        lost = f"{r.get('frames_without_output', '-')} frames of {r['node']}"
        if r.get("late_outputs"):
            lost += f" ({r['late_outputs']} late)"
        lost += f", plant {r['plant_frames_lost']}"
        detected = _ms(r.get("detected_ms"))
        late_ms, det_ms = r.get("late_flagged_ms"), r.get("detected_ms")
        if late_ms is not None and det_ms is not None and late_ms < det_ms:
            detected += f" (lane_late {_ms(late_ms)})"  # the alarm before the fault
        rec = _ms(r.get("recovered_ms"))
        if r.get("rejoined_role"):
            rec += f" ({r['rejoined_role']})"
        if r.get("epoch_after") is not None and r["fault"].endswith("_restart"):
            rec += f", epoch {r['epoch_before']} -> {r['epoch_after']}"
        held = f"{r['fallback_frames']}" + (f" ({r['shed_frames']} shed)" if r["shed_frames"]
                                            else "")
        out.append(f"| {r['fault']} ({r['hold_s']:g} s) | {r['expected']} | "
                   f"{detected} | {switch} | {held} | {lost} | {rec} |")
    return out


def main(args: argparse.Namespace) -> int:
    names = (args.faults.split(",") if args.faults else list(QUICK if args.quick else FAULTS))
    names = [n.strip() for n in names if n.strip()]
    unknown = [n for n in names if n not in FAULTS]
    if unknown or not names:
        raise UserError(f"--faults: unknown {', '.join(unknown) or '(none given)'}; "
                        f"known: {', '.join(FAULTS)}")
    if not 10.0 <= args.rate <= 1000.0:
        raise UserError(f"--rate: expected 10..1000 Hz, got {args.rate}")
    if args.hold is not None and not 0.1 <= args.hold <= 30.0:
        raise UserError(f"--hold: expected 0.1..30 s, got {args.hold}")
    why = unavailable() if any(FAULTS[n].on_link for n in names) else None
    if why and args.faults:
        raise UserError(f"--faults {', '.join(n for n in names if FAULTS[n].on_link)}: "
                        f"link faults run the rig in network namespaces: {why}")
    if why:
        print(f"bench faults: without {', '.join(LINK_FAULTS)} ({why})")
        names = [n for n in names if not FAULTS[n].on_link]
    res = run(names, args.rate, args.keep, args.priority, args.hold)
    print(f"bench faults: {args.rate:g} Hz, realtime, machine {res['machine']}; "
          f"{res['frames']} frames, {res['late_frames']} late, exit code {res['exit_code']}")
    print("\n".join(table_rows(res)))
    for d in res["node_deaths"] or ():
        print(f"  launcher: node {d['node']} died at {d['at_s']} s (exit code "
              f"{d['returncode']}); the rig ran on")
    for node, r in res["restarted_nodes"].items():
        print(f"  restarted {node}: frames {r['first_frame']}..{r['last_frame']}, "
              f"resumed epoch {r['resumed_epoch']}, stopped by {r['stopped_by']}")
    write_json(res, args.out)
    # the nodes it kills on purpose are deaths of the run (ExitCode.NODE_DIED)
    return 0 if res["exit_code"] in (ExitCode.OK, ExitCode.NODE_DIED) else 1

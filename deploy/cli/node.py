"""``duallane node NAME --scenario FILE``: run one node of the rig in this process.

::

    duallane node NAME --scenario FILE [--mode lockstep|realtime] [--prefix P]
                  [--endpoint E] [--zenoh-config FILE] [--listen] [--nodes a,b,...]
                  [--wait-for NAME ...] [--duration S] [--report FILE]

The node runs until the scenario's last frame, SIGINT/SIGTERM, or (not the plant) the
plant's liveliness token going away; then it exits 0, writes its report as JSON to
``--report FILE`` (``-``: stdout) and prints a one-line summary. Exit 1 when the node could
not do its job (no plant seen, or a step raised); 2 for bad input (name, file, config) with
one line on stderr.

``--nodes`` names the nodes of the run (default: the full rig, :data:`bus.signals.NODES`);
the plant waits for their tokens before frame 0 and lockstep waits only for them.
``--zenoh-config`` takes a zenoh JSON5 file or a shipped profile name (``peers``,
``router-per-host``, ``secure``; see ``deploy/zenoh/``); ``--endpoint`` then overrides
its connect (or, with ``--listen``, listen) endpoints.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path
from typing import Any

from bus.errors import UserError, did_you_mean
from bus.keys import DEFAULT_PREFIX, Keys, check_prefix
from bus.rig import DISTRIBUTED_MODES, RESUMER
from bus.runner import NodeBinding, RunnerConfig, run_node
from bus.session import DEFAULT_ENDPOINT, file_config, open_session
from bus.signals import NODES
from deploy.exitcodes import ExitCode
from deploy.priority import use_fifo
from deploy.progress import progress_writer
from deploy.rig.build import add_fmu_arguments, fmu_from_args, make_node, parse_nodes
from deploy.rig.inprocess import fixed_assignment
from deploy.stopping import on_stop_signals


def build_binding(name: str, scenario: Any, plant_fmu: Any = None) -> NodeBinding:
    """The node object for ``name`` built from a loaded scenario, with its inputs class
    (``plant_fmu``: a :class:`plant.fmu.FmuPlant` as the plant's engine)."""
    if name not in NODES:
        raise UserError(f"unknown node {name!r}{did_you_mean(name, NODES)} (expected one of "
                        f"{', '.join(NODES)})")
    try:
        return make_node(name, scenario, clock=time.time, plant_fmu=plant_fmu)
    except ModuleNotFoundError as exc:
        raise UserError(f"node {name}: its package is not installed ({exc.name})") from None


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("name", metavar="NAME", help=f"node id: {', '.join(NODES)}")
    parser.add_argument("--scenario", required=True, help="scenario file or name")
    parser.add_argument("--mode", default="lockstep", help="lockstep (default) or realtime")
    parser.add_argument("--prefix", default=DEFAULT_PREFIX, help="key prefix of the rig")
    parser.add_argument(
        "--endpoint", default=None, help=f"zenoh endpoint (default {DEFAULT_ENDPOINT})"
    )
    parser.add_argument("--zenoh-config", default=None, help="zenoh JSON5 file or profile")
    parser.add_argument("--listen", action="store_true", help="listen on the endpoint")
    parser.add_argument(
        "--nodes", default=None,
        help="comma-separated node ids of the run (default: the full rig, all five)"
    )
    parser.add_argument(
        "--wait-for",
        action="append",
        default=[],
        help="plant only: another liveliness name (alive/NAME) to wait for before frame 0",
    )
    parser.add_argument("--duration", type=float, default=None, help="override duration_s")
    parser.add_argument("--timeout", type=float, default=None, help="lockstep wait per frame [s]")
    parser.add_argument("--startup-timeout", type=float, default=None, help="wait for peers [s]")
    parser.add_argument("--report", default=None, metavar="FILE",
                        help="write the full JSON report to FILE ('-': to stdout); without "
                             "it, only a one-line summary is printed")
    parser.add_argument("--progress", default=None, metavar="FILE",
                        help="plant only: keep FILE up to date, about once a second, with "
                             "'FRAMES_DONE LATE_FRAMES' (the launcher's progress line)")
    parser.add_argument(
        "--rt-priority", type=int, default=None, metavar="N",
        help="run under SCHED_FIFO at priority N (1-99; Linux, needs CAP_SYS_NICE); "
        "refused -> normal priority, said on stderr and in the report",
    )
    add_fmu_arguments(parser)  # the plant only


def summary_line(data: dict[str, Any]) -> str:
    """One line of a node's report: frames, how it stopped, errors, rejects, late frames."""
    parts = [f"{data.get('frames_stepped', 0)} of {data.get('frames_total', 0)} frames "
             f"stepped, stopped by {data.get('stopped_by') or '-'}",
             f"{data.get('step_errors', 0)} step errors",
             f"{(data.get('rejects') or {}).get('total', 0)} messages rejected"]
    if data.get("late_frames"):
        parts.append(f"{data['late_frames']} late frames")
    if data.get("skipped"):
        parts.append(f"{data['skipped']} frames skipped")
    return f"duallane node {data.get('node', '?')}: " + ", ".join(parts)


def _parse_nodes(text: str | None, name: str) -> tuple[str, ...]:
    """The run's nodes from ``--nodes`` (default the full rig), this node among them."""
    try:
        nodes = NODES if text is None else parse_nodes(text, rig=False)
    except UserError as exc:
        raise UserError(f"--nodes: {exc}") from None
    return tuple(n for n in NODES if n in nodes or n == name)


def main(args: argparse.Namespace) -> int:
    name = args.name
    if name not in NODES:
        raise UserError(f"unknown node {name!r}{did_you_mean(name, NODES)} (expected one of "
                        f"{', '.join(NODES)})")
    if args.mode not in DISTRIBUTED_MODES:
        raise UserError(f"--mode {args.mode!r}: expected lockstep or realtime")
    prefix = check_prefix(args.prefix)
    nodes = _parse_nodes(args.nodes, name)
    if args.rt_priority is not None and not 1 <= args.rt_priority <= 99:
        raise UserError(f"--rt-priority: expected 1..99, got {args.rt_priority}")
    # Before the node's imports and set-up, which take seconds of CPU: a node restarted
    # beside a realtime rig under SCHED_FIFO would otherwise start on what the rig leaves;
    # and before the session opens, so zenoh's threads inherit it (deploy/priority.py).
    if args.zenoh_config is not None:  # a bad file or certificate fails now, not after set-up
        file_config(args.zenoh_config, args.endpoint, args.listen)
    priority = "normal" if args.rt_priority is None else use_fifo(args.rt_priority)
    if args.rt_priority is not None and not priority.startswith("SCHED_FIFO"):
        print(f"duallane node {name}: {priority}", file=sys.stderr)
    from plant.scenario import load_scenario

    try:
        scenario = load_scenario(args.scenario)
    except OSError as exc:  # a directory, no permission, ...
        raise UserError(f"scenario {args.scenario!r}: cannot read it ({exc.strerror})") from None
    if args.duration is not None:
        scenario = scenario.with_duration(args.duration)
    overrides: dict[str, float] = {}
    for opt, field_name in (
        ("timeout", "lockstep_timeout_s"),
        ("startup_timeout", "startup_timeout_s"),
    ):
        value = getattr(args, opt)
        if value is not None:
            if not (value >= 0.0 and value < float("inf")):
                raise UserError(f"--{opt.replace('_', '-')}: expected seconds >= 0, got {value}")
            overrides[field_name] = value
    config = RunnerConfig(**overrides)  # type: ignore[arg-type]
    if name != "plant" and (args.plant_fmu or args.fmu_map):
        raise UserError(f"--plant-fmu, --fmu-map: for the plant only, not {name}")
    binding = build_binding(name, scenario, fmu_from_args(args))
    # without a supervisor the nodes act on the in-process rig's fixed assignment
    default_assignment = fixed_assignment() if RESUMER not in nodes else None
    to_stdout = args.report == "-"
    report_path = Path(args.report) if args.report and not to_stdout else None
    if report_path is not None:  # fail before the run, not after it
        try:
            report_path.parent.mkdir(parents=True, exist_ok=True)
            report_path.touch()
        except OSError as exc:
            raise UserError(f"--report {args.report!r}: cannot write it ({exc.strerror})") from None

    stop = threading.Event()
    with on_stop_signals(lambda *_: stop.set()):
        session = open_session(
            profile="local",
            endpoint=args.endpoint,
            listen=args.listen,
            config_file=args.zenoh_config,
        )
        try:
            report = run_node(
                name,
                scenario_path=scenario.path or None,
                mode=args.mode,
                session=session,
                keys=Keys(prefix),
                stop=stop,
                binding=binding,
                nodes=nodes,
                frames=scenario.frames,
                frame_rate_hz=scenario.frame_rate_hz,
                config=config,
                wait_for=tuple(args.wait_for),
                default_assignment=default_assignment,
                on_progress=progress_writer(Path(args.progress)) if args.progress else None,
            )
        finally:
            session.close()
    data = report.as_dict()
    text = json.dumps(data, indent=2, sort_keys=True)
    where = ""
    if report_path is not None:
        try:
            report_path.write_text(text + "\n")
            where = f"; report in {report_path}"
        except OSError as exc:  # keep the report: print it instead
            print(
                f"duallane node {name}: --report: {exc.strerror}; report on stdout", file=sys.stderr
            )
            to_stdout = True
    if to_stdout:
        print(text)
    else:
        print(summary_line(data) + where)
    if report.stopped_by == "no_plant":
        print(f"duallane node {name}: no plant seen on {prefix}", file=sys.stderr)
        return ExitCode.UNREACHABLE
    if report.step_errors:
        print(
            f"duallane node {name}: {report.step_errors} step errors; first: {report.first_error}",
            file=sys.stderr,
        )
        return ExitCode.RUN_FAILED
    return ExitCode.OK

"""``duallane inject fault|load``: send a request to a running rig and print the plant's answer.

::

    duallane inject fault --signal p3 --channel 1 --type bias --value-pct -10
    duallane inject fault --param comp_eff --type step --factor 0.97
    duallane inject load --frac 0.1 --ramp-s 5

The request is checked here first (the scenario file's fault schema, ``plant.faults``), then
published on ``inject/fault`` or ``inject/load``; the plant answers on ``supervisor/event``
(``fault_injected`` / ``load_change`` when accepted, ``request_rejected`` otherwise). Exit code
(:class:`deploy.exitcodes.ExitCode`): 0 accepted, 4 rejected, 3 no rig or no answer, 2 bad
arguments.
"""

from __future__ import annotations

import argparse
import json
import queue
import time
from typing import Any

from bus.codec import ENCODING, Rejected, encode
from bus.errors import ConfigError, UserError
from bus.keys import Keys
from bus.messages import Event, FaultRequest, LoadRequest
from bus.signals import HEALTH_PARAMS, SIGNALS
from deploy.exitcodes import ExitCode, RigUnreachable
from deploy.recording import decode_bus
from deploy.tools.common import add_bus_options, open_tool_session, wait_for_rig

SRC = "inject"
ACCEPTED = {"fault": ("fault_injected",), "load": ("load_change",)}
REJECTED = "request_rejected"


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="what", metavar="fault|load", required=True)
    f = sub.add_parser("fault", help="inject a sensor or component fault now")
    which = f.add_mutually_exclusive_group(required=True)
    which.add_argument("--signal", choices=SIGNALS, help="sensor fault on this signal")
    which.add_argument("--param", choices=HEALTH_PARAMS, help="component fault on this health "
                       "parameter")
    f.add_argument("--channel", choices=("1", "2", "both"), default="both",
                   help="sensor channel (default both)")
    f.add_argument("--type", dest="kind", required=True,
                   help="sensor: bias, drift, stuck, scale, noise, out_of_range; "
                   "component: step, deterioration")
    for name, what in (("value", "size in signal units (or the new health multiplier)"),
                       ("value-pct", "size in %% of the full-load value"),
                       ("factor", "component step: multiply the health parameter by this"),
                       ("rate-per-h", "component deterioration rate per hour"),
                       ("rate-per-s", "component deterioration rate per second"),
                       ("start-s", "simulated start time [s] (default: now)"),
                       ("end-s", "simulated end time [s] (default: never)")):
        f.add_argument(f"--{name}", type=float, default=None, help=what)
    ld = sub.add_parser("load", help="change the load (fraction of rated power)")
    ld.add_argument("--frac", type=float, required=True, help="target load, 0..1 of rated")
    ld.add_argument("--ramp-s", type=float, default=0.0, help="ramp time [s] (default: a step)")
    for p in (f, ld):
        p.add_argument("--timeout-s", type=float, default=5.0,
                       help="how long to wait for the rig and its answer (default 5)")
        add_bus_options(p)


def fault_spec(args: argparse.Namespace) -> dict[str, Any]:
    """The fault table of the request, in the scenario file's schema; checked locally."""
    from plant.faults import parse_fault

    spec: dict[str, Any] = {"kind": args.kind}
    if args.signal is not None:
        spec.update(type="sensor", signal=args.signal, channel=args.channel)
        fields = ("value", "value_pct", "start_s", "end_s")
    else:
        spec.update(type="component", param=args.param)
        fields = ("value", "factor", "rate_per_h", "rate_per_s", "start_s", "end_s")
    for name in ("value", "value_pct", "factor", "rate_per_h", "rate_per_s"):
        if getattr(args, name) is not None and name not in fields:
            raise UserError(f"--{name.replace('_', '-')} does not apply to a "
                            f"{spec['type']} fault")
    spec.update({n: getattr(args, n) for n in fields if getattr(args, n) is not None})
    # the plant fills in start_s (now) when absent; check the rest as the plant will
    parse_fault({"start_s": 0.0, **spec}, "inject fault", "fault")
    return spec


def build_request(args: argparse.Namespace) -> FaultRequest | LoadRequest:
    now = time.time()
    if args.what == "fault":
        return FaultRequest(k=0, t=0.0, src=SRC, t_wall=now, fault=fault_spec(args))
    if not 0.0 <= args.frac <= 1.5:
        raise UserError(f"--frac: expected a fraction of rated power in [0, 1.5], got {args.frac}")
    if not args.ramp_s >= 0.0:
        raise UserError(f"--ramp-s: expected >= 0 s, got {args.ramp_s}")
    return LoadRequest(k=0, t=0.0, src=SRC, t_wall=now, load_frac=args.frac, ramp_s=args.ramp_s)


def is_answer(what: str, ev: Event, request: FaultRequest | LoadRequest) -> bool:
    """Whether a plant event answers ``request`` (same kind of request, same target)."""
    if ev.src != "plant":
        return False
    if ev.kind == REJECTED:
        return ev.detail.get("request", {}).get("type") == what
    if ev.kind not in ACCEPTED[what]:
        return False
    if isinstance(request, LoadRequest):
        return bool(ev.detail.get("requested"))
    fault = ev.detail.get("fault", {})
    target = ("signal", "param", "kind", "channel")
    return all(fault.get(n) == request.fault.get(n) for n in target if n in request.fault)


def main(args: argparse.Namespace) -> int:
    if not args.timeout_s > 0:
        raise UserError(f"--timeout-s: expected a positive number, got {args.timeout_s}")
    try:
        request = build_request(args)
    except ConfigError as exc:
        raise UserError(str(exc)) from None
    keys = Keys(args.prefix)
    key = keys.inject_fault if args.what == "fault" else keys.inject_load
    events: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    session = open_tool_session(args)
    try:
        wait_for_rig(session, keys, args.timeout_s)
        sub = session.declare_subscriber(keys.event, lambda s: events.put(s.payload.to_bytes()))
        try:
            session.put(key, encode(request), encoding=ENCODING)
            answer = _wait_answer(events, args.what, request, args.timeout_s)
        finally:
            sub.undeclare()
    finally:
        session.close()
    if answer is None:
        raise RigUnreachable(f"no answer from the plant within {args.timeout_s:g} s "
                             f"(request sent on {key})")
    detail = json.dumps(answer.detail, sort_keys=True, default=str)
    verdict = "rejected" if answer.kind == REJECTED else "accepted"
    print(f"{verdict}: {answer.kind} at frame {answer.k} (t = {answer.t:.3f} s) {detail}")
    return ExitCode.REJECTED if verdict == "rejected" else ExitCode.OK


def _wait_answer(events: queue.SimpleQueue[bytes], what: str,
                 request: FaultRequest | LoadRequest, timeout_s: float) -> Event | None:
    end = time.monotonic() + timeout_s
    while (left := end - time.monotonic()) > 0:
        try:
            payload = events.get(timeout=left)
        except queue.Empty:
            return None
        try:
            ev = decode_bus("supervisor/event", payload)
        except Rejected:
            continue
        if is_answer(what, ev, request):
            return ev
    return None

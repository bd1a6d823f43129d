"""``duallane inject fault|load|reset``: send a request to a running rig, print its answer.

::

    duallane inject fault --signal p3 --channel 1 --type bias --value-pct -10
    duallane inject fault --param comp_eff --type step --factor 0.97
    duallane inject load --frac 0.1 --ramp-s 5
    duallane inject reset --what p3 --channel 1

The request is checked here first (the scenario file's fault schema, ``plant.faults``), then
sent as the payload of a zenoh ``get`` on ``inject/fault``, ``inject/load`` or ``inject/reset``
(:func:`bus.requests.request`); the reply is the answer of the plant (faults, loads) or the
supervisor (resets), a :class:`bus.messages.RequestReply`. Every request carries an id
(``--id``, else a random one), so the get may be repeated until the node answers and a
request is still applied once, and running the command again with the same ``--id`` does
not apply it twice. Exit code (:class:`deploy.exitcodes.ExitCode`): 0 accepted, 4 rejected,
3 when no node answers, 2 bad arguments.
"""

from __future__ import annotations

import argparse
import json
import uuid
from typing import Any

from bus.codec import MAX_REQUEST_ID, Rejected, encode
from bus.errors import ConfigError, UserError
from bus.keys import Keys
from bus.messages import FaultRequest, LoadRequest, RequestReply, ResetRequest
from bus.requests import request
from bus.signals import HEALTH_PARAMS, SIGNALS
from deploy.exitcodes import ExitCode, RigUnreachable
from deploy.tools.common import add_bus_options, alive_nodes, open_tool_session

SRC = "inject"
OWNER = {"fault": "plant", "load": "plant", "reset": "supervisor"}


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="what", metavar="fault|load|reset", required=True)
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
    rs = sub.add_parser("reset", help="ask the supervisor to clear latched faults")
    rs.add_argument("--what", dest="target", default="all",
                    choices=("all", "sensors", "lanes", *SIGNALS),
                    help="what to clear (default all)")
    rs.add_argument("--channel", type=int, choices=(0, 1, 2), default=0,
                    help="sensor channel, 0 for both (default 0)")
    for p in (f, ld, rs):
        p.add_argument("--timeout-s", type=float, default=5.0,
                       help="how long to wait for the answer (default 5)")
        p.add_argument("--id", dest="request_id", default=None,
                       help=f"request id (≤ {MAX_REQUEST_ID} characters; default: a random "
                       "one): the same id again is answered, not applied again")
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


def request_id(args: argparse.Namespace) -> str:
    rid = args.request_id if args.request_id is not None else f"{SRC}-{uuid.uuid4().hex}"
    if not 0 < len(rid) <= MAX_REQUEST_ID:
        raise UserError(f"--id: expected 1 to {MAX_REQUEST_ID} characters, got {len(rid)}")
    return rid


def build_request(args: argparse.Namespace) -> FaultRequest | LoadRequest | ResetRequest:
    rid = request_id(args)
    if args.what == "fault":
        return FaultRequest(k=0, t=0.0, src=SRC, fault=fault_spec(args), id=rid)
    if args.what == "reset":
        return ResetRequest(k=0, t=0.0, src=SRC, what=args.target, channel=args.channel,
                            id=rid)
    if not 0.0 <= args.frac <= 1.5:
        raise UserError(f"--frac: expected a fraction of rated power in [0, 1.5], got {args.frac}")
    if not args.ramp_s >= 0.0:
        raise UserError(f"--ramp-s: expected >= 0 s, got {args.ramp_s}")
    return LoadRequest(k=0, t=0.0, src=SRC, load_frac=args.frac, ramp_s=args.ramp_s, id=rid)


def describe(reply: RequestReply) -> str:
    """One line for the terminal: the verdict, the event (if any) and why."""
    ev = reply.event
    at = f"at frame {reply.k} (t = {reply.t:.3f} s)"
    if reply.accepted:
        what = ev.get("kind", "accepted, no event yet (it starts later)")
        detail = json.dumps(ev.get("detail", {}), sort_keys=True, default=str)
        return f"accepted: {what} {at} {detail}"
    return f"rejected ({reply.reason}) {at}: {reply.why}"


def main(args: argparse.Namespace) -> int:
    if not args.timeout_s > 0:
        raise UserError(f"--timeout-s: expected a positive number, got {args.timeout_s}")
    try:
        req = build_request(args)
    except ConfigError as exc:
        raise UserError(str(exc)) from None
    keys = Keys(args.prefix)
    key = {"fault": keys.inject_fault, "load": keys.inject_load,
           "reset": keys.inject_reset}[args.what]
    owner = OWNER[args.what]
    session = open_tool_session(args)
    try:
        try:
            reply = request(session, key, encode(req), args.timeout_s)
        except Rejected as exc:
            raise UserError(f"the answer on {key} does not decode: {exc}") from None
        alive = alive_nodes(session, keys) if reply is None else []
    finally:
        session.close()
    if reply is None:
        why = ("it is alive but did not answer" if owner in alive else
               f"no rig at {keys.prefix} (no {owner} alive); is `duallane run ... --mode "
               "realtime` running with the same --endpoint and --prefix?")
        raise RigUnreachable(f"no answer from the {owner} within {args.timeout_s:g} s on {key}: "
                             f"{why}")
    print(describe(reply))
    return ExitCode.OK if reply.accepted else ExitCode.REJECTED

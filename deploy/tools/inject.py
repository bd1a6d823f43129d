"""``duallane inject fault|load|reset``: send a request to a running rig, print its answer.

::

    duallane inject fault --signal p3 --channel 1 --type bias --value-pct -10
    duallane inject fault --param comp_eff --type step --factor 0.97
    duallane inject load --frac 0.1 --ramp-s 5
    duallane inject reset --what p3 --channel 1

The request is checked here first (the scenario file's fault schema, ``plant.faults``; its
errors name the command's options, not the wire fields), then sent as the payload of a zenoh
``get`` on ``inject/fault``, ``inject/load`` or ``inject/reset`` (:func:`bus.requests.send_request`:
a querier that waits until the node's queryable matches, so a peer session is answered as a
client is); the reply is the answer of the plant (faults, loads) or the supervisor
(resets), a :class:`bus.messages.RequestReply`. Every request carries an id (``--id``, else a
random one), so the get may be repeated until the node answers and a request is still
applied once; running the command again with the same ``--id`` does not apply it twice, and
the answer line says it was a replay. A ``--start-s`` that the rig has passed starts the
fault at once (the plant's rule): a warning line says so. Exit code
(:class:`deploy.exitcodes.ExitCode`): 0 accepted, 4 rejected, 3 when no node answers, 2 bad
arguments.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import uuid
from typing import Any

from bus.codec import MAX_REQUEST_ID, Rejected, encode
from bus.errors import ConfigError, UserError
from bus.keys import Keys
from bus.messages import FaultRequest, LoadRequest, RequestReply, ResetRequest
from bus.requests import send_request
from bus.signals import HEALTH_PARAMS, SIGNALS
from deploy.exitcodes import ExitCode, RigUnreachable
from deploy.tools.common import add_bus_options, alive_nodes, open_tool_session
from plant.scenario import LOAD_FRAC_MAX

SRC = "inject"
OWNER = {"fault": "plant", "load": "plant", "reset": "supervisor"}


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="what", metavar="fault|load|reset", required=True)
    f = sub.add_parser("fault", help="inject a sensor or component fault now")
    which = f.add_mutually_exclusive_group(required=True)
    which.add_argument("--signal", choices=SIGNALS, help="sensor fault on this signal")
    which.add_argument("--param", choices=HEALTH_PARAMS, help="component fault on this health "
                       "parameter")
    f.add_argument("--channel", choices=("1", "2", "both"), default=None,
                   help="sensor channel (default both; a sensor fault only)")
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
    ld.add_argument("--frac", type=float, required=True,
                    help=f"target load, a fraction of rated power in [0, {LOAD_FRAC_MAX:g}]")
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


FLAGS = {"kind": "--type", "signal": "--signal", "param": "--param", "channel": "--channel",
         "value": "--value", "value_pct": "--value-pct", "factor": "--factor",
         "rate_per_h": "--rate-per-h", "rate_per_s": "--rate-per-s", "start_s": "--start-s",
         "end_s": "--end-s"}
"""The option of ``duallane inject fault`` for each field of the fault table."""


def option_error(exc: ConfigError, spec: dict[str, Any]) -> UserError:
    """A fault-table error (``field 'fault.value': ...``) in the command's words: the options
    it names, e.g. ``--value or --value-pct: expected a number (required for a bias fault)``."""
    name = exc.field.split(".")[-1]
    sensor = spec.get("type") == "sensor"
    flag = ("--value or --value-pct" if sensor and name in ("value", "value_pct")
            else FLAGS.get(name, f"'{name}'"))
    words = re.sub(r"\b(" + "|".join(sorted(FLAGS, key=len, reverse=True)) + r")\b",
                   lambda m: FLAGS[m.group(1)], exc.expected)
    if "start_s" not in spec:  # the check ran with a start of 0 s in place of "now"
        words = words.replace("--start-s (0.0 s)", "the start (now)")
    got = exc.got
    got_text = ("" if got is None else ", got none" if got == "missing"
                else ", got neither" if got == "neither" else f", got {got!r}")
    return UserError(f"inject fault: {flag}: expected {words}{got_text}")


def fault_spec(args: argparse.Namespace) -> dict[str, Any]:
    """The fault table of the request, in the scenario file's schema; checked locally."""
    from plant.faults import parse_fault

    spec: dict[str, Any] = {"kind": args.kind}
    if args.signal is not None:
        spec.update(type="sensor", signal=args.signal, channel=args.channel or "both")
        fields = ("value", "value_pct", "start_s", "end_s")
    else:
        if args.channel is not None:
            raise UserError("--channel applies to a sensor fault (--signal), not to a "
                            f"component fault (--param {args.param}): leave it out")
        spec.update(type="component", param=args.param)
        fields = ("value", "factor", "rate_per_h", "rate_per_s", "start_s", "end_s")
    for name in ("value", "value_pct", "factor", "rate_per_h", "rate_per_s"):
        if getattr(args, name) is not None and name not in fields:
            raise UserError(f"--{name.replace('_', '-')} does not apply to a "
                            f"{spec['type']} fault")
    spec.update({n: getattr(args, n) for n in fields if getattr(args, n) is not None})
    # the plant fills in start_s (now) when absent; check the rest as the plant will
    try:
        parse_fault({"start_s": 0.0, **spec}, "inject fault", "fault")
    except ConfigError as exc:
        raise option_error(exc, spec) from None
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
    if not 0.0 <= args.frac <= LOAD_FRAC_MAX:
        raise UserError(f"--frac: expected a fraction of rated power in [0, {LOAD_FRAC_MAX:g}], "
                        f"got {args.frac:g}")
    if not args.ramp_s >= 0.0:
        raise UserError(f"--ramp-s: expected >= 0 s, got {args.ramp_s}")
    return LoadRequest(k=0, t=0.0, src=SRC, load_frac=args.frac, ramp_s=args.ramp_s, id=rid)


def describe(reply: RequestReply, attempts: int = 1) -> str:
    """One line for the terminal: the verdict, the event (if any) and why.

    A ``repeat`` reply to this command's first get is a replay: the id was sent before (the
    same ``--id`` again), and this is the answer of then. After more than one get of this
    command, it may be the answer to one of its own earlier gets, and says only that the
    request was applied once."""
    ev = reply.event
    at = f"at frame {reply.k} (t = {reply.t:.3f} s)"
    verdict = "accepted" if reply.accepted else f"rejected ({reply.reason})"
    if reply.repeat:
        verdict += (f" (a replay: request id '{reply.id}' was answered before; not applied "
                    "again, this is the answer of then)" if attempts <= 1 else
                    " (answered on a repeat of this request; applied once)")
    if reply.accepted:
        what = ev.get("kind", "accepted, no event yet (it starts later)")
        detail = json.dumps(ev.get("detail", {}), sort_keys=True, default=str)
        return f"{verdict}: {what} {at} {detail}"
    return f"{verdict} {at}: {in_options(reply.why)}"


def in_options(why: str) -> str:
    """A refusal of the plant (``inject/fault: field 'fault.value_pct': ...``, checks only the
    plant can make, such as a reading's range after % of full load) with the options named."""
    return re.sub(r"field 'fault\.(\w+)'", lambda m: FLAGS.get(m.group(1), m.group(0)), why)


def moved_start(req: Any, reply: RequestReply) -> str | None:
    """The warning when the fault asked for a start the rig had passed: the plant starts
    such a fault at its current frame (docs/running.md, "Tools for a running rig")."""
    asked = req.fault.get("start_s") if isinstance(req, FaultRequest) else None
    started = reply.event.get("detail", {}).get("fault", {}).get("start_s")
    if asked is None or started is None or not reply.accepted or reply.repeat:
        return None
    if float(started) - float(asked) <= 1e-6:
        return None
    return (f"warning: --start-s {asked:g} was in the past (the rig was at t = {reply.t:.3f} s): "
            f"the fault starts now, at {float(started):.3f} s")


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
            outcome = send_request(session, key, encode(req), args.timeout_s)
        except Rejected as exc:
            raise UserError(f"the answer on {key} does not decode: {exc}") from None
        reply = outcome.reply
        alive = alive_nodes(session, keys) if reply is None else []
    finally:
        session.close()
    if reply is None:
        why = ((f"it is alive, but no queryable on {key} was seen (access control?)"
                if not outcome.matched else "it is alive but did not answer")
               if owner in alive else
               f"no rig at {keys.prefix} (no {owner} alive); is `duallane run ... --mode "
               "realtime` running with the same --endpoint and --prefix?")
        raise RigUnreachable(f"no answer from the {owner} within {args.timeout_s:g} s on {key}: "
                             f"{why}")
    warning = moved_start(req, reply)
    if warning:
        print(f"duallane inject: {warning}", file=sys.stderr)
    print(describe(reply, outcome.attempts))
    return ExitCode.OK if reply.accepted else ExitCode.REJECTED

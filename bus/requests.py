"""Requests from tools (``inject/*``): answered by a zenoh reply, applied once per id.

A tool sends a request either as a bare ``put`` or, the reliable way, as the payload of a
``get`` on the request key; the node that owns the key (the plant for ``inject/fault`` and
``inject/load``, the supervisor for ``inject/reset``) declares a queryable there and replies
with a :class:`bus.messages.RequestReply` (docs/interfaces.md, "Requests").

Node side. The node's ``step()`` gets the frame's requests in ``inputs.requests`` and returns
one :class:`Answer` per request, in the same order, in ``outputs.answers``. The runner keeps
the bookkeeping in a :class:`RequestDesk`: zenoh's callback only enqueues the query (the
``Query`` object stays referenced, so it is not finalized unanswered); the node's loop
decodes it, hands the request to the next step, and after that step's publications replies
and drops the query. A request carrying an ``id`` is remembered (the last
``RequestDesk.remember`` ids per key): the same id again is not applied again, it is answered
with the first answer (or joins the first one while that is still pending), marked
``repeat``.

Tool side: :func:`request` sends one request by ``get`` and returns the decoded reply. It
gets through a querier that first waits until a queryable matches the key: a peer session
learns of the node's queryable only once gossip has linked it to the node, and a get sent
before that is finalized at once with no reply.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

import msgspec

from bus.codec import ENCODING, RejectCounter, decode, encode, to_map
from bus.messages import Envelope, Event, RequestReply

_MAX_WHY = 500  # characters of a rejection's text kept in the reply (it may echo bad input)


@dataclass(frozen=True, slots=True)
class Answer:
    """A node's answer to one request: carried out (with the event it produced, if any) or
    refused (with why, and the event that says so on ``supervisor/event``)."""

    accepted: bool
    event: Event | None = None
    why: str = ""


@dataclass(slots=True)
class _Pending:
    key: str
    msg: Envelope
    queries: list[Any] = field(default_factory=list)
    joined: list[Any] = field(default_factory=list)  # queries of repeats while pending


class RequestDesk:
    """One node's requests between arrival and answer; see the module docstring.

    ``rejects``: the node's counter; every request the node refuses is counted there as
    ``refused`` on its key (rejections before the node, e.g. a payload that does not decode,
    are counted by the caller that found them). A request the node gave no answer to (it
    stopped or failed first, or it does not answer requests) is answered ``refused`` with
    why, and not counted: it was not bad input.
    """

    def __init__(self, node: str, rejects: RejectCounter, max_pending: int = 64,
                 remember: int = 256) -> None:
        self.node = node
        self.rejects = rejects
        self.max_pending = max_pending
        self.remember = remember
        self.pending: list[_Pending] = []
        self._by_id: dict[tuple[str, str], _Pending] = {}
        self._answered: OrderedDict[tuple[str, str], bytes] = OrderedDict()
        self.replies = 0  # replies sent
        self.repeated = 0  # requests whose id was already known (not applied again)
        self.reply_errors = 0  # replies zenoh refused to send (a session closing)

    def offer(self, key: str, msg: Envelope, query: Any = None) -> bool:
        """Admit a decoded request (``query``: its zenoh query, ``None`` for a put).

        Returns False when it is full (the caller rejects it as ``overflow``); a known id is
        answered (or joined) here and not passed on again."""
        rid = getattr(msg, "id", "")
        ident = (key, rid)
        if rid and ident in self._answered:
            self.repeated += 1
            if query is not None:
                self._send(query, key, self._answered[ident])
            return True
        if rid and ident in self._by_id:
            self.repeated += 1
            if query is not None:
                self._by_id[ident].joined.append(query)
            return True
        if len(self.pending) >= self.max_pending:
            return False
        item = _Pending(key, msg, [query] if query is not None else [])
        self.pending.append(item)
        if rid:
            self._by_id[ident] = item
        return True

    def take(self) -> list[_Pending]:
        """The requests for the next step (and no longer pending)."""
        batch, self.pending = self.pending, []
        return batch

    def answer(self, batch: list[_Pending], answers: Any, k: int, t: float,
               missing: str = "the node gave no answer") -> None:
        """Reply to every query of ``batch`` with the node's ``answers`` (one per request,
        in order); a request without an answer is refused with ``missing``."""
        answers = list(answers) if answers is not None else []
        for i, item in enumerate(batch):
            a = answers[i] if i < len(answers) and isinstance(answers[i], Answer) else None
            if a is None:
                a = Answer(False, why=missing)
            elif not a.accepted:
                self.rejects.count("refused", item.key)
            rid = getattr(item.msg, "id", "")
            reply = RequestReply(
                k=k, t=t, src=self.node, t_wall=time.time(), id=rid, accepted=a.accepted,
                reason="" if a.accepted else "refused", why=a.why[:_MAX_WHY],
                event=to_map(a.event) if a.event is not None else {},
            )
            payload = encode(reply)
            again = encode(msgspec.structs.replace(reply, repeat=True))
            if rid:
                ident = (item.key, rid)
                self._by_id.pop(ident, None)
                self._answered[ident] = again  # whatever is sent from here is a repeat
                while len(self._answered) > self.remember:
                    self._answered.popitem(last=False)
            for q in item.queries:
                self._send(q, item.key, payload)
            for q in item.joined:
                self._send(q, item.key, again)

    def reject(self, query: Any, key: str, reason: str, why: str, k: int, t: float,
               rid: str = "") -> None:
        """Reply at once to a request that never reaches the node (it does not decode, the
        queue is full, ...); the caller has counted it."""
        reply = RequestReply(k=k, t=t, src=self.node, t_wall=time.time(), id=rid,
                             accepted=False, reason=reason, why=why[:_MAX_WHY])
        self._send(query, key, encode(reply))

    def close(self, k: int, t: float) -> None:
        """Answer whatever is still pending: the node will not step again."""
        self.answer(self.take(), None, k, t, missing="the run ended before the request was "
                    "applied")

    def _send(self, query: Any, key: str, payload: bytes) -> None:
        try:
            query.reply(key, payload, encoding=ENCODING)
            self.replies += 1
        except Exception:  # the session is closing (a querier that gave up costs nothing:
            self.reply_errors += 1  # zenoh drops a late reply silently)
        finally:
            # Dropping finalizes the query: the querier's get ends now, not at its timeout.
            with contextlib.suppress(Exception):
                query.drop()


@dataclass(frozen=True, slots=True)
class Outcome:
    """What :func:`send_request` got: the reply (``None``: none in time), the gets it sent,
    and whether a queryable ever matched the key."""

    reply: RequestReply | None
    attempts: int
    matched: bool


def request(session: Any, key: str, payload: bytes, timeout_s: float,
            retry_s: float = 0.2, attempt_s: float = 2.0) -> RequestReply | None:
    """Send one request by ``get`` on ``key``; the node's decoded reply, or ``None`` if none
    came within ``timeout_s`` (:func:`send_request`)."""
    return send_request(session, key, payload, timeout_s, retry_s, attempt_s).reply


def send_request(session: Any, key: str, payload: bytes, timeout_s: float,
                 retry_s: float = 0.2, attempt_s: float = 2.0) -> Outcome:
    """Send one request by ``get`` on ``key``, in peer and client mode alike.

    The get goes through a querier (``Session.declare_querier``) and is sent only once a
    queryable matches the key (the querier's matching status): a peer session that has just
    opened knows of the node's queryable only once gossip has linked it to the node, and
    zenoh finalizes a get that matches nothing at once, with no reply. A get that still has
    no reply (the match was lost, the node was busy) is repeated every ``retry_s``, and one
    with no reply after ``attempt_s`` too, until ``timeout_s``. Give the request an ``id``
    so that a repeat can never apply it twice (a repeat of a request still pending joins
    it). Raises :class:`bus.codec.Rejected` when the reply does not decode.
    """
    end = time.monotonic() + timeout_s
    attempts, matched = 0, False
    attempt_s = max(0.01, min(attempt_s, timeout_s))
    querier = session.declare_querier(key, timeout=attempt_s)
    seen = threading.Event()
    listener = querier.declare_matching_listener(
        lambda status: seen.set() if status.matching else seen.clear())
    try:
        while (left := end - time.monotonic()) > 0:
            if querier.matching_status.matching:
                seen.set()
            if not seen.wait(min(left, retry_s)):
                continue  # nothing matches yet: a get now would be finalized unanswered
            matched = True
            attempts += 1
            left = end - time.monotonic()
            # the querier's own timeout is attempt_s; a last, shorter get ends at the deadline
            replies = (querier.get(payload=payload, encoding=ENCODING) if left >= attempt_s
                       else session.get(key, payload=payload, encoding=ENCODING,
                                        timeout=max(left, 0.01)))
            for reply in replies:
                if reply.ok is not None:
                    return Outcome(decode(reply.ok.payload.to_bytes(), RequestReply),
                                   attempts, matched)
            time.sleep(max(0.0, min(retry_s, end - time.monotonic())))
        return Outcome(None, attempts, matched)
    finally:
        with contextlib.suppress(Exception):
            listener.undeclare()
        with contextlib.suppress(Exception):
            querier.undeclare()

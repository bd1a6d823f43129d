"""The live recorder: a zenoh subscriber writing a rig's samples to MCAP as they come
(:mod:`deploy.stream.mcap` for the format)."""

from __future__ import annotations

import contextlib
import queue
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from deploy.priority import use_normal
from deploy.stream.mcap import ENCODINGS, McapWriter, RecordedMessage, check_encoding, transcode


def sample_to_message(sample: Any, log_time_ns: int) -> RecordedMessage:
    """A zenoh ``Sample`` as a :class:`RecordedMessage` (publish time from its timestamp)."""
    ts = sample.timestamp
    publish = ts.get_time_as_ntp64().as_nanos() if ts is not None else log_time_ns
    return RecordedMessage(str(sample.key_expr), sample.payload.to_bytes(), log_time_ns, publish)



class BusRecorder:
    """Subscribe to ``key_expr`` on an open zenoh session and write every sample to MCAP.

    The zenoh callback only stamps and enqueues; a writer thread does the file work, so a slow
    disk never stalls the session. The writer keeps the payloads as they came (``PATH.part``
    for a ``json`` recording, which :meth:`close` makes from it with :func:`transcode`).
    ``on_message`` (optional) sees every message in the writer thread, e.g. to follow a run's
    progress.
    """

    def __init__(
        self,
        session: Any,
        key_expr: str,
        path: str | Path,
        *,
        metadata: dict[str, str] | None = None,
        on_message: Callable[[RecordedMessage], None] | None = None,
        encoding: str = ENCODINGS[0],
    ) -> None:
        check_encoding(encoding)
        self.path = Path(path)
        self._metadata = metadata
        self._encoding = encoding
        # The run is recorded as it went over the bus (msgpack) and a JSON recording made
        # from that file at close: decoding and encoding every message live would hold the
        # GIL in the writer thread, which runs below the nodes under a real-time launcher; the
        # session's threads, which stamp every sample and need the GIL, wait behind it, the
        # nodes' links to this process fill, and their puts wait too (at 500 Hz on 2 cores:
        # a JSON recording written live cost the lanes several times more skipped frames,
        # docs/performance.md).
        # msgpack: the live file is the recording, its schemas built before subscribing;
        # json: a schema-less .part, the JSON file building its schemas at close, off the run
        final = encoding == "msgpack"
        self._live = self.path if final else self.path.with_name(self.path.name + ".part")
        self._queue: queue.SimpleQueue[RecordedMessage | None] = queue.SimpleQueue()
        self._writer = McapWriter(self._live, metadata=metadata, encoding="msgpack",
                                  with_schemas=final)
        if final:
            self._writer.prepare()
        self._final: McapWriter | None = None  # the JSON recording, after close
        self._on_message = on_message
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._drain, name="mcap-writer", daemon=True)
        self._thread.start()
        self._subscriber = session.declare_subscriber(key_expr, self._enqueue)

    @property
    def count(self) -> int:
        """Messages recorded: received so far; after :meth:`close`, those in the file."""
        return (self._final or self._writer).count

    @property
    def received(self) -> int:
        """Messages received and written to the live file, garbage included (a JSON
        recording then leaves out what the contract rejects: :attr:`rejected`)."""
        return self._writer.count

    @property
    def to_transcode(self) -> int:
        """Messages :meth:`close` still has to write as JSON (0: none; about 20 us each):
        for the caller to say so before a long one."""
        return self._writer.count if self._live != self.path and self._final is None else 0

    @property
    def rejected(self) -> dict[str, int]:
        """Messages a ``json`` recording left out, per full key (:attr:`McapWriter.rejected`;
        known after :meth:`close`)."""
        return self._final.rejected if self._final is not None else {}

    def _enqueue(self, sample: Any) -> None:
        self._queue.put(sample_to_message(sample, time.time_ns()))

    def _drain(self) -> None:
        # Writing is never time-critical: under a real-time launcher this thread drops to
        # normal priority, leaving the CPU to the nodes and to zenoh's threads, which stamp.
        use_normal()
        while (msg := self._queue.get()) is not None:
            if self._error is not None:
                continue
            try:
                self._writer.write(msg)
                if self._on_message is not None:
                    self._on_message(msg)
            except Exception as exc:  # keep draining so close() never blocks
                self._error = exc

    def close(self) -> None:
        """Stop subscribing, write what is queued, and finish the file."""
        with contextlib.suppress(Exception):  # the session may already be closed
            self._subscriber.undeclare()
        self._queue.put(None)
        self._thread.join()
        self._writer.close()
        if self._error is not None:
            raise self._error
        if self.to_transcode:
            # Written aside and renamed: an interrupted transcode leaves the finished
            # ``.part`` recording (msgpack, readable by every reader here), never half a file.
            tmp = self.path.with_name(self.path.name + ".tmp")
            try:
                final = transcode(self._live, tmp, metadata=self._metadata,
                                  encoding=self._encoding)
            except BaseException:
                tmp.unlink(missing_ok=True)
                raise
            tmp.replace(self.path)
            self._live.unlink()
            self._final = final

    def __enter__(self) -> BusRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

"""SIGINT and SIGTERM handled alike by the rig's long-running processes (a node, the
launcher, a campaign), so ``kill`` and Ctrl-C shut each down the same way."""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

Handler = Callable[[int, Any], None]


@contextmanager
def on_stop_signals(handler: Handler) -> Iterator[None]:
    """``handler`` for SIGINT and SIGTERM inside the block, the old handlers after it.

    SIGINT is set explicitly too: a process started with SIGINT ignored (inherited from its
    parent, e.g. a shell's background job or a test runner) would otherwise never see Ctrl-C.
    Off the main thread, where handlers cannot be set, nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)

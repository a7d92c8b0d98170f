"""Work handed from the control loop to a thread of its own: a Snapshot sink that encodes and writes (the
recorder, the Foxglove live view) costs the loop a queue put, not the encoding.

Calls run in the order they were submitted. The queue is bounded: when the worker falls behind by
``max_pending`` calls, :meth:`OffThread.submit` refuses the next one (the caller counts it) instead of
stalling the loop or growing without limit. A call that raises is logged once and counted; the worker goes on.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable
from typing import Any

__all__ = ["OffThread"]

log = logging.getLogger(__name__)
_STOP = object()


class OffThread:
    """A daemon worker thread running submitted calls in order (see the module docstring)."""

    def __init__(self, name: str, *, max_pending: int = 300) -> None:
        self.max_pending = int(max_pending)
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=self.max_pending)
        self.errors = 0
        self.done = 0
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def submit(self, fn: Callable[..., Any], *args: Any, block: bool = False) -> bool:
        """Queue ``fn(*args)``; False (nothing queued) if the queue is full and not ``block``, or closed."""
        if self._closed:
            return False
        try:
            self._queue.put((fn, args), block=block)
        except queue.Full:
            return False
        return True

    @property
    def pending(self) -> int:
        return self._queue.qsize()

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is _STOP:
                return
            fn, args = item
            try:
                fn(*args)
            except Exception:
                self.errors += 1
                if self.errors == 1:
                    log.exception("%s: a call failed (further failures are only counted)", self._thread.name)
            self.done += 1

    def close(self, timeout_s: float | None = None) -> None:
        """Run what is queued, then stop the thread (wait at most ``timeout_s``; None: until done)."""
        if self._closed:
            return
        self._closed = True
        self._queue.put(_STOP)
        self._thread.join(timeout_s)

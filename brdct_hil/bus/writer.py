"""Writes off the hot path: a bounded queue of records drained by a writer thread.

A realtime loop hands each record (run-log frame, decoded-CSV row, trace row) to
:meth:`BackgroundWriter.put`: one ``deque.append`` of ``(function, args)``, never a file
operation, never a lock the writer could hold. The writer thread calls ``function(*args)`` in
order. Memory is bounded: at ``capacity`` records waiting, :meth:`~BackgroundWriter.put` drops the
record and counts it (``drops``, reported as ``writer_drops``); the writer thread says so on the
log once per second while it is behind. Nothing is lost silently.

The GIL: the writer thread is Python too, and a thread waiting for the GIL gets it only after
the holder's switch interval (5 ms by default). While a writer thread runs, the interval is
lowered to ``switch_interval_s`` (100 us) and the writer yields between small batches, so the
loop waits at most about that long when it wakes. :meth:`~BackgroundWriter.close` (normal exit,
after a stop signal, after a fault) drains every queued record and then calls the ``on_close``
functions (flush and close the files).

``inline=True`` (lockstep: no deadline, and it runs as fast as it can) calls each function at
once instead, in the caller's thread: nothing can be dropped and the files are byte-identical to
the threaded ones.
"""

from __future__ import annotations

import logging
import os
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

__all__ = ["BackgroundWriter"]

LOG = logging.getLogger(__name__)

_SWITCH_LOCK = threading.Lock()
_SWITCH_USERS = [0, 0.0]  # writers running, the interval before the first


class BackgroundWriter:
    """Bounded record queue + writer thread (or ``inline`` calls); see the module doc."""

    def __init__(self, name: str, *, capacity: int = 32768, inline: bool = False, batch: int = 16, idle_s: float = 0.002,
                 switch_interval_s: float | None = 1e-4) -> None:  # fmt: skip
        if capacity < 1:
            raise ValueError("capacity must be >= 1")
        self.name = name
        self.capacity = capacity
        self.inline = inline
        self.batch = batch
        self.idle_s = idle_s
        self.yield_s = 2e-5
        self.drops = 0
        self.written = 0
        self.high_water = 0  # most records ever waiting
        self.error: str | None = None  # the first exception of a write (later records are dropped)
        self._q: deque[tuple[Callable[..., Any], tuple[Any, ...]]] = deque()
        self._closing = threading.Event()
        self._closed = False
        self._switch = switch_interval_s
        self._thread: threading.Thread | None = None
        self._reported_drops = 0
        self._reported_at = 0.0
        if not inline:
            self._claim_switch_interval()
            self._thread = threading.Thread(target=self._run, name=f"writer-{name}", daemon=True)
            self._thread.start()

    # -- hot path ----------------------------------------------------------------------------

    def put(self, fn: Callable[..., Any], *args: Any) -> bool:
        """Queue ``fn(*args)`` for the writer; False (counted in ``drops``) when the queue is full or closed."""
        if self.inline:
            if self.error is None and not self._closed:
                self._call(fn, args)
                return self.error is None
            self.drops += 1
            return False
        q = self._q
        if len(q) >= self.capacity or self._closed or self.error is not None:
            self.drops += 1
            return False
        q.append((fn, args))
        return True

    # -- writer thread -----------------------------------------------------------------------

    def _call(self, fn: Callable[..., Any], args: tuple[Any, ...]) -> None:
        try:
            fn(*args)
            self.written += 1
        except Exception as exc:  # noqa: BLE001 - a full disk must not end the loop; reported and counted
            self.error = f"{type(exc).__name__}: {exc}"
            self.drops += 1
            LOG.error("writer %s: write failed (%s); later records are dropped and counted", self.name, self.error)

    def _drain(self, limit: int | None) -> int:
        q, n = self._q, 0
        while q and (limit is None or n < limit):
            fn, args = q.popleft()
            if self.error is None:
                self._call(fn, args)
            else:
                self.drops += 1
            n += 1
        return n

    def _run(self) -> None:
        _background_priority()
        while True:
            waiting = len(self._q)
            if waiting > self.high_water:
                self.high_water = waiting
            if self._drain(self.batch):
                self._report()
                time.sleep(self.yield_s)  # a real sleep between batches: the GIL free, RLIMIT_RTTIME reset
            elif self._closing.is_set():
                break
            else:
                self._closing.wait(self.idle_s)

    def _report(self) -> None:
        if self.drops != self._reported_drops and time.monotonic() - self._reported_at >= 1.0:
            self._reported_at = time.monotonic()
            LOG.warning("writer %s: fell behind, %d records dropped so far (queue %d)", self.name, self.drops, self.capacity)
            self._reported_drops = self.drops

    # -- lifecycle ---------------------------------------------------------------------------

    def close(self, timeout_s: float = 30.0) -> None:
        """Write every queued record (writer thread joined), then stop accepting; idempotent."""
        if self._closed:
            return
        self._closed = True
        th = self._thread
        if th is not None:
            self._closing.set()
            th.join(timeout_s)
            if th.is_alive():  # should never happen; the rest is counted, not hidden
                LOG.error("writer %s: still busy after %g s; %d queued records dropped", self.name, timeout_s, len(self._q))
            else:
                self._drain(None)
            self.drops += len(self._q)
            self._q.clear()
            self._release_switch_interval()
        if self.drops:
            LOG.warning("writer %s: %d records dropped in all (writer_drops)", self.name, self.drops)

    def sync(self, timeout_s: float = 10.0) -> bool:
        """Wait until every record queued so far is written (statistics read after it are complete)."""
        if self.inline or self._closed or self._thread is None:
            return True
        done = threading.Event()
        if not self.put(done.set):
            return False
        return done.wait(timeout_s)

    @property
    def pending(self) -> int:
        return len(self._q)

    def stats(self) -> dict[str, Any]:
        return {"mode": "inline" if self.inline else "thread", "capacity": self.capacity, "written": self.written,
                "writer_drops": self.drops, "high_water": self.high_water, "error": self.error}  # fmt: skip

    # -- GIL switch interval (shared by every writer of the process) -------------------------

    def _claim_switch_interval(self) -> None:
        if self._switch is None:
            return
        with _SWITCH_LOCK:
            if _SWITCH_USERS[0] == 0:
                _SWITCH_USERS[1] = sys.getswitchinterval()
                sys.setswitchinterval(min(self._switch, _SWITCH_USERS[1]))
            _SWITCH_USERS[0] += 1

    def _release_switch_interval(self) -> None:
        if self._switch is None:
            return
        with _SWITCH_LOCK:
            _SWITCH_USERS[0] -= 1
            if _SWITCH_USERS[0] == 0:
                sys.setswitchinterval(float(_SWITCH_USERS[1]))


def _background_priority() -> None:
    """The writer thread never delays a realtime loop for long.

    A thread inherits its creator's policy and CPU. Under a SCHED_FIFO loop the writer stays on the
    loop's CPU at SCHED_FIFO priority 1: below the loop (which preempts it at once), above every
    ordinary task (so when the loop waits for the GIL the writer holding it runs at once and hands
    it over within the switch interval; a writer at SCHED_OTHER could be descheduled by other
    load while holding the GIL -- a priority inversion of whole milliseconds). It sleeps between
    batches, so RLIMIT_RTTIME never fires for it. Otherwise it is left as inherited.
    """
    try:
        if os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR):
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except OSError as exc:
        LOG.debug("writer thread: scheduling left as inherited (%s)", exc)

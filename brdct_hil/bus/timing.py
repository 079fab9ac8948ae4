"""Run-loop timing: realtime absolute-deadline ticker, lockstep helpers, stop signals.

**Realtime** (:class:`DeadlineTicker`): deadlines are ``t0 + n * period`` on the monotonic
clock, never "now + period", so the loop does not drift however late a cycle wakes. A
cycle whose work ends after the next deadline is an *overrun*; deadlines that passed
entirely while the loop was busy are *skipped* (the loop resumes on the grid, it does not
burst to catch up). :meth:`DeadlineTicker.stats` reports the wake-up lateness and the
period jitter (``|actual period - nominal|``) percentiles.

**Lockstep** (:class:`LockstepSet`, :class:`CycleCount`): every frame of the sensor set of
cycle ``k`` carries E2E counter ``k mod 16``; the set is complete when each frame has been
accepted with the same counter. :class:`CycleCount` turns the 4-bit tags back into ``k``
(one set outstanding at a time, so a jump of 1..15 is unambiguous) and the simulated time
``k * period`` is computed from ``k`` (no float accumulation).

**Stop signals** (:func:`stop_on_signals`): SIGINT/SIGTERM set a :class:`StopFlag` that the
loops poll, so they end through their normal exit path and every ``with`` block (run log,
bus) closes. The previous handlers are restored on exit. :func:`exit_status` turns the end of
a run into the command's exit code (0 shift done, 1 shift not done, 128 + N stopped by signal N).
"""

from __future__ import annotations

import contextlib
import math
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass

from brdct_hil.bus.e2e import COUNTER_MODULO, counter_delta

__all__ = [
    "CycleCount",
    "DeadlineTicker",
    "LockstepSet",
    "StopFlag",
    "TickStats",
    "exit_status",
    "percentiles",
    "stop_on_signals",
]


def percentiles(values: list[float], qs: Iterable[float] = (50.0, 99.0)) -> dict[str, float | None]:
    """``{"p50": ..., "p99": ..., "max": ...}`` (nearest-rank) of ``values``; None when empty."""
    out: dict[str, float | None] = {}
    data = sorted(values)
    n = len(data)
    for q in qs:
        key = f"p{q:g}"
        out[key] = None if n == 0 else data[min(n - 1, max(0, math.ceil(q / 100.0 * n) - 1))]
    out["max"] = data[-1] if n else None
    return out


#: A receive timestamp older than this (on the wall clock) is taken as this old: a wall-clock step
#: forward then makes frames stale (a fault), never fresh.
MAX_STAMP_AGE_S = 1.0


def received_at(stamp: float, now_mono: float, now_wall: float) -> float:
    """When a frame with receive timestamp ``stamp`` (wall clock: SocketCAN's kernel stamp,
    udp_multicast's, python-can's) reached the host, on the monotonic clock.

    Its age ``now_wall - stamp`` is clamped to ``[0, MAX_STAMP_AGE_S]``: a stamp in the future
    (or none, 0) is taken as now, one older than the bound as that old. Freshness judged on it
    counts the time a frame waited in the socket or the queue, which reading time does not.
    """
    if not stamp:
        return now_mono
    return now_mono - min(max(now_wall - stamp, 0.0), MAX_STAMP_AGE_S)


@dataclass(frozen=True)
class TickStats:
    period_s: float
    ticks: int
    overruns: int  # cycles whose work ended after the next deadline
    skipped: int  # deadlines that passed entirely while the loop was busy
    lateness_us: dict[str, float | None]  # wake-up time - deadline
    jitter_us: dict[str, float | None]  # |actual period - nominal period|
    triggered: int = 0  # cycles started by an event (the sensor set complete), not by a deadline
    wake_lateness_us: dict[str, float | None] | None = None  # as lateness_us, with p99.9
    work_us: dict[str, float | None] | None = None  # cycle start -> end_cycle (the cycle's work), with p99.9

    def as_dict(self) -> dict[str, object]:
        return {
            "period_s": self.period_s,
            "ticks": self.ticks,
            "overruns": self.overruns,
            "skipped": self.skipped,
            "lateness_us": self.lateness_us,
            "jitter_us": self.jitter_us,
            "triggered": self.triggered,
            "wake_lateness_us": self.wake_lateness_us,
            "work_us": self.work_us,
        }


#: Percentiles of the realtime statistics (p50, p99, p99.9 and max).
TAIL_QS = (50.0, 99.0, 99.9)


class DeadlineTicker:
    """Absolute-deadline periodic ticker on ``clock`` (monotonic seconds).

    Loop shape::

        ticker.start()
        while running:
            while (left := ticker.remaining()) > 0:
                handle(bus.recv(timeout=left))      # or ticker.sleep()
            ticker.tick()                           # cycle n starts
            work()
            ticker.end_cycle()                      # overrun if work passed the next deadline
    """

    def __init__(self, period_s: float, *, clock: Callable[[], float] = time.monotonic, keep_samples: int = 1_000_000) -> None:
        if not period_s > 0:
            raise ValueError(f"period {period_s!r} must be > 0")
        self.period_s = period_s
        self.clock = clock
        self.t0 = 0.0
        self.n = 0  # index of the next deadline
        self.ticks = 0
        self.overruns = 0
        self.skipped = 0
        self.triggered = 0
        self._keep = keep_samples
        self._late: list[float] = []
        self._wakes: list[float] = []
        self._work: list[float] = []
        self._wake = 0.0

    def start(self, t0: float | None = None) -> None:
        """First deadline at ``t0`` (default now)."""
        self.t0 = self.clock() if t0 is None else t0
        self.n = 0

    @property
    def last_start(self) -> float:
        """When the last cycle started (monotonic; 0.0 before the first)."""
        return self._wake

    @property
    def deadline(self) -> float:
        return self.t0 + self.n * self.period_s

    def remaining(self) -> float:
        return self.deadline - self.clock()

    def sleep(self) -> None:
        """Sleep until the next deadline."""
        left = self.remaining()
        if left > 0:
            time.sleep(left)

    def tick(self) -> int:
        """Mark the start of the cycle of the current deadline; returns its index ``n``."""
        now = self.clock()
        late = now - self.deadline
        if late >= self.period_s:  # whole periods passed while busy: resume on the grid
            missed = int(late // self.period_s)
            self.skipped += missed
            self.n += missed
            late = now - self.deadline
        return self._start(now, late)

    def skip(self, periods: int) -> None:
        """``periods`` deadlines passed without a cycle of their own (counted in ``skipped``; the next cycle's
        index is that much further on), as :meth:`tick` does for a late wake."""
        self.skipped += periods
        self.n += periods

    def trigger(self, t_event: float, slack_s: float) -> int:
        """Start cycle ``n`` on an event at ``t_event`` (the sensor set arrived): lateness is now - ``t_event``.

        The grid is re-anchored on the event: the next deadline (the fallback, should the next event
        not come) is ``t_event + period + slack_s``, or ``slack_s`` from now when the event is older
        than a period (a backlog: the next set is most likely queued already; never a deadline in the past).
        """
        now = self.clock()
        self.triggered += 1
        n = self._start(now, now - t_event)
        self.t0 = max(t_event, now - self.period_s) + self.period_s + slack_s - self.n * self.period_s
        return n

    def reanchor(self, t_event: float, slack_s: float) -> None:
        """An event at ``t_event`` that starts no cycle (the late set of a period a fallback already
        covered): the next deadline moves to ``t_event + period + slack_s`` (never earlier), so the
        fallback deadline follows the sets' phase instead of locking onto just before them."""
        self.t0 = max(self.deadline, t_event + self.period_s + slack_s) - self.n * self.period_s

    def _start(self, now: float, late: float) -> int:
        n = self.n
        self.n += 1
        self.ticks += 1
        self._wake = now
        if len(self._late) < self._keep:
            self._late.append(late)
            self._wakes.append(now)
        return n

    def end_cycle(self) -> bool:
        """Call after the cycle's work; True (and counted) when it overran the next deadline."""
        now = self.clock()
        if len(self._work) < self._keep:
            self._work.append(now - self._wake)
        if now > self.deadline:
            self.overruns += 1
            return True
        return False

    def stats(self) -> TickStats:
        periods = [abs(b - a - self.period_s) * 1e6 for a, b in zip(self._wakes, self._wakes[1:])]
        late_us = [v * 1e6 for v in self._late]
        return TickStats(
            self.period_s,
            self.ticks,
            self.overruns,
            self.skipped,
            percentiles(late_us),
            percentiles(periods),
            self.triggered,
            percentiles(late_us, TAIL_QS),
            percentiles([v * 1e6 for v in self._work], TAIL_QS),
        )


class LockstepSet:
    """Collects the frames of one lockstep sensor set (all with the same E2E counter)."""

    __slots__ = ("names", "counter", "have")

    def __init__(self, names: Iterable[str]) -> None:
        self.names = frozenset(names)
        self.counter: int | None = None
        self.have: set[str] = set()

    def add(self, name: str, counter: int | None) -> bool:
        """Account an accepted frame; True exactly once, when the set of ``counter`` is complete."""
        if name not in self.names or counter is None:
            return False
        if counter != self.counter:
            self.counter = counter
            self.have = set()
        if name in self.have:
            return False
        self.have.add(name)
        return len(self.have) == len(self.names)


class CycleCount:
    """Cycle index ``k`` from successive 4-bit set counters (``k mod 16``)."""

    __slots__ = ("k", "_last")

    def __init__(self) -> None:
        self.k = -1
        self._last: int | None = None

    def advance(self, counter: int) -> int:
        """``k`` of the set tagged ``counter`` (the first set is ``k = counter``)."""
        if self._last is None:
            self.k = counter
        else:
            self.k += counter_delta(counter, self._last) or COUNTER_MODULO
        self._last = counter
        return self.k

    @property
    def next(self) -> int:
        """The ``k`` expected next."""
        return self.k + 1


class StopFlag:
    """A thread-safe stop request with its reason (and the signal, when a signal asked)."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self.reason: str | None = None
        self.signum: int | None = None

    def set(self, reason: str = "stop", signum: int | None = None) -> None:
        if not self._event.is_set():
            self.reason = reason
            self.signum = signum
        self._event.set()

    @property
    def exit_code(self) -> int | None:
        """``128 + N`` when signal N stopped the run (SIGINT 130, SIGTERM 143), else None."""
        return None if self.signum is None else 128 + self.signum

    def __bool__(self) -> bool:
        return self._event.is_set()

    def wait(self, timeout: float) -> bool:
        return self._event.wait(timeout)


def exit_status(command: str, stop: StopFlag, failure: str | None) -> int:
    """Exit code of a command that ran a shift (``softhil``, ``run``, ``sim-ecu``); results are written.

    ``128 + N`` when signal N stopped it (partial results), 1 when it ran to its end but the
    shift did not succeed (``failure``: aborted, fault bits latched, bench in its safe state;
    printed as one line on stderr), 0 otherwise. (2 is a UserError, from the CLI.)
    """
    if stop.exit_code is not None:
        print(f"brdct-hil {command}: stopped by {stop.reason}; the results are partial", file=sys.stderr)
        return stop.exit_code
    if failure:
        print(f"brdct-hil {command}: shift not completed: {failure}", file=sys.stderr)
        return 1
    return 0


@contextlib.contextmanager
def stop_on_signals(flag: StopFlag, signals: Iterable[int] = (signal.SIGINT, signal.SIGTERM), *,
                    until_exit: bool = False) -> Iterator[StopFlag]:  # fmt: skip
    """Route SIGINT/SIGTERM to ``flag`` while inside the block (main thread only; elsewhere a no-op).

    ``until_exit`` (a command's process, not a library call): once a signal has stopped the run, the
    route stays after the block, so a repeated signal during the exit -- a process group signalled
    while its parent forwards the signal too -- only repeats the stop instead of raising
    KeyboardInterrupt in the interpreter's shutdown (a traceback on stderr, seen in CI).
    """
    if threading.current_thread() is not threading.main_thread():
        yield flag
        return
    previous = {}

    def handler(signum: int, _frame: object) -> None:
        flag.set(signal.Signals(signum).name, signum)

    for s in signals:
        previous[s] = signal.signal(s, handler)
    try:
        yield flag
    finally:
        if not (until_exit and flag.exit_code is not None):
            for s, h in previous.items():
                signal.signal(s, h)

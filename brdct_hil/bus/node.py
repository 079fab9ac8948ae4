"""The node base: what every node on the bench bus holds and does (the controller service, the bench ECU).

In the spirit of python-can's ``BusABC`` the base owns the machinery and a node overrides a few
hooks: :class:`BusNode` owns the lifecycle (``open``/``close`` once each, context manager, the
output folder, the writer and the run log), the frame bookkeeping on both sides (echo filter,
frame counters, run log), both timing loops (lockstep: frame by frame in simulated time;
realtime: absolute-deadline ticks, receive until the deadline, one cycle, the realtime self-check), the statistics common to both nodes and the
ticker's timing. :class:`FrameEncoder` is the one place a node's TX frames are encoded: it owns
the node's E2E counters, as opendbc's packer does.
"""

from __future__ import annotations

import csv
import gc
import json
import time
from pathlib import Path
from types import TracebackType
from typing import Any

import can

from brdct_hil.bus.busload import BusLoadReport, check_bus_load
from brdct_hil.bus.codec import BusCodec, DecodedFrame, default_dbc_path
from brdct_hil.bus.e2e import next_counter
from brdct_hil.bus.interfaces import EchoFilter, NodeConfig, echoes_own_frames
from brdct_hil.bus.runlog import RunLog
from brdct_hil.bus.timing import DeadlineTicker, StopFlag, TickStats
from brdct_hil.bus.writer import BackgroundWriter


#: Realtime: at a deadline, at most this many frames already waiting in the socket are read before the cycle starts
#: (bounded: a flood cannot hold the cycle). A cycle whose work used up the slack left no time to receive: the set that
#: arrived meanwhile was not read, a deadline fallback stood in for it, and with the work near the period every cycle
#: was a fallback while the frames piled up (an in-process run on a 2-core host: 13-106 of 150 sets triggered).
#: Not after a missed period (a stall of the controller): there a set read at once triggered a cycle whose tick does not
#: count the missed deadlines, and the core fell behind the clock for good (a review: -3.2 steps after one 5 ms stall).
RT_DRAIN_FRAMES = 16


def can_frame(frame_id: int, data: bytes, extended: bool = False, fd: bool = False) -> can.Message:
    """A frame to send, stamped with the wall clock when it is handed over."""
    return can.Message(arbitration_id=frame_id, data=data, is_extended_id=extended, is_fd=fd, timestamp=time.time())


class FrameEncoder:
    """The frames ``names`` one node sends: DBC encoding with the node's own E2E counters.

    Each frame's counter starts at 0 and advances by one (modulo the E2E counter range) per
    frame sent without an explicit counter; lockstep frames carry their cycle's counter instead.
    """

    def __init__(self, codec: BusCodec, names: tuple[str, ...] | list[str]) -> None:
        self.codec = codec
        self.formats = {n: (codec.frame_id(n), codec.is_extended(n), codec.is_fd(n)) for n in names}  # the DBC's
        self.counters = dict.fromkeys(names, 0)

    def next_counter(self, name: str) -> int:
        """The counter of the next ``name`` frame (and advance it)."""
        c = self.counters[name]
        self.counters[name] = next_counter(c)
        return c

    def encode(self, name: str, signals: dict[str, float], counter: int | None = None) -> bytes:
        """Payload of ``name`` with ``counter`` (None: the frame's own next counter)."""
        return self.codec.encode(name, signals, self.next_counter(name) if counter is None else counter)

    def message(self, name: str, data: bytes) -> can.Message:
        """``data`` as the frame ``name`` (ID, ID format and CAN FD flag as the DBC gives them)."""
        fid, extended, fd = self.formats[name]
        return can_frame(fid, data, extended, fd)


def checked_codec(node: NodeConfig, codec: BusCodec | None = None) -> tuple[BusCodec, BusLoadReport]:
    """The node's DBC codec and its bus load; a load above the configured limit is refused."""
    codec = codec or BusCodec(node.dbc or default_dbc_path())
    return codec, check_bus_load(codec, node.bus.bitrate, limit_percent=node.timing.busload_limit_percent)


class BusNode:
    """Config, bus, output folder, stop flag, clock and DBC codec of one node, and its machinery.

    Construction refuses a configuration whose bus load exceeds the configured limit
    (:func:`~brdct_hil.bus.busload.check_bus_load`), before anything is sent.

    Hooks a node overrides: :meth:`_open_outputs` / :meth:`_close_outputs` (its own files),
    :meth:`_before_close` (the last frames), :meth:`_rx_dropped` (a frame the node never sees),
    :meth:`rx_stats` and :meth:`result`, the parts of the lockstep loop (:meth:`_ls_running`,
    :meth:`_ls_wait_s`, :meth:`_ls_time_s`, :meth:`_ls_after`) and those of the realtime loop: :meth:`_rt_begin`, :meth:`_rt_running`, :meth:`_cycle_due`,
    :meth:`_rx_time_s`, :meth:`_rt_tick`, :meth:`_rt_cycle`, :meth:`_on_runaway`,
    :meth:`_rt_after_cycle`, :meth:`_rt_end`.
    """

    #: the writer thread's name and the node's run-log file prefix
    NAME = "node"
    RUNLOG_PREFIX = ""
    #: the statistics file written at close
    STATS_FILE = "rx_stats.json"
    #: the realtime loop's tick [s] (the node's cycle), set by the node
    tick_s: float

    def __init__(
        self,
        node: NodeConfig,
        bus: can.BusABC,
        out_dir: str | Path,
        *,
        codec: BusCodec | None = None,
        stop: StopFlag | None = None,
        clock: Any = time.monotonic,
        rt: Any = None,
    ) -> None:
        self.node = node
        self.bus = bus
        self.out_dir = Path(out_dir)
        self.stop = stop if stop is not None else StopFlag()
        self.clock = clock
        self.codec, self.busload = checked_codec(node, codec)
        self.rt: Any = rt  # the process's RealtimeSession (brdct_hil.nodes.realtime), applied by the front
        self.realtime_fault: str | None = None  # why the realtime self-check dropped the loop to SCHED_OTHER
        self.lockstep = node.timing.mode == "lockstep"
        self.echo = EchoFilter(echoes_own_frames(node.bus))
        self.frames_rx = 0
        self.frames_tx = 0
        self.done = False
        self.end_reason = "running"
        self.ticker: DeadlineTicker | None = None
        self.runlog: RunLog | None = None
        self.writer = BackgroundWriter(self.NAME, inline=True)  # replaced at open(): a writer thread in realtime
        self._open = False
        self._t0 = 0.0

    # -- lifecycle --------------------------------------------------------------------------

    def __enter__(self) -> Any:
        self.open()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()

    def open(self) -> None:
        """Output folder, writer (a thread in realtime, inline in lockstep), run log, the node's files."""
        if self._open:
            return
        self._open = True
        self.out_dir.mkdir(parents=True, exist_ok=True)
        rl = self.node.runlog
        # run log, decoded CSV and rows: off the hot path in realtime (writer thread), in order and at once in lockstep
        self.writer = BackgroundWriter(self.NAME, capacity=rl.writer_queue, inline=self.lockstep)
        if rl.enabled and self._keeps_runlog():
            self.runlog = RunLog(self.out_dir, self.codec, name=f"{self.RUNLOG_PREFIX}{rl.name}", fmt=rl.format,
                                 decoded_csv=rl.decoded_csv, channel=str(self.node.bus.channel),
                                 decode_at_close=not self.lockstep)  # fmt: skip
        self._open_outputs()
        self._t0 = self.clock()

    def close(self) -> None:
        """The node's last frames, then every queued record written, the statistics file, the files closed."""
        if not self._open:
            return
        self._open = False
        try:
            self._before_close()
        finally:
            self.writer.close()  # every queued frame and row written before the files close
            try:
                (self.out_dir / self.STATS_FILE).write_text(json.dumps(self.rx_stats(), indent=2) + "\n", encoding="utf-8")
            finally:
                self._close_outputs()
                if self.runlog is not None:
                    self.runlog.close()

    def _keeps_runlog(self) -> bool:
        return True

    def _open_outputs(self) -> None:
        """The node's own output files (after the run log, before the start time is taken)."""

    def _close_outputs(self) -> None:
        """Close the node's own output files."""

    def _before_close(self) -> None:
        """The node's last frames, before the writer drains."""

    @staticmethod
    def _open_csv(path: Path, columns: tuple[str, ...]) -> tuple[Any, Any]:
        """A CSV file with its header row written: (file, csv writer)."""
        f = open(path, "w", newline="", encoding="utf-8")  # noqa: SIM115 - closed by _close_outputs
        w = csv.writer(f, lineterminator="\n")
        w.writerow(columns)
        return f, w

    # -- frames -----------------------------------------------------------------------------

    def _accept(self, msg: can.Message) -> DecodedFrame | None:
        """A received frame decoded and counted (run log), or None: the node's own echo, or dropped."""
        if self.echo.is_echo(msg):
            return None
        dec = self.codec.decode_message(msg)  # keyed by (ID, ID format); remote/CAN FD/error frames told apart
        if self._rx_dropped(dec):
            return None
        self.frames_rx += 1
        if self.runlog is not None:
            self.writer.put(self.runlog.rx, msg, dec)
        return dec

    def _rx_dropped(self, dec: DecodedFrame) -> bool:
        """True for a frame the node never sees (a fault injected on its receive side)."""
        return False

    def _sent(self, msg: can.Message) -> None:
        """A frame the bus took: remembered for the echo filter, counted, run-logged."""
        self.echo.sent(msg)
        self.frames_tx += 1
        if self.runlog is not None:
            self.writer.put(self.runlog.tx, msg)

    # -- loops ------------------------------------------------------------------------------

    def run(self) -> Any:
        """Blocking loop in the configured timing mode until done (or stopped); the node's result."""
        self.open()
        if self.lockstep:
            self._run_lockstep()
        else:
            self._run_realtime()
        self._after_run()
        return self.result()

    def _after_run(self) -> None:
        """After the loop, before the result."""

    def _run_lockstep(self) -> None:
        """Frame by frame: wait for the next frame (at most :meth:`_ls_wait_s`), hand it over at the simulated
        time :meth:`_ls_time_s`, then let the node act (:meth:`_ls_after`); while :meth:`_ls_running`."""
        recv = self.bus.recv
        while self._ls_running():
            msg = recv(self._ls_wait_s())
            if msg is not None:
                self.receive(msg, self._ls_time_s())
            self._ls_after(msg)

    def _ls_running(self) -> bool:
        """Checked before each wait (a node may act here: a heartbeat, its end)."""
        return not self.done

    def _ls_wait_s(self) -> float:
        raise NotImplementedError

    def _ls_time_s(self) -> float:
        """The simulated time [s] a frame received now is judged at."""
        raise NotImplementedError

    def _ls_after(self, msg: can.Message | None) -> None:
        """After each wait, with the frame received (None: none came)."""

    def _run_realtime(self) -> None:
        """Absolute-deadline ticks at :attr:`tick_s`: receive until the deadline (or until a cycle is
        due), one cycle, the realtime self-check; until :meth:`_rt_running` or :meth:`_rt_after_cycle` ends it."""
        gc.collect()
        gc.freeze()  # set-up objects out of the collector's way: shorter pauses in the loop
        if self.rt is not None:  # RLIMIT_RTTIME counts from here, not the set-up's CPU before it; before the ticker
            self.rt.enter_loop()  # starts (a sleep after it let a set trigger the very first cycle instead of its deadline)
        ticker = self.ticker = DeadlineTicker(self.tick_s, clock=self.clock)
        ticker.start()
        t0 = ticker.t0
        self._rt_begin(t0)  # (reads what is queued, at most 50 ms of it: none of that blocks)
        recv, clock = self.bus.recv, self.clock
        try:
            while self._rt_running():
                while (left := ticker.remaining()) > 0 and not self._cycle_due():
                    msg = recv(left)
                    if msg is not None:
                        self.receive(msg, self._rx_time_s(msg, t0))
                # the deadline: frames already queued are read before the cycle -- unless a whole period was missed
                # (a stall: the fallback's tick counts the missed deadlines; a set read here would trigger instead)
                for _ in range(RT_DRAIN_FRAMES if ticker.remaining() > -ticker.period_s else 0):
                    if self._cycle_due() or (msg := recv(0.0)) is None:
                        break
                    self.receive(msg, self._rx_time_s(msg, t0))
                n = self._rt_tick(ticker)
                wake = clock()
                self._rt_cycle(n, wake - t0)
                ticker.end_cycle()
                reason = self.realtime_check(clock() - wake, ticker.remaining(), n)
                if reason is not None:
                    self._on_runaway(n, reason)
                if self._rt_after_cycle(n):
                    break
        finally:
            if self.rt is not None:  # also when the loop raised (a silent bench: ServiceError)
                self.rt.leave_loop()  # the shutdown (writer drain, run-log decode) at normal priority
        self._rt_end()

    def receive(self, msg: can.Message, t_s: float) -> None:
        raise NotImplementedError

    def _rt_begin(self, t0: float) -> None:
        """The ticker started at monotonic ``t0``, before the first cycle."""

    def _rt_running(self) -> bool:
        """Checked before each realtime cycle."""
        return True

    def _cycle_due(self) -> bool:
        """True when the next cycle may start before its deadline (an event-triggered cycle)."""
        return False

    def _rx_time_s(self, msg: can.Message, t0: float) -> float:
        """The loop time [s] a frame received in the realtime loop is judged at: now."""
        return self.clock() - t0

    def _rt_tick(self, ticker: DeadlineTicker) -> int:
        """The deadline reached (or a due cycle started early): the cycle number."""
        return ticker.tick()

    def _rt_cycle(self, n: int, now_s: float) -> None:
        """Realtime cycle ``n``, woken at loop time ``now_s``."""
        raise NotImplementedError

    def _on_runaway(self, n: int, reason: str) -> None:
        """The realtime self-check dropped the process to SCHED_OTHER in cycle ``n``: the node goes safe."""

    def _rt_after_cycle(self, n: int) -> bool:
        """After cycle ``n`` and its self-check; True ends the loop."""
        return False

    def _rt_end(self) -> None:
        """The realtime loop ended."""

    def _end(self, reason: str) -> None:
        """The node is done, for ``reason`` (the first reason stays)."""
        if not self.done:
            self.done = True
            self.end_reason = reason

    def realtime_check(self, work_s: float, slack_s: float, n: int) -> str | None:
        """Per-cycle realtime self-check: the reason once a cycle ran away (reported once), else None.

        A cycle whose work exceeded ``realtime.runaway_ms`` (or a SIGXCPU from ``RLIMIT_RTTIME``)
        has dropped the process to SCHED_OTHER; the node turns it into a fault. Every 10th cycle
        with slack is a garbage-collector safe point.
        """
        rt = self.rt
        if rt is None or not rt.cfg.enabled:
            return None
        rt.end_cycle(work_s)
        if rt.runaway is not None and self.realtime_fault is None:
            self.realtime_fault = rt.runaway
            return rt.runaway
        if n % 10 == 0:
            rt.safe_point(slack_s)
        return None

    # -- results ----------------------------------------------------------------------------

    def _frame_stats(self) -> dict[str, Any]:
        return {"frames_received": self.frames_rx, "frames_sent": self.frames_tx, "echoes_dropped": self.echo.echoes}

    def _output_stats(self) -> dict[str, Any]:
        """Run log summary (once every frame handed to the writer is counted) and the writer's statistics."""
        doc: dict[str, Any] = {}
        if self.runlog is not None:
            self.writer.sync()  # every frame handed to the writer counted before the summary
            doc["runlog"] = self.runlog.summary()
        doc["writer"] = self.writer.stats()
        return doc

    def _realtime_stats(self) -> dict[str, Any] | None:
        rt = self.rt
        if rt is None:
            return None
        return {**rt.report.as_dict(), "runaway": self.realtime_fault, "gc_collections": rt.gc_collections}

    def rx_stats(self) -> dict[str, Any]:
        raise NotImplementedError

    def result(self) -> Any:
        raise NotImplementedError

    def timing_stats(self) -> TickStats | None:
        return None if self.ticker is None else self.ticker.stats()

    def timing(self) -> dict[str, Any] | None:
        """The realtime ticker's statistics (None in lockstep: no ticker)."""
        ts = self.timing_stats()
        return None if ts is None else ts.as_dict()

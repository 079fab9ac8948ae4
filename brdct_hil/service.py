"""The controller service: rx -> state -> core -> gate -> tx, on a CAN bus.

:class:`ControllerService` is a bus node. Every received frame goes through :meth:`~ControllerService.receive`
(echo filter, decode with :class:`~brdct_hil.bus.codec.BusCodec`, run log, :class:`~brdct_hil.bus.freshness.RxMonitor`,
supervisor requests). Each controller cycle is :meth:`~ControllerService.cycle`, the one screen
that shows the loop::

    rx-check  ->  state (Measurement)  ->  core (ShiftController.step)  ->  gate  ->  tx

The rx-check and gate stages are the safety layer (:class:`brdct_hil.safety.SafetyLayer`,
``config/safety.yaml``): RX checks (E2E, freshness, plausibility, stuck-at, hold-last-value
bound) and the fault state machine in :meth:`~ControllerService.rx_check`, the TX gate (limits,
rates, tie-up guard) or the ordered safe ramp in :meth:`~ControllerService.gate`; every frame
leaves through the safety layer's sender (TX allow-list, bounded retries, failures counted).
SocketCAN error frames feed its bus health (bus-off, error passive).

Arming: the service commands the safe values (``CtrlMode`` safe) until the supervisor has
requested ``run`` and every input is usable; then it runs the core each cycle (``CtrlMode``
armed in realtime, lockstep in lockstep). A fault, or a supervisor ``stop``, aborts the shift and
latches: PMSM torque ramps to zero first, then the actuators to their safe force (sent live),
then ``CtrlMode`` safe; only a supervisor reset after the inputs were fresh for
``safe_state.rearm_fresh_s`` builds a fresh core and allows arming again. With
``service.exit_on_stop`` a stop also ends the service normally (the soft-HIL scenario end).

Timing (:mod:`brdct_hil.bus.timing`):

* ``realtime``: absolute-deadline ticks at the controller period on the monotonic clock;
  between deadlines the loop receives frames as they come (so each signal's freshest sample
  is used), overruns are counted. Freshness is judged in real time.
* ``lockstep``: a cycle runs when the sensor set of cycle ``k`` is complete (all three 1 ms
  frames accepted with counter ``k mod 16``); CTRL_STATUS (every 10th cycle, before the
  command) and CTRL_CMD carry that cycle. Time is ``k * period`` (simulated) for the core and
  for freshness, so a run is exactly reproducible. Before the first set the service sends a
  CTRL_STATUS heartbeat every 10 ms of wall time, which tells the bench it is there.

Per cycle the service writes one row of ``ctrl_trace.csv`` (the controller's view, joined
with the bench's truth by ``softhil``); at the end ``rx_stats.json``.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import can

from brdct_hil.bus import contract
from brdct_hil.bus.codec import BusCodec, FrameStatus
from brdct_hil.bus.contract import BenchState, CtrlMode, FaultBit, ModeRequest, ShiftRequest
from brdct_hil.bus.e2e import COUNTER_MODULO, counter_delta, counter_of
from brdct_hil.bus.freshness import RxMonitor
from brdct_hil.bus.measure import MEASUREMENT_FRAMES, command_signals
from brdct_hil.bus.interfaces import NodeConfig, bus_label
from brdct_hil.bus.node import BusNode, FrameEncoder, checked_codec
from brdct_hil.bus.rxqueue import RxQueue, bus_socket
from brdct_hil.bus.timing import TAIL_QS, CycleCount, DeadlineTicker, LockstepSet, StopFlag, percentiles, received_at
from brdct_hil.control.controller import Command, Measurement, ShiftController
from brdct_hil.control.design import FeedbackDesign, design_feedback
from brdct_hil.control.shift import Phase
from brdct_hil.control.tare import TareResult, describe_tare
from brdct_hil.errors import ConfigError, UserError
from brdct_hil.params import ControllerConfig, load_controller
from brdct_hil.safety import CyclePlan, SafetyLayer, SafetyState, core_waits_for_bench, error_frame_of
from brdct_hil.safety.config import SafetyParams, load_safety

__all__ = ["CTRL_TRACE_COLUMNS", "REQUIRED_INPUTS", "ControllerService", "ServiceError", "ServiceResult", "ServiceSetup"]

#: Frames the core needs every cycle (the placeholder safety: any invalid -> abort + safe).
REQUIRED_INPUTS = MEASUREMENT_FRAMES  # the sensor set and the status frame

#: Columns of ``ctrl_trace.csv``: cycle, times, service state, commands sent, the core's view,
#: and the measurement it used (``m_*``, NaN while inputs are invalid).
CTRL_TRACE_COLUMNS = (
    "k", "t_s", "mono_s", "armed", "ctrl_mode", "fault_bits", "phase",
    "t_ps_cmd_nm", "force1_cmd_n", "force2_cmd_n",
    "slip_ref_rad_s", "t_d_ref_nm", "t_v_hat_nm", "d_hat_n", "mu_hat", "t_c2_req_nm", "e_ps_hat_nm",
    "m_w_ps_rad_s", "m_w_c1_rad_s", "m_w_c2_rad_s", "m_w_v_rad_s", "m_theta1_rad", "m_force1_n",
    "m_theta2_rad", "m_force2_n", "m_t_ps_nm", "m_t_d_nm",
)  # fmt: skip

_NAN = float("nan")

LOG = logging.getLogger(__name__)

#: Realtime: sets with frames still missing that are kept (by counter); an older incomplete one is dropped.
_PENDING_SETS = 4

#: Armed cycles held on the first-gear command for a bench still in INIT after which it is said as a warning (1 s).
_BENCH_INIT_WARN_CYCLES = 1000

#: Realtime: a complete set that arrived less than this after the set of the last triggered cycle was queued right
#: behind it (a burst), see ``ControllerService._set_done``. Chosen with ``late_window_s`` over the cases of
#: benchmarks/event_cycle.py and three reviews' (0.05-0.1 ms apart: a very late set and the next on time; queued sets on
#: udp_multicast or a virtual bus come microseconds apart). On a CAN bus at 1 Mbit/s a set takes ~0.35 ms on the
#: wire, so queued sets come further apart: there one counts as a period of its own unless a fallback stood in for it.
_QUEUED_S = 7e-5

#: Realtime: the on-time phase of the bench's sets (``ControllerService._uncovered``) moves by at most this fraction
#: of a period per triggered cycle, later (a lasting shift of the bench's phase: 1e-2 follows 0.7 ms within 70 ms)
#: and earlier (one early set moves it 10 us, a bench clock 1 % fast is followed; crystals drift ~1e-4). Faster
#: than 1e-3: a lasting shift of 0.9-0.95 period then a counter jump was a false skip for 50-90 ms (a review) ...
_PHASE_CREEP = 1e-2
#: ... and a set earlier than the phase by up to this fraction of a period (jitter of the earliest) keeps its index.
_PHASE_EARLY = 0.1


#: Lockstep: how often the lost-frame and silent-bench checks run while frames keep arriving [s].
_PEER_CHECK_S = 0.05

class ServiceError(UserError):
    """The service cannot go on (peer silent, start-up timeout); one line, exit 2."""


@dataclass(frozen=True)
class ServiceResult:
    cycles: int
    armed_cycles: int
    phase: str
    fault_bits: int
    end_reason: str
    frames_rx: int
    frames_tx: int
    rx_stats: dict[str, Any]
    timing: dict[str, Any] | None
    failure: str | None = None  # why the shift did not succeed (exit code 1), None when it did
    core_fault: str | None = None  # the controller core's first fault (or exception), None when there was none
    core_raised: bool = False  # the core raised: the service took the bench to the safe state and ended
    writer_drops: int = 0  # run-log frames and trace rows the writer could not keep (queue full); reported, never silent
    sensor_tare: dict[str, Any] | None = None  # the core's first-gear sensor tare (controller.yaml tare); None when off
    bench_init_cycles: int = 0  # armed cycles the core was held on the first-gear command: the bench still said INIT

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def _reads(codec: BusCodec) -> list[tuple[int, bool]]:
    return [(codec.frame_id(n), codec.is_extended(n)) for n in (*REQUIRED_INPUTS, "SUPERVISOR_REQ")]


@dataclass(frozen=True)
class ServiceSetup:
    """What a :class:`ControllerService` is built from, loaded and checked before its bus opens
    (:meth:`ControllerService.setup`): controller config, feedback design, DBC codec (bus load
    checked) and safety parameters."""

    ctrl_cfg: ControllerConfig
    feedback: FeedbackDesign
    codec: BusCodec
    safety: SafetyParams

    def reads(self) -> list[tuple[int, bool]]:
        """(ID, extended) of every frame the service reads: the kernel filter on SocketCAN."""
        return _reads(self.codec)


class ControllerService(BusNode):
    """The controller node on ``bus`` (opened by the caller, e.g. :func:`~brdct_hil.bus.interfaces.open_bus`).

    Everything slow or refusable is loaded and checked by :meth:`setup` (one line, before a bus
    opens); a front builds the service from that setup once its bus is open.
    """

    NAME = "controller"

    @classmethod
    def setup(
        cls,
        node: NodeConfig,
        *,
        ctrl_cfg: ControllerConfig | None = None,
        feedback: FeedbackDesign | None = None,
        codec: BusCodec | None = None,
        safety: SafetyParams | None = None,
    ) -> ServiceSetup:
        """Load and check the configs, the DBC (bus load) and the feedback design; ConfigError / UserError."""
        codec = checked_codec(node, codec)[0]
        cfg = ctrl_cfg or load_controller(node.controller)
        if node.law is not None:
            cfg = replace(cfg, law=node.law)
        cmd_cycle = codec.cycle_time_s("CTRL_CMD")
        if abs(cmd_cycle - cfg.sample_time_s) > 1e-9:
            raise ConfigError(
                f"{node.controller}: sample_time_s {cfg.sample_time_s:g} s differs from the DBC's CTRL_CMD cycle {cmd_cycle:g} s"
            )
        design = feedback or design_feedback(cfg)
        params = safety or load_safety(node.path("safety"))
        ShiftController(cfg, design)  # designs the core's estimator now (the DARE; cached for every core of this process)
        return ServiceSetup(cfg, design, codec, params)

    def __init__(
        self,
        node: NodeConfig,
        bus: can.BusABC,
        out_dir: str | Path,
        *,
        ctrl_cfg: ControllerConfig | None = None,
        feedback: FeedbackDesign | None = None,
        codec: BusCodec | None = None,
        stop: StopFlag | None = None,
        clock: Any = time.monotonic,
        safety: SafetyParams | None = None,
        setup: ServiceSetup | None = None,
        rt: Any = None,
    ) -> None:
        setup = setup or self.setup(node, ctrl_cfg=ctrl_cfg, feedback=feedback, codec=codec, safety=safety)
        super().__init__(node, bus, out_dir, codec=setup.codec, stop=stop, clock=clock, rt=rt)
        cfg = self.cfg = setup.ctrl_cfg
        self.dt = self.tick_s = cfg.sample_time_s
        self.status_every = max(1, round(self.codec.cycle_time_s("CTRL_STATUS") / self.dt))
        self.design = setup.feedback
        self.ctrl = ShiftController(cfg, self.design)
        self.safety = SafetyLayer(self.codec, setup.safety, cfg, e2e=node.rx)  # E2E/freshness: the node config's rx
        self.monitor: RxMonitor = self.safety.rx.monitor  # E2E/freshness statistics (rx_stats.json)
        self.sender = self.safety.sender(lambda msg: self.bus.send(msg))
        self.sensor_set = LockstepSet(contract.SENSOR_SET)
        self.cycles = CycleCount()
        self.encoder = FrameEncoder(self.codec, ("CTRL_CMD", "CTRL_STATUS"))
        # service state (armed / fault: the safety layer's state machine)
        self.events = 0  # reasons and rejections since the last CTRL_STATUS
        self._live = False  # CTRL_CMD of this cycle carries live values (armed or the safe ramp)
        self.send_errors = 0
        self.run_requested = False
        self.stop_requested = False
        self._reset_requested = False
        self._last_shift_req: int | None = None
        self._last_reset = 0
        self.phase = Phase.FIRST_GEAR
        self.k = -1
        self.armed_cycles = 0
        self.bench_init_cycles = 0
        self._init_after_run_said = False
        self.core_fault: str | None = None
        self.core_raised = False
        self._tare_seen: object = None  # the core's SensorTare whose frozen result was logged (a reset makes a new one)
        self._last_bench_mono: float | None = None
        self._last_valid_bench_mono: float | None = None  # the last bench frame that passed E2E
        self._peer_checked_mono = 0.0
        self._overflow_said: float | None = None  # when a receive-queue overflow was last logged
        self._last_idle_hb: float | None = None
        self._idle_leak_t: float | None = None
        # realtime: the sensor-set frames accepted, by E2E counter, until their set is complete; and when it completed
        self._pending: dict[int, tuple[float, set[str]]] = {}  # counter -> (its first frame's arrival, names)
        self._owed = 0  # deadline fallbacks since the last complete set (each stood in for one set)
        self._trig_behind = False  # the last triggered set was one fallbacks had stood in for (it came past the window)
        self._fallback_mono = 0.0  # when the last one started (monotonic)
        self._set_counter: int | None = None  # counter of the last complete set
        self._trig_counter = 0  # counter of the set that makes the next cycle due (with _set_mono)
        self._anchor: tuple[int, int] | None = None  # the last triggered cycle's set: its counter, the ticker's n after it
        self._phase = math.inf  # on-time arrival of the set of cycle index 0 [s, monotonic]: see _uncovered
        self._status_block: int | None = None  # k // status_every of the last CTRL_STATUS sent (None: none yet)
        self._peer_block = -1  # n // 100 of the last peer check
        self.lost_periods = 0  # bench periods with neither a set nor a fallback of their own (see _uncovered)
        self.late_sets = 0  # realtime: complete sets that started no cycle (a period a cycle already ran for)
        self.late_window_s = 0.9 * max(0.0, self.dt - node.timing.fallback_s)  # see _set_done
        self._set_mono: float | None = None  # monotonic time the last frame of the set was received
        self._set_stamp: float | None = None  # its receive timestamp (SocketCAN / udp: the kernel's, wall clock)
        self.wall_clock = time.time  # the clock receive timestamps are on (a test with a fake monotonic clock fakes it too)
        self._set_arrival = -math.inf  # that timestamp on the monotonic clock: the event a triggered cycle is late against
        self._rx_tx: list[float] = []  # last set frame received -> CTRL_CMD handed to the socket [s]
        self._rx_tx_kernel: list[float] = []  # the same from the kernel's receive timestamp [s]
        self._cmd_mono = self._cmd_wall = 0.0  # when the last frame was handed to the socket
        self.fallbacks = 0  # event-triggered realtime: cycles run on the deadline (set incomplete, last values held)
        self._triggered = False  # realtime: the current cycle started on a complete sensor set (not the deadline)
        self.rxq = RxQueue(None)  # the receive socket's buffer and kernel drop count (set at open)
        self.lost_frame: str | None = None  # lockstep: the lost frame and its cause, once detected
        self._set_progress: float | None = None  # lockstep: wall time a frame of the pending set last came
        self._trace_file: Any = None
        self._trace: Any = None

    # -- lifecycle (the base's hooks) --------------------------------------------------------

    def _open_outputs(self) -> None:
        if self.node.service.trace:
            self._trace_file, self._trace = self._open_csv(self.out_dir / "ctrl_trace.csv", CTRL_TRACE_COLUMNS)
        self.rxq = RxQueue(bus_socket(self.bus), self.node.bus.receive_buffer_bytes)

    def reads(self) -> list[tuple[int, bool]]:
        """(ID, extended) of every frame this node reads: the kernel filter on SocketCAN."""
        return _reads(self.codec)

    def flush(self) -> None:
        """Hand the trace and the run log to the OS (queued behind every record before it)."""
        self.writer.put(self._flush_files)

    def _flush_files(self) -> None:
        if self._trace_file is not None:
            self._trace_file.flush()
        if self.runlog is not None:
            self.runlog.flush()

    def _before_close(self) -> None:
        """Leave the bench safe at close (final safe command + status)."""
        if self.armed:
            self._abort_now(self.k * self.dt if self.k >= 0 else 0.0, FaultBit.SUPERVISOR_STOP, "service closed")
        self._send_safe_final()

    def _close_outputs(self) -> None:
        if self._trace_file is not None:
            self._trace_file.close()

    # -- rx ---------------------------------------------------------------------------------

    def receive(self, msg: can.Message, t_s: float) -> None:
        """One received frame at (monotonic or simulated) time ``t_s``."""
        dec = self._accept(msg)  # echo filter, decode, counted, run log
        if dec is None:
            return
        if dec.status is FrameStatus.ERROR_FRAME:  # SocketCAN error frame: bus health (bus-off, error passive)
            self.safety.receive_error_frame(error_frame_of(msg), t_s)  # type: ignore[arg-type]
            return
        bench = dec.name is not None and dec.name in contract.SENSOR_SET or dec.name == "BENCH_STATUS"
        if bench:
            self._last_bench_mono = self._arrival_mono(msg)
        # lockstep: the receive stamp too (a foreign node's rate is judged per cycle or per wall second, the longer)
        if not self.safety.receive(dec, t_s, msg.timestamp if self.lockstep else None):  # E2E failed: counted, in CTRL_STATUS
            return
        name = dec.name
        if bench:
            self._last_valid_bench_mono = self._last_bench_mono  # a flood's frames on the bench's IDs fail E2E: no sign of life
        if name == "SUPERVISOR_REQ":
            self._supervisor(dec.signals)
        elif not self.lockstep:
            if name in self.sensor_set.names:
                self._set_frame(name, dec.counter, msg.timestamp, t_s + self._t0)  # type: ignore[arg-type]
        elif self.lockstep and (name in self.sensor_set.names) and self._note_set_frame() and self.sensor_set.add(name, dec.counter):  # type: ignore[arg-type]
            k = self.cycles.advance(dec.counter)  # type: ignore[arg-type]
            self.cycle(k * self.dt, k)
            if self.node.service.max_duration_s is not None and k * self.dt >= self.node.service.max_duration_s:
                self._end("max_duration_s reached")

    def _set_frame(self, name: str, counter: int, stamp: float, arrival_mono: float) -> None:
        """Realtime: a sensor frame (E2E-accepted: a new counter of its message) towards the set of its counter.

        A complete set (:meth:`_set_done`) starts a cycle or is the latest values of a period a cycle already ran
        for. Frames group by counter whatever the fallbacks do; a set with a frame missing stays pending until a
        newer one completes or it is a period old (then a frame with its counter starts it anew).
        """
        pending = self._pending
        entry = pending.get(counter)
        if entry is None or arrival_mono - entry[0] > self.dt:
            entry = pending[counter] = (arrival_mono, set())
            if len(pending) > _PENDING_SETS:
                del pending[next(iter(pending))]
        names = entry[1]
        names.add(name)
        if len(names) < len(self.sensor_set.names):
            return
        for c in [c for c in pending if c == counter or counter_delta(counter, c) < COUNTER_MODULO // 2]:
            del pending[c]  # this set and any older one still incomplete
        self._set_done(counter, stamp, arrival_mono)

    def _set_done(self, counter: int, stamp: float, arrival_mono: float) -> None:
        """Realtime: a complete sensor set with ``counter``, its last frame arrived at ``arrival_mono``.

        It is the latest values of a period a cycle already ran for (``late_sets``; it re-anchors the fallback
        deadline on its arrival, so the deadline follows a lasting shift of the sets' phase), never another
        trigger, when

        * deadline fallbacks stood in for it: fallbacks ran since the last complete set (each stands in for one
          set, and so does each deadline a late wake skipped), at least as many as this set's counter is past that
          one's (a lost set between: 2), and it arrived less than ``late_window_s``
          (``0.9 (period - fallback_s)``: before the next period's set is due, with a margin for jitter) after
          the last fallback started (a set the controller read late arrived before it) -- a late set, a late
          burst's, or the first after a bench stall;
        * or it arrived less than ``_QUEUED_S`` after the set of the last triggered cycle (queued right behind it),
          or -- when that set was itself one fallbacks had stood in for by the counters (it came past the window) --
          less than ``late_window_s`` after it and in the same period of the sets' on-time phase (:meth:`_slot`): a set
          catching up behind a very late one (set k 1.2 ms late started period k + 1's cycle, set k + 1 0.3 ms late
          came 0.1 ms after it and ran a second core step until 2026-12-16). Without that condition (a first form,
          broken by a review) the end of a lasting later shift of the bench's phase lost a step for good: the phase
          had crept after the shift, the first on-time set fell into its predecessor's period. The window alone
          lost a step when the last triggered set was late but in its own period; the phase alone counted false
          lost periods under jitter.

        Otherwise it starts a cycle. All on arrival times (the receive stamps), never on when a frame was read.
        One core step per bench period.

        This replaced a rule on the counter the next cycle expected, which every fallback advanced: a bench that
        stalled for two periods (mod 16) and went on with its counters one per set sent (the virtual bench does;
        a restart can land there too) sent sets two behind it for good, neither for the next cycle nor the
        covered period's late set -- no set triggered again, a fallback every period (2545 in a 60 s benchmark
        run); sets late by one to two periods, or three behind, started a second cycle within 0.05 ms (a
        review). A rule on time alone (a set within 0.25 ms of any cycle is a value) ran three cycles in
        one period for a late set followed by a nearly on-time one, and lost steps when the cycle's own work or
        a stall of the controller delayed the reading (a second review).
        """
        last, self._set_counter = self._set_counter, counter
        ticker = self.ticker if self.node.timing.trigger == "sensor_set" else None  # (deadline trigger: a fixed grid)
        fallback_s = self.node.timing.fallback_s
        step = 1 if last is None else counter_delta(counter, last)  # periods since the last complete set (a lost one: 2)
        behind = last is not None and 0 < step <= self._owed  # by the counters, fallbacks stood in for it
        stood_in = behind and arrival_mono - self._fallback_mono < self.late_window_s
        gap = arrival_mono - self._set_arrival  # (to the set of the last triggered cycle)
        queued = gap < _QUEUED_S or (self._trig_behind and gap < self.late_window_s
                                     and self._slot(arrival_mono) == self._slot(self._set_arrival))  # fmt: skip
        if ticker is not None and (stood_in or queued):
            self._owed = self._owed - step if stood_in else 0
            self.late_sets += 1
            if arrival_mono >= ticker.last_start:  # (one that waited while a cycle ran tells nothing of the phase)
                ticker.reanchor(arrival_mono, fallback_s)
            return
        self._owed = 0
        if self._set_mono is None:
            self._trig_counter, self._trig_behind = counter, behind
            self._set_complete(stamp, arrival_mono)

    def _slot(self, arrival_mono: float) -> float:
        """The period index an arrival has on the sets' on-time phase (sets up to ``1 - _PHASE_EARLY`` of a period late keep
        their period's); NaN before a phase was seen (never equal: no two sets share a slot then)."""
        ph = self._phase
        return math.floor((arrival_mono - ph) / self.dt + _PHASE_EARLY) if math.isfinite(ph) else math.nan

    def _note_set_frame(self) -> bool:
        self._set_progress = self._last_bench_mono  # this frame's arrival: the set's names are bench frames
        return True

    def _arrival_mono(self, msg: can.Message) -> float:
        """When ``msg`` reached the host, on the monotonic clock (from its receive stamp; the read time without one).

        Frames are read in the order they arrived, so the arrival of the frame read last bounds what can still
        be queued: the lost-set and silent-bench checks judge on it, not on when frames were read (a loop held
        up behind a backlog read a set frame late and called its partners lost while they were queued). A
        wall-clock step between a frame's stamp and its read shifts that frame's arrival by the step: at worst
        a spurious lost-set or silent-bench end, which is the safe reaction.
        """
        now = self.clock()
        ts = msg.timestamp
        if not ts:
            return now
        return min(now, now - (self.wall_clock() - ts))

    def _supervisor(self, sig: Any) -> None:
        shift = int(sig["ShiftRequest"])
        if shift == ShiftRequest.UPSHIFT_1_2 and self._last_shift_req != shift:
            self.ctrl.request_shift()
        self._last_shift_req = shift
        reset = int(sig["ResetRequest"])
        if reset and not self._last_reset:
            self._reset_requested = True
        self._last_reset = reset
        if int(sig["ModeRequest"]) == ModeRequest.RUN:
            self.run_requested = True
            self.stop_requested = False
        elif self.run_requested:  # stop after run
            self.run_requested = False
            self.stop_requested = True
            if self.lockstep:  # no further sensor set may come: act now
                if self.armed:
                    self._abort_now(self.k * self.dt, FaultBit.SUPERVISOR_STOP, "supervisor stop")
                if self.node.service.exit_on_stop:
                    self._end("supervisor stop")

    # -- one cycle --------------------------------------------------------------------------

    def cycle(self, t_s: float, k: int, t_rx: float | None = None) -> Command:
        """One controller cycle ``k`` at core time ``t_s`` (:meth:`rx_check`; freshness judged at ``t_rx``, default ``t_s``)."""
        self.k, t_chk = k, t_s if t_rx is None else t_rx
        plan = self.rx_check(t_chk, t_s)  # 1 RX checks + fault state machine (safety layer)
        m = self.measurement(plan)  # 2 state: only from usable frames (None when inputs are not usable)
        cmd = self.core(t_s, m, plan)  # 3 EH-DOB + law + shift logic, while armed
        cmd = self.gate(t_chk, cmd)  # 4 TX gate (limits, rates, tie-up) or the ordered safe ramp
        self.transmit(k, cmd)  # 5 CTRL_STATUS every 10 ms, CTRL_CMD
        self.record(k, t_s, m, cmd)
        return cmd

    def _set_complete(self, stamp: float, arrival_mono: float) -> None:
        """The sensor set is complete: note when (monotonic), its last frame's receive timestamp (wall
        clock) and when that frame reached the host on the monotonic clock (:meth:`_rx_time_s`, the
        time ``receive`` was given)."""
        self._set_mono, self._set_stamp, self._set_arrival = self.clock(), stamp, arrival_mono

    def _latency(self) -> None:
        """Realtime, after a triggered cycle: rx -> tx (the last frame of its sensor set received -> CTRL_CMD
        handed to the socket)."""
        if self._set_mono is None:
            return
        if len(self._rx_tx) < 1_000_000:
            self._rx_tx.append(self._cmd_mono - self._set_mono)  # type: ignore[operator]
            if self._set_stamp:
                self._rx_tx_kernel.append(self._cmd_wall - self._set_stamp)
        self._set_mono = self._set_stamp = None

    def rx_check(self, t_s: float, sample_t_s: float | None = None) -> CyclePlan:
        """The safety layer's verdict at ``t_s``: usable inputs, faults, arming, reset (see :mod:`brdct_hil.safety`);
        the Measurement stamped ``sample_t_s``, default ``t_s``.

        The core's clock is the cycle's sample time (realtime: ``k`` sample times, the deadline grid the sets are
        phase-locked to), never the wall time the cycle ran at: the estimator is discretised at the sample time,
        and a core on the wall clock had its phase timers, tare window and references on each cycle's wake jitter
        (a realtime shift without a single fallback then ran 10-15 % off the lockstep one; now it is the same).
        """
        # realtime: no first arming in the loop's first timing.arm_settle_s: its cold first cycles run late, and inputs
        # they judge fresh are stale a few ms later (two-process starts armed at 6-38 ms and tripped 2-7 ms after)
        settled = self.lockstep or self.armed or t_s >= self.node.timing.arm_settle_s
        plan = self.safety.begin_cycle(t_s, run=self.run_requested and not self.stop_requested and settled,
                                       reset=self._reset_requested, phase=self.ctrl.phase, sample_t_s=sample_t_s)  # fmt: skip
        self._reset_requested = False
        return plan

    def measurement(self, plan: CyclePlan) -> Measurement | None:
        """The Measurement of this cycle: built by the RX checks from usable frames only.

        Clutch-1 speed comes in the 10 ms BENCH_STATUS; between two of them it is carried
        forward with the 1 ms clutch-2 speed (both input shafts are geared to the output shaft:
        ``dw_c1 = (r1 rf1)/(r2 rf2) dw_c2``), so the core sees it fresh every cycle.
        """
        return plan.rx.measurement if plan.rx.ok else None

    def core(self, t_s: float, m: Measurement | None, plan: CyclePlan) -> Command | None:
        if self.core_raised and plan.state is not SafetyState.FAULT:  # the safe ramp is done: end
            self._end(f"controller core error: {self.core_fault}")
        if plan.reset:
            self._reset()
        if plan.abort:
            self._abort(t_s)
        if self.stop_requested and self.node.service.exit_on_stop:
            self._end("supervisor stop")
        if not plan.run_core or plan.measurement is None:
            return None
        if core_waits_for_bench(self.safety.rx, self.ctrl.phase, self.ctrl.samples):
            # armed, but the bench still holds its INIT point (it starts on the first armed CTRL_CMD): a core step on a
            # held sample fed the tare and the estimator one sample the lockstep run has not (10-15 % off lockstep)
            if self.bench_init_cycles == 0:
                LOG.info("armed at cycle %d; the bench reports INIT: the core holds the first-gear command until it runs", self.k)
            self.bench_init_cycles += 1
            if self.bench_init_cycles == _BENCH_INIT_WARN_CYCLES:  # (no bound: the bench decides when it runs)
                LOG.warning("armed for %d cycles and the bench still reports INIT: the shift waits until the bench runs",
                            self.bench_init_cycles)
            return self.ctrl.hold_command()
        if self.ctrl.samples and self.safety.rx.bench_state == BenchState.INIT and not self._init_after_run_said:
            self._init_after_run_said = True
            LOG.warning("cycle %d: the bench reports INIT after the core started; the core goes on (the bench decides "
                        "what it applies)", self.k)
        try:
            cmd = self.ctrl.step(plan.measurement)
        except Exception as exc:  # noqa: BLE001 - the core must never raise; if it does anyway, the bench goes safe
            LOG.debug("controller core raised", exc_info=True)
            self._on_core_failure(t_s, f"raised {type(exc).__name__}: {exc}", raised=True)
            return None
        if self.ctrl.fault is not None:
            self._on_core_failure(t_s, self.ctrl.fault)
        tare = self.ctrl.tare
        if tare is not None and tare.result is not None and tare is not self._tare_seen:
            self._tare_frozen(tare.result)
        return cmd

    def _tare_frozen(self, result: TareResult) -> None:
        """First gear ended: say what the core's sensor tare removed -- or, as a warning, why it removed nothing
        (readings beyond the drift class or not at rest: the shift then runs on the untared readings)."""
        self._tare_seen = self.ctrl.tare
        if result.applied:
            LOG.info("sensor tare: %s", describe_tare(result.as_dict()))
        else:
            LOG.warning("sensor tare not applied at cycle %d: %s; clutch 2's load cell and angle are used untared", self.k, result.reason)

    def _on_core_failure(self, t_s: float, reason: str, *, raised: bool = False) -> None:
        """The core failed (a core fault, or an exception): latch INTERNAL with the reason, abort the shift.

        The safety layer then ramps the bench to its safe state as for any fault. After an exception
        the core is not trusted again: the service ends once the safe state is reached.
        """
        if self.core_fault is None:
            self.core_fault = reason
        self.core_raised = self.core_raised or raised
        LOG.error("controller core %s at cycle %d: %s; the bench is taken to the safe state",
                  "raised" if raised else "fault", self.k, reason)
        self._abort_now(t_s, FaultBit.INTERNAL, f"controller core: {reason}")

    def gate(self, t_s: float, cmd: Command | None) -> Command:
        """TX gate on the core's command (armed), else the safe ramp / safe command; the values to send."""
        tx = self.safety.end_cycle(t_s, cmd)
        if tx.abort:
            self._abort(t_s)
        self._live = tx.live
        self.events |= tx.status_bits & ~tx.fault_bits
        if cmd is None:
            return Command(tx.t_ps_nm, tx.force1_n, tx.force2_n, self.ctrl.phase)
        return replace(cmd, t_ps_nm=tx.t_ps_nm, force1_n=tx.force1_n, force2_n=tx.force2_n, phase=self.ctrl.phase)

    def transmit(self, k: int, cmd: Command) -> None:
        self.phase = cmd.phase
        # when k enters a new block of status_every (not k % status_every == 0 alone: a skipped index -- a late
        # wake, a lost period -- must not skip the heartbeat, the bench times out on it); the first at a multiple
        block = k // self.status_every
        due = k % self.status_every == 0 if self._status_block is None else block != self._status_block
        if due:
            self._status_block = block
            self._send_status(k)
        mode = (CtrlMode.LOCKSTEP if self.lockstep else CtrlMode.ARMED) if self._live else CtrlMode.SAFE
        counter = counter_of(k) if self.lockstep else self.encoder.next_counter("CTRL_CMD")
        self._send("CTRL_CMD", command_signals(cmd, mode), counter)
        if self.armed:
            self.armed_cycles += 1

    def record(self, k: int, t_s: float, m: Measurement | None, cmd: Command) -> None:
        if self._trace is None:
            return
        mode = (CtrlMode.LOCKSTEP if self.lockstep else CtrlMode.ARMED) if self._live else CtrlMode.SAFE
        row = [
            k, t_s, self.clock(), int(self.armed), int(mode), self.fault, int(cmd.phase),
            cmd.t_ps_nm, cmd.force1_n, cmd.force2_n, cmd.slip_ref_rad_s, cmd.t_d_ref_nm,
            cmd.t_v_hat_nm, cmd.d_hat_n, cmd.mu_hat, cmd.t_c2_req_nm, cmd.e_ps_hat_nm,
        ]  # fmt: skip
        if m is None:
            row.extend([_NAN] * 10)
        else:
            row.extend((m.w_ps_rad_s, m.w_c1_rad_s, m.w_c2_rad_s, m.w_v_rad_s, m.theta1_rad, m.force1_n,
                        m.theta2_rad, m.force2_n, m.t_ps_nm, m.t_d_nm))  # fmt: skip
        self.writer.put(self._write_trace_row, row)

    def _write_trace_row(self, row: list[Any]) -> None:
        self._trace.writerow(row)  # csv writes str(float), which is repr(float): round-trip exact

    # -- state helpers ----------------------------------------------------------------------

    @property
    def armed(self) -> bool:
        """The core is live (the safety layer's state machine is ARMED)."""
        return self.safety.sm.armed

    @property
    def fault(self) -> int:
        """Latched FaultBit reasons (cleared by an accepted supervisor reset)."""
        return self.safety.sm.fault_bits

    def safe_command(self) -> Command:
        safe_n = self.safety.params.safe_state.safe_force_n
        return Command(0.0, safe_n, safe_n, self.ctrl.phase)

    def _abort(self, t_s: float) -> None:
        if self.ctrl.phase != Phase.ABORTED:
            self.ctrl.abort(t_s)
            self.flush()  # a fault: what led to it reaches the OS now

    def _abort_now(self, t_s: float, bits: int, reason: str) -> None:
        """A fault outside a cycle (stop between lockstep sets, shutdown): latch it and abort the shift."""
        self.safety.trip(t_s, bits, reason)
        self._abort(t_s)

    def _reset(self) -> None:
        """Reset accepted by the safety layer (inputs fresh long enough): a new core, disarmed until run."""
        self.ctrl = ShiftController(self.cfg, self.design)
        self._last_shift_req = None

    # -- tx ---------------------------------------------------------------------------------

    def _send(self, name: str, signals: dict[str, float], counter: int) -> None:
        msg = self.encoder.message(name, self.encoder.encode(name, signals, counter))
        res = self.sender.send(msg)  # allow-list, bounded retries of ENOBUFS; never raises
        self._cmd_mono, self._cmd_wall = self.clock(), self.wall_clock()
        if not res.ok:  # a comms fault for the bus health (consecutive failures fault), the frame is lost
            self.events |= FaultBit.BUS_ERROR
            self.send_errors += 1
            if self.send_errors == 1:
                LOG.warning("send failed on %s: %s", bus_label(self.node.bus), res.error)
            return
        self._sent(msg)

    def _send_status(self, k: int) -> None:
        self._send(
            "CTRL_STATUS",
            {"ShiftPhase": int(self.phase), "Armed": int(self.armed), "FaultBits": (self.fault | self.events) & 0xFFFF,
             "CycleCounter": max(k, 0) % 65536},
            self.encoder.next_counter("CTRL_STATUS"),
        )  # fmt: skip
        self.events = 0

    def _send_safe_final(self) -> None:
        cmd = self.safe_command()
        self.phase = cmd.phase
        self._send_status(self.k)
        counter = counter_of(self.k + 1) if self.lockstep else self.encoder.next_counter("CTRL_CMD")
        self._send("CTRL_CMD", command_signals(cmd, CtrlMode.SAFE), counter)  # safe_command: T_ps 0

    def idle_heartbeat(self) -> None:
        """Lockstep, before the first sensor set: CTRL_STATUS every 10 ms of wall time; the unknown-ID
        level leaks on wall time meanwhile (simulated time stands still until the first set: a
        foreign node's frames during a long wait for the bench -- 40 s in the TCG VM -- piled up
        at t = 0 and kept the controller from arming for the whole run, with no fault to say so)."""
        now = self.clock()
        if self._idle_leak_t is not None:
            self.safety.rx.leak_idle(now - self._idle_leak_t)
        self._idle_leak_t = now
        if self._last_idle_hb is None or now - self._last_idle_hb >= self.status_every * self.dt:
            self._last_idle_hb = now
            self._send_status(0)

    # -- loops ------------------------------------------------------------------------------

    def _check_peer(self, now: float | None = None) -> None:
        """The bench's sign of life and (lockstep) a lost set frame, judged at ``now``: the arrival time of the
        frame read last, or the current time when the receive queue is empty (default)."""
        now = self.clock() if now is None else now
        to = self.node.timeouts
        dropped = self.rxq.poll()
        if dropped:  # the kernel's receive queue overflowed: frames lost before we could read them
            self.events |= FaultBit.BUS_ERROR
            clock = self.clock()
            if self._overflow_said is None or clock - self._overflow_said >= 1.0:  # a line a second at most (checks every 50 ms)
                self._overflow_said = clock
                LOG.warning("brdct-hil run: warning: receive queue overflow on %s: %d frames dropped by the kernel so far "
                            "(buffer %s bytes)", bus_label(self.node.bus), self.rxq.drops, self.rxq.buffer_bytes)  # fmt: skip
        if self.lockstep and self._lost_set_frame(now):
            return
        if self._last_valid_bench_mono is None:
            if now - self._t0 > to.start_s:
                if self._last_bench_mono is None:
                    raise ServiceError(f"no frames from the bench within {to.start_s:g} s on {bus_label(self.node.bus)}")
                raise ServiceError(f"no valid frames from the bench within {to.start_s:g} s on {bus_label(self.node.bus)} "
                                   "(frames on its IDs came, every one refused by the E2E checks)")
        elif now - self._last_valid_bench_mono > to.idle_s:
            raise ServiceError(f"the bench went silent for {to.idle_s:g} s on {bus_label(self.node.bus)} (no E2E-valid frame; "
                               f"last cycle {self.k})")

    def _lost_set_frame(self, now: float) -> bool:
        """Lockstep: the pending sensor set stayed incomplete for ``timeouts.lockstep_reply_s``: a frame was lost.

        Reported with its cause (a receive-queue overflow the kernel counted, else not received at all), the
        shift aborted (RX_TIMEOUT), the service ended -- never a silent wait (the bench stops too: no reply).
        """
        pending = self.sensor_set.have
        if len(pending) == len(self.sensor_set.names):  # the last set was complete (its cycle ran): nothing pending
            return False
        if not pending or self._set_progress is None or now - self._set_progress <= self.node.timeouts.lockstep_reply_s:
            return False
        missing = sorted(self.sensor_set.names - pending)
        k = self.cycles.next
        msgs = self.monitor.stats().messages
        refused = {n: (m.bad_crc, m.bad_counter, m.bad_dlc) for n in missing if (m := msgs.get(n)) is not None}
        if self.rxq.drops:
            cause = f"the receive queue overflowed ({self.rxq.drops} frames dropped by the kernel)"
        elif any(sum(v) for v in refused.values()):  # its frame came but failed E2E (a corrupted sender, an ID collision)
            cause = "received but refused by the E2E checks (so far: " + "; ".join(
                f"{n} {crc} bad CRC, {cnt} bad counter, {dlc} bad DLC" for n, (crc, cnt, dlc) in refused.items()) + ")"
        else:
            cause = "never received (lost on the bus or not sent)"
        reason = (f"lockstep: sensor set of cycle {k} incomplete for {now - self._set_progress:.2f} s: "
                  f"{', '.join(missing)} lost; cause: {cause}")  # fmt: skip
        LOG.error("brdct-hil run: error: %s", reason)
        self.lost_frame = reason
        self._abort_now(max(k, 0) * self.dt, FaultBit.RX_TIMEOUT, reason)
        self._end(reason)
        self._set_progress = None
        return True

    def poll(self) -> int:
        """Lockstep, cooperative: handle every pending frame (cycles run as sets complete); cycles run."""
        k0 = self.k
        if self.k < 0 and not self.done:
            self.idle_heartbeat()
        recv = self.bus.recv
        while not self.done and (msg := recv(0.0)) is not None:
            self.receive(msg, self._ls_time_s())
        return self.k - k0

    def run(self) -> ServiceResult:
        """Blocking loop in the configured timing mode until done, a stop signal or an error."""
        return super().run()  # type: ignore[no-any-return]

    def _after_run(self) -> None:
        if self.stop and not self.done:
            self._end(f"stopped by {self.stop.reason}")

    # lockstep (the base's loop): cycles run as sensor sets complete; a heartbeat until the first

    def _ls_running(self) -> bool:
        if self.done or self.stop:
            return False
        if self.k < 0:
            self.idle_heartbeat()
        return True

    def _ls_wait_s(self) -> float:
        return 0.005 if self.k < 0 else 0.05

    def _ls_time_s(self) -> float:
        return self.cycles.next * self.dt

    def _ls_after(self, msg: can.Message | None) -> None:
        if self.done:
            return
        # after an empty wait, and every _PEER_CHECK_S while frames keep coming: a flood of foreign frames
        # (cangen on vcan) kept recv from ever timing out, and a lost set frame or a bench that had ended
        # was never noticed -- the controller waited for as long as the flood lasted
        now = self.clock()
        if msg is None or now - self._peer_checked_mono >= _PEER_CHECK_S:
            self._peer_checked_mono = now
            self._check_peer(None if msg is None else self._arrival_mono(msg))

    # realtime (the base's loop): absolute-deadline ticks; with ``timing.trigger: sensor_set`` a cycle starts
    # as soon as the sensor set is complete with new counters, and on the (re-anchored) deadline only when it
    # is not (last values held)

    def _rt_begin(self, t0: float) -> None:
        """Frames queued before the loop: checked and logged, no cycle on them; the sets start empty."""
        self._t0 = t0
        recv, clock = self.bus.recv, self.clock
        wall0 = self.wall_clock()
        while (msg := recv(0.0)) is not None:
            self.receive(msg, self._rx_time_s(msg, t0))
            if msg.timestamp >= wall0 or clock() - t0 > 0.05:  # caught up (or a bounded catch-up): the loop starts
                break
        self._pending.clear()
        self._set_mono = self._set_counter = None
        self._set_arrival = -math.inf  # (no triggered set yet)
        self._owed = 0
        self._trig_behind = False
        self._anchor = None
        self._phase = math.inf

    def _rt_running(self) -> bool:
        return not self.done and not self.stop

    def _cycle_due(self) -> bool:
        return self.node.timing.trigger == "sensor_set" and self._set_mono is not None

    def _rx_time_s(self, msg: can.Message, t0: float) -> float:
        """Freshness from when the frame reached the host (its receive timestamp), not when it was read."""
        return received_at(msg.timestamp, self.clock(), self.wall_clock()) - t0

    def _rt_tick(self, ticker: DeadlineTicker) -> int:
        self._triggered = triggered = self._cycle_due()
        if triggered:
            lost = self._uncovered(ticker)
            if lost:
                self.lost_periods += lost
                ticker.skip(lost)
            n = ticker.trigger(self._set_arrival, self.node.timing.fallback_s)
            self._anchor = (self._trig_counter, ticker.n)
            # the on-time phase: sets are never early, so the earliest (arrival - index period) seen, moving at most
            # PHASE_CREEP of a period per triggered cycle either way (a lasting shift, clock drift; an early outlier)
            p = self._set_arrival - n * self.dt
            ph = self._phase
            self._phase = p if not math.isfinite(ph) else min(ph + _PHASE_CREEP * self.dt, max(p, ph - _PHASE_CREEP * self.dt))
            return n
        self.fallbacks += self.node.timing.trigger == "sensor_set" and self.k >= 0
        self._fallback_mono = self.clock()
        skipped = ticker.skipped
        n = ticker.tick()
        # this fallback, and every deadline it skipped (a late wake: those periods are counted in n), stands in for a set
        self._owed = min(self._owed + 1 + ticker.skipped - skipped, COUNTER_MODULO)
        return n

    def _uncovered(self, ticker: DeadlineTicker) -> int:
        """Bench periods between the last triggered cycle's set and this one that no cycle stood for.

        A set lost after a late one: set k came more than ``1 ms - fallback_s`` late (its late arrival
        re-anchored the fallback deadline), set k + 1 was lost, and set k + 2 completed before period k + 1's
        fallback deadline -- one cycle would cover two periods and the core's count fall a period behind the
        clock for good. Those periods count as skipped deadlines (no core step of their own, as after a late
        wake). Both the counters and the arrival times must say the periods passed (``min`` of the two): the
        counter gap alone would count the periods of a bench counter jump that lost no time (a restart), the
        time alone a late set.

        * by the counters: the counter gap to the last triggered cycle's set, less the cycle indices used since
          (its own, fallbacks, skipped deadlines);
        * by the time: the index this set's arrival has on the on-time phase (``_phase``: sets are never early,
          so lateness up to ``1 - PHASE_EARLY`` of a period keeps a set on its index), less the next index. Not
          from the last set's own arrival: a late set there counted a period too many after a +1 counter jump,
          and a late one here too few (a review: both at the shipped and at a 0.9 ms ``fallback_s``)."""
        anchor = self._anchor
        if anchor is None:  # (set with the phase, in _rt_tick)
            return 0
        counter, n_after = anchor
        by_counter = counter_delta(self._trig_counter, counter) - 1 - (ticker.n - n_after)
        by_time = self._slot(self._set_arrival) - ticker.n
        return max(0, min(by_counter, by_time))

    def _rt_cycle(self, n: int, now_s: float) -> None:
        self.cycle(n * self.dt, n, now_s)
        self._latency()

    def _rt_after_cycle(self, n: int) -> bool:
        max_d = self.node.service.max_duration_s
        if max_d is not None and n * self.dt >= max_d:
            self._end("max_duration_s reached")
        if n // 100 != self._peer_block:  # every 100 cycle indices, skipped ones included
            self._peer_block = n // 100
            self._check_peer()
        return False

    def _on_runaway(self, n: int, reason: str) -> None:
        """A runaway cycle (realtime self-check) is a fault: the shift aborts, the bench goes safe, the reason is kept."""
        LOG.error("brdct-hil run: error: realtime self-check at cycle %d: %s; the bench is taken to the safe state", n, reason)
        self._abort_now(n * self.dt, FaultBit.DEADLINE_OVERRUN, f"realtime: {reason}")

    def _realtime_check(self, work_s: float, slack_s: float, n: int) -> None:
        """The realtime self-check of cycle ``n``; a runaway goes to :meth:`_on_runaway`."""
        reason = self.realtime_check(work_s, slack_s, n)
        if reason is not None:
            self._on_runaway(n, reason)

    # -- results ----------------------------------------------------------------------------

    def rx_stats(self) -> dict[str, Any]:
        doc: dict[str, Any] = {"node": "controller", **self.monitor.stats().as_dict(), **self._frame_stats()}
        doc["send_failures"] = self.send_errors
        doc["safety"] = self.safety.stats()
        doc["realtime"] = self._realtime_stats()
        doc.update(self._output_stats())
        doc["rx_queue"] = {**self.rxq.stats(), "lost_frame": self.lost_frame}
        return doc

    def timing(self) -> dict[str, Any] | None:
        """Ticker statistics plus the trigger, deadline fallbacks and rx -> tx latency (us)."""
        ts = super().timing()
        if ts is None:
            return None
        return {**ts, "trigger": self.node.timing.trigger, "fallbacks": self.fallbacks, "late_sets": self.late_sets,
                "lost_periods": self.lost_periods,
                "rx_tx_us": percentiles([v * 1e6 for v in self._rx_tx], TAIL_QS),
                "rx_tx_kernel_us": percentiles([v * 1e6 for v in self._rx_tx_kernel], TAIL_QS)}  # fmt: skip

    def failure(self) -> str | None:
        """Why the run did not succeed, or None: a fault bit latched (a supervisor stop only counts
        once the shift reached second gear: the scenario's end), or the shift aborted."""
        done = self.ctrl.seq.completed
        bits = self.fault & ~FaultBit.SUPERVISOR_STOP if done else self.fault
        if bits:
            return f"phase {self.ctrl.phase.name}, fault bits 0x{bits:04X} ({FaultBit(bits).name})"
        return "shift aborted" if self.ctrl.phase == Phase.ABORTED and not done else None

    def result(self) -> ServiceResult:
        return ServiceResult(
            cycles=self.k + 1,
            armed_cycles=self.armed_cycles,
            phase=self.ctrl.phase.name,
            fault_bits=self.fault,
            end_reason=self.end_reason,
            frames_rx=self.frames_rx,
            frames_tx=self.frames_tx,
            rx_stats=self.rx_stats(),
            timing=self.timing(),
            failure=self.failure(),
            core_fault=self.core_fault,
            core_raised=self.core_raised,
            writer_drops=self.writer.drops,
            sensor_tare=self.ctrl.tare.report() if self.ctrl.tare is not None else None,
            bench_init_cycles=self.bench_init_cycles,
        )

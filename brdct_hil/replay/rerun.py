"""Re-run the controller (EH-DOB + composite law + shift logic) on a log's sensor data.

The re-run mirrors what the online service (:mod:`brdct_hil.service`, lockstep) did with
the same frames, taken in log order (the run log records frames in the order the service
handled them):

* every received frame goes through the service's RX checks
  (:class:`~brdct_hil.safety.rx_checks.RxChecks` with the run's safety file and the node
  config's E2E/freshness, judged at the same times as in lockstep): E2E, freshness, ranges,
  gradients, stuck-at, speeds vs. gear ratios, unknown IDs and bad frames; only E2E-accepted
  frames count for the sensor set;
* a sensor set is complete when all three 1 ms frames were accepted with one counter
  ``c``; its cycle index is ``k = c`` for the first set, then ``k += (c - c_prev) mod 16``
  (a lost set still advances ``k``): the service's own :class:`~brdct_hil.bus.timing.LockstepSet`
  and :class:`~brdct_hil.bus.timing.CycleCount`;
* the controller input is the RX checks' verdict the moment the set completes
  (:meth:`~brdct_hil.safety.rx_checks.RxChecks.evaluate`, with the shift phase's
  :class:`~brdct_hil.safety.LockExpectation`): the Measurement of the last *usable* values
  (implausible values are not used; a message is held at most ``hold_max_cycles``), clutch-1
  speed carried forward with clutch-2 speed, ``t_s = k * sample_time_s`` (``time_base="cycle"``;
  or the log time since the first set with ``"log"``);
* the service steps the controller only while armed: the recorded ``CTRL_CMD`` answering
  set ``k`` (same counter, the next CTRL_CMD in the log) tells which. ``CtrlMode`` lockstep
  or armed: the re-run steps ``ShiftController`` with the set's measurement and compares;
  ``safe``: no step, nothing compared (the safety layer chose those values). Armed again
  after a safe period means the service reset its controller: the re-run starts a fresh one;
* the core's command goes through the service's :class:`~brdct_hil.safety.tx_gate.TxGate`
  (limits, rates, tie-up guard; its reference set from the measurement at arming, as
  :meth:`SafetyLayer.begin_cycle <brdct_hil.safety.SafetyLayer.begin_cycle>` does): the gated
  command is what is encoded and compared;
* an RX or gate fault the re-run finds in a live set is a trip of the service's safety layer (the
  same checks on the same frames): from that set the recorded commands are its fault ramp, not
  the law's, and are not compared (``fault_ramp_cycles``; the first in ``first_rx_fault``) until
  a safe period. The service's ``CTRL_STATUS`` (every 10 ms) checks this view: ``Armed = 1``
  after such a trip is ``rx_verdict_mismatch`` (a divergence: the service did not see the fault;
  the re-run stops comparing, ``stopped``, until a safe period), and ``Armed = 0`` while the
  re-run still steps is a trip the re-run cannot see (bus health, other rules;
  ``service_faults``): the re-run stops stepping there too;
* ``SUPERVISOR_REQ`` ``ShiftRequest = upshift_1_2`` calls ``request_shift()`` (idempotent, so
  level and edge triggering agree); a request logged after a set completed is applied after
  that set's step, as online.

The recomputed command is encoded with the codec using the recorded ``CtrlMode`` and
counter (:func:`~brdct_hil.bus.measure.command_signals`) and the bytes are compared with
the logged payload. Differences are taken after quantisation (the recomputed payload
decoded again, minus the recorded values), so a bit-identical payload gives exactly 0.

A re-run that cannot produce the command of an armed set counts as divergence: the core
raising (``controller_error``; the re-run stops there, later armed sets are counted in
``not_rerun_after_error``) diverges at that set, with the reason in ``first_divergence``. A
core fault (``controller_fault``, the core aborts the shift) is compared like any command.

Realtime-mode logs (``CtrlMode`` armed; ``realtime_log``): the service then ticks on its own
clock with the freshest samples and numbers CTRL_CMD with its own counter, so no command answers
a set: nothing is compared (``unmatched_commands``), the re-run steps the core on each complete
set while the recorded mode is live for its internals (``rerun.csv``), and its RX verdicts (judged
when a set completes) are not taken for the service's; ``service_first_trip`` is the service's
own report (its first ``CTRL_STATUS`` going from armed to not armed).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, TextIO

from dataclasses import replace

import numpy as np

from brdct_hil.bus.codec import BusCodec, DecodedFrame, FrameStatus
from brdct_hil.bus.contract import SENSOR_SET, CtrlMode, ShiftRequest
from brdct_hil.bus.interfaces import RxOptions
from brdct_hil.bus.measure import (
    COMMAND_FRAME,
    COMMAND_SIGNALS,
    STATUS_FRAME,
    SUPERVISOR_FRAME,
    command_signals,
    sensor_set_time_s,
)
from brdct_hil.bus.timing import CycleCount, LockstepSet
from brdct_hil.control.controller import ShiftController
from brdct_hil.control.design import FeedbackDesign, design_feedback
from brdct_hil.model.ballramp import BallRamp
from brdct_hil.model.signals import Command, Measurement, Phase
from brdct_hil.params import ControllerConfig
from brdct_hil.replay.decode import ERROR_FRAME, OK, STATUS_NAMES, DecodedChunk
from brdct_hil.replay.reader import FLAG_EXT
from brdct_hil.replay.series import Decimator
from brdct_hil.safety import LockExpectation, core_waits_for_bench
from brdct_hil.safety.config import SafetyParams, check_against_codec, load_safety
from brdct_hil.safety.faults import describe_bits
from brdct_hil.safety.rx_checks import RxChecks, RxResult
from brdct_hil.safety.tx_gate import TxGate

__all__ = ["RERUN_COLUMNS", "Decimator", "RerunEngine"]

_SENSORS = tuple(SENSOR_SET)
CTRL_STATUS_FRAME = "CTRL_STATUS"
_NAMES = (*_SENSORS, STATUS_FRAME, SUPERVISOR_FRAME, COMMAND_FRAME, CTRL_STATUS_FRAME)
_CODES = {name: i for i, name in enumerate(_NAMES)}
_SUP_CODE = _CODES[SUPERVISOR_FRAME]
_CMD_CODE = _CODES[COMMAND_FRAME]
_CST_CODE = _CODES[CTRL_STATUS_FRAME]
_TX_CODES = (_CMD_CODE, _CST_CODE)  # the service's own frames: what it sent, never RX inputs
_UNKNOWN_CODE = -1
_STATUSES = tuple(FrameStatus(name) for name in STATUS_NAMES)
_NO_NAME = frozenset({FrameStatus.REMOTE_FRAME, FrameStatus.FD_MISMATCH})  # no data frame of the DBC message
_CMD_SIGNALS = tuple(COMMAND_SIGNALS)

#: Columns of ``rerun.csv`` (one row per stepped sensor set).
RERUN_COLUMNS: tuple[str, ...] = (
    "cycle", "t_ctrl_s", "t_log_s", "counter", "phase", "ctrl_mode", "compared", "equal",
    *(f"{p}_{s}" for s in _CMD_SIGNALS for p in ("rec", "re", "diff")),
    "t_ps_cmd_raw_nm", "force1_cmd_raw_n", "force2_cmd_raw_n",
    "w_ps_rad_s", "w_c1_rad_s", "w_c2_rad_s", "w_v_rad_s", "slip_rad_s", "slip_ref_rad_s",
    "t_d_nm", "t_d_ref_nm", "t_ps_nm", "theta1_rad", "force1_n", "theta2_rad", "force2_n",
    "t_v_hat_nm", "d_hat_n", "mu_hat", "t_c2_req_nm", "e_ps_hat_nm",
)


class _Pending:
    """A complete sensor set waiting for the recorded CTRL_CMD that answered it."""

    __slots__ = ("cmd", "counter", "k", "m", "requests", "rx", "status_unarmed", "t_chk", "t_ctrl", "t_log", "tx")

    def __init__(self, k: int, t_ctrl: float, t_log: float, counter: int, rx: RxResult, t_chk: float) -> None:
        self.k, self.t_ctrl, self.t_log, self.counter, self.rx, self.t_chk = k, t_ctrl, t_log, counter, rx, t_chk
        self.tx: Command | None = None  # the core's command after the TX gate (what the service sent)
        m = rx.measurement
        self.m: Measurement | None = m if m is None or m.t_s == t_ctrl else replace(m, t_s=t_ctrl)
        self.cmd: Command | None = None
        self.requests = 0  # shift requests logged after the set completed
        # the service's CTRL_STATUS of this cycle (sent after its gate, before its CTRL_CMD) said not armed while
        # the re-run was: its FaultBits; judged when the CTRL_CMD resolves the set, after the re-run's own gate
        self.status_unarmed: int | None = None


def _fmt(v: float | None) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)
    return str(v)


class RerunEngine:
    """Feed decoded chunks in log order; :meth:`finish`, then :meth:`summary`.

    ``safety``: the run's safety parameters (default the shipped ``config/safety.yaml``);
    ``e2e``: the node config's ``rx`` section (E2E and freshness; default
    :class:`~brdct_hil.bus.interfaces.RxOptions`), as :class:`~brdct_hil.service.ControllerService` uses them.
    """

    def __init__(
        self,
        codec: BusCodec,
        cfg: ControllerConfig,
        *,
        time_base: str = "cycle",
        csv_path: Path | None = None,
        feedback: FeedbackDesign | None = None,
        safety: SafetyParams | None = None,
        e2e: RxOptions | None = None,
    ) -> None:
        if time_base not in ("cycle", "log"):
            raise ValueError(f"time_base {time_base!r} must be 'cycle' or 'log'")
        self.codec = codec
        self.cfg = cfg
        self.dt = cfg.sample_time_s
        self.time_base = time_base
        self.design = feedback or design_feedback(cfg)
        self.ctrl = ShiftController(cfg, self.design)
        self.cmd_id = codec.frame_id(COMMAND_FRAME)
        self.safety = safety or load_safety()
        check_against_codec(self.safety, codec, "safety config")
        self.rx = RxChecks(codec, self.safety, cfg.powertrain, dt_s=self.dt, e2e=e2e)  # the service's RX checks
        self.monitor = self.rx.monitor
        self.expect_locked = LockExpectation(self.safety.plausibility.expect_locked_after_s)
        self.gate = TxGate(codec, self.safety.tx, BallRamp(cfg.ballramp), dt_s=self.dt,
                           safe_force_n=self.safety.safe_state.safe_force_n)  # the service's TX gate (limits, rates, tie-up)
        self.realtime_log = False  # CTRL_CMD in CtrlMode armed: the service ran on its own clock
        self.lockstep_log = False  # CTRL_CMD in CtrlMode lockstep
        self._stopped: str | None = None  # why the re-run stopped stepping (its view and the service's parted)
        self._first_stop: str | None = None  # the first such reason (kept after a re-arm resumes the comparison)
        self._armed = False  # the service's core ran in the last resolved set (as the re-run sees it)
        self._rx_trip_pending_check = False  # a CTRL_STATUS after an RX or gate trip must say not armed
        self._tripped: str | None = None  # why the service is in its fault ramp (live, not the law's commands)
        self._trip_k = 0
        self._t_prev: float | None = None  # log time of the previous frame (unknown-ID leak before the first set)
        self._ids = {name: codec.frame_id(name) for name in _CODES}
        self.t0: float | None = None  # log time origin (first frame of the log)
        self._t_first_set: float | None = None
        self.sensor_set = LockstepSet(SENSOR_SET)  # the service's lockstep set and cycle rules (bus/timing.py)
        self.cycles = CycleCount()
        self._pending: _Pending | None = None
        self._last_mode: int | None = None
        self._armed_before = False
        self._disarmed = False
        self.sets = self.steps = self.compared = self.equal = self.diverged = 0
        self.bench_init_cycles = 0  # first-gear commands without a core sample (the bench said INIT; core_waits_for_bench)
        self.safe_mode = self.missing_command = self.unmatched_commands = 0
        self.no_measurement = self.encode_errors = self.shift_requests = self.resets = 0
        self.rx_rejected = 0
        self.fault_ramp = self.rx_faults = self.service_faults = self.rx_mismatch = self.gate_faults = 0
        self.gate_clamped = 0
        self.config: dict[str, Any] = {}  # what the re-run was configured with (set by the caller)
        self.service_first_trip: dict[str, Any] | None = None  # the first CTRL_STATUS Armed 1 -> 0 (any log, realtime too)
        self._status_armed = False
        self.first_rx_fault: dict[str, Any] | None = None
        self.controller_error: str | None = None  # the core raised (a divergence; the re-run stops)
        self.controller_fault: str | None = None  # the core's first fault (it aborted the shift)
        self.not_rerun = 0  # armed sets after controller_error
        self.first_divergence: dict[str, Any] | None = None
        self._sumsq = dict.fromkeys(_CMD_SIGNALS, 0.0)
        self._maxabs = dict.fromkeys(_CMD_SIGNALS, 0.0)
        self.phase_start: dict[str, float] = {}
        self.series = Decimator(RERUN_COLUMNS)
        self._csv: TextIO | None = None
        self.csv_path = csv_path
        if csv_path is not None:
            self._csv = open(csv_path, "w", encoding="utf-8", newline="\n")  # noqa: SIM115
            self._csv.write(",".join(RERUN_COLUMNS) + "\n")

    # -- feeding -----------------------------------------------------------------------------

    def feed(self, dec: DecodedChunk) -> None:
        chunk = dec.chunk
        if self.t0 is None and len(chunk):
            self.t0 = float(chunk.t[0])
        rows_parts, codes_parts, pos_parts = [], [], []
        cols: dict[int, dict[str, list[float]]] = {}
        counters: dict[int, list[int]] = {}
        statuses: dict[int, list[int]] = {}
        for name, code in _CODES.items():
            block = dec.blocks.get(name)
            if block is None:
                continue
            keep = block.ok if code in _TX_CODES else np.ones(block.rows.size, dtype=bool)  # bad frames: RX inputs only
            rows = block.rows[keep]
            if not rows.size:
                continue
            rows_parts.append(rows)
            codes_parts.append(np.full(rows.size, code, dtype=np.int8))
            pos_parts.append(np.arange(rows.size))
            cols[code] = {s: v[keep].tolist() for s, v in block.values.items()}
            counters[code] = block.counter[keep].tolist()
            statuses[code] = block.status[keep].tolist()
        if dec.unknown_rows.size:  # foreign IDs: the unknown-ID level of the RX checks
            rows_parts.append(dec.unknown_rows)
            codes_parts.append(np.full(dec.unknown_rows.size, _UNKNOWN_CODE, dtype=np.int8))
            pos_parts.append(np.arange(dec.unknown_rows.size))
        if not rows_parts:
            return
        rows = np.concatenate(rows_parts)
        order = np.argsort(rows, kind="stable")
        t = chunk.t
        update = self.rx.update
        cycle_base = self.time_base == "cycle"
        for r, code, j in zip(rows[order].tolist(), np.concatenate(codes_parts)[order].tolist(),
                              np.concatenate(pos_parts)[order].tolist()):
            t_r = float(t[r])
            if cycle_base and self._t_first_set is None and self._t_prev is not None:
                self.rx.leak_idle(t_r - self._t_prev)  # as the service does on its clock before the first set
            self._t_prev = t_r
            t_mon = self.cycles.next * self.dt if cycle_base else t_r - (self.t0 or 0.0)
            if code == _UNKNOWN_CODE:
                ident = int(chunk.can_id[r])
                update(DecodedFrame(None, ident, FrameStatus.UNKNOWN_ID, {}, None, bool(chunk.flags[r] & FLAG_EXT)), t_mon,
                       t_r if cycle_base else None)  # the receive stamp, as the lockstep service
                continue
            st = statuses[code][j]
            values = {s: v[j] for s, v in cols[code].items()}
            c = counters[code][j]
            if code == _CMD_CODE:
                self._command(c, values, chunk.payload(r), t_r, int(chunk.rec[r]))
                continue
            if code == _CST_CODE:
                self._status(values, t_r)
                continue
            name = _NAMES[code]
            if st != OK:  # bad CRC/DLC fill the bad-frame window; remote/FD-mismatched frames the unknown-ID level
                if st != ERROR_FRAME:
                    status = _STATUSES[st]
                    update(DecodedFrame(None if status in _NO_NAME else name, self._ids[name], status, {}, None), t_mon,
                           t_r if cycle_base else None)
                continue
            if not update(DecodedFrame(name, self._ids[name], FrameStatus.OK, values, None if c < 0 else c), t_mon):
                self.rx_rejected += 1
                continue
            if code == _SUP_CODE:
                if int(values.get("ShiftRequest", 0)) == ShiftRequest.UPSHIFT_1_2:
                    self.shift_requests += 1
                    if self._pending is not None:
                        self._pending.requests += 1
                    else:
                        self.ctrl.request_shift()
            elif code < 3 and self.sensor_set.add(name, None if c < 0 else c):
                self._complete(c, t_r)

    def _complete(self, c: int, t_log: float) -> None:
        if self._pending is not None:  # no CTRL_CMD answered the previous set
            self._resolve(self._pending, None)
        self.sets += 1
        k = self.cycles.advance(c)
        if self._t_first_set is None:
            self._t_first_set = t_log
        if self.time_base == "cycle":
            t_ctrl = t_chk = sensor_set_time_s(k, self.dt)
        else:
            t_ctrl, t_chk = t_log - self._t_first_set, t_log - (self.t0 or 0.0)
        rx = self.rx.evaluate(t_chk, self.expect_locked(t_chk, self.ctrl.phase, armed=self._armed))
        self._pending = _Pending(k, t_ctrl, t_log, c, rx, t_chk)

    def _status(self, values: dict[str, float], t_log: float) -> None:
        """The service's CTRL_STATUS (sent after the gate of the pending set's cycle): its armed state."""
        bits = int(values.get("FaultBits", 0))
        status_armed = bool(int(values.get("Armed", 0)))
        if self._status_armed and not status_armed and self.service_first_trip is None:  # the service said so itself
            self.service_first_trip = {"t_log_s": t_log - (self.t0 or 0.0), "cycle_counter": int(values.get("CycleCounter", -1)),
                                       "fault_bits": bits, "fault": describe_bits(bits)}
        self._status_armed = status_armed
        e = self._pending
        if e is None or self.realtime_log or self._stopped is not None or self._last_mode in (None, CtrlMode.SAFE):
            return
        armed = bool(int(values.get("Armed", 0)))
        if self._tripped is not None and armed and self._rx_trip_pending_check:
            self._rx_trip_pending_check = False
            self.rx_mismatch += 1
            self.diverged += 1
            why = (f"the re-run's safety checks faulted at cycle {self._trip_k} ({self._tripped}) but the service "
                   f"stayed armed (CTRL_STATUS cycle {int(values.get('CycleCounter', -1))})")
            if self.first_divergence is None:
                self.first_divergence = {**self._where(e, e.t_log, None), "rx_verdict_mismatch": why}
            self._stopped = why  # the service's core kept stepping while the re-run's did not: no common state any more
            self._first_stop = self._first_stop or why
            self._tripped = None
        elif self._tripped is None and not armed and self._armed and e.rx.ok:  # (not ok: the RX trip of this set)
            # the trip happened in this set's cycle or before: decided when its CTRL_CMD comes, after the re-run's
            # gate has judged the cycle (a gate trip in a CTRL_STATUS cycle is the re-run's to reproduce)
            e.status_unarmed = int(values.get("FaultBits", 0))

    def _service_fault(self, k: int, bits: int) -> None:
        """The service left the armed state for a reason the re-run did not find (its CTRL_STATUS said so)."""
        self._trip(k, f"service fault (CTRL_STATUS FaultBits 0x{bits:04X}: {describe_bits(bits)}), not seen by the re-run")
        self.service_faults += 1

    def _trip(self, k: int, reason: str) -> None:
        self._tripped, self._trip_k = reason, k
        self._armed = False

    def _command(self, c: int, rec_values: dict[str, float], payload: bytes, t_log: float, rec: int) -> None:
        if int(rec_values.get("CtrlMode", 0)) == CtrlMode.ARMED:
            self.realtime_log = True  # realtime: CTRL_CMD counters are the service's own, no reply to a set
        if self.realtime_log:  # the latest recorded mode says whether the service's core ran
            self._last_mode = int(rec_values.get("CtrlMode", 0))
        elif int(rec_values.get("CtrlMode", 0)) == CtrlMode.LOCKSTEP:
            self.lockstep_log = True
        entry = self._pending
        if self.realtime_log or entry is None or entry.counter != c:
            self.unmatched_commands += 1
            return
        self._resolve(entry, (rec_values, payload, t_log, rec))

    def _resolve(self, e: _Pending, recorded: tuple[dict[str, float], bytes, float, int] | None) -> None:
        self._pending = None
        if recorded is not None:
            mode = int(recorded[0].get("CtrlMode", 0))
        else:
            if not self.realtime_log:  # realtime: no CTRL_CMD answers a set (counted in unmatched_commands)
                self.missing_command += 1
            mode = self._last_mode if self._last_mode is not None else int(CtrlMode.SAFE)
        self._last_mode = mode
        rec_values = recorded[0] if recorded else None
        if e.status_unarmed is not None and (mode == CtrlMode.SAFE or e.m is None or self.controller_error is not None):
            self._service_fault(e.k, e.status_unarmed)  # the core does not step here: nothing of the re-run's to judge
        if self._stopped is not None and mode != CtrlMode.SAFE:
            self.not_rerun += 1
            self._row(e, mode, rec_values, None, False, False)
        elif mode == CtrlMode.SAFE:
            self.safe_mode += 1
            if self._armed_before:
                self._disarmed = True
            self._armed, self._tripped, self._stopped = False, None, None  # re-armed later: a fresh core on both sides
            self._row(e, mode, rec_values, None, False, False)
        elif self._tripped is not None:  # the service's fault ramp: live, not the law's command
            self.fault_ramp += 1
            self._row(e, mode, rec_values, None, False, False)
        elif not e.rx.ok and not self.realtime_log:  # the same RX checks fault: the service tripped here (or could not arm)
            self.rx_faults += 1
            self.fault_ramp += 1
            reasons = "; ".join(f"{k}: {v}" for k, v in e.rx.reasons.items()) or "inputs not usable"
            if self.first_rx_fault is None:
                self.first_rx_fault = {**self._where(e, e.t_log, None), "fault_bits": e.rx.fault_bits, "reason": reasons}
            self._trip(e.k, reasons)
            self._rx_trip_pending_check = True
            self._row(e, mode, rec_values, None, False, False)
        elif e.m is None:
            self.no_measurement += 1
            self._row(e, mode, rec_values, None, False, False)
        elif self.controller_error is None:
            if self._disarmed:  # re-armed after a safe period: the service reset its core
                self.ctrl = ShiftController(self.cfg, self.design)
                self._disarmed = False
                self.resets += 1
            if not self._armed:  # arming: as SafetyLayer.begin_cycle (bumpless gate reference, expect-locked clock)
                self.expect_locked.armed_at(e.t_chk)
                m0 = e.rx.measurement
                assert m0 is not None
                self.gate.reset_reference(e.t_chk - self.dt, m0.t_ps_nm, m0.force1_n, m0.force2_n)
            self._armed = self._armed_before = True
            try:
                if core_waits_for_bench(self.rx, self.ctrl.phase, self.ctrl.samples):  # as the service: no core sample on a held INIT point
                    self.bench_init_cycles += 1
                    e.cmd = self.ctrl.hold_command()
                else:
                    e.cmd = self.ctrl.step(e.m)
            except Exception as exc:  # noqa: BLE001 - a garbage log must not crash the replay
                self.controller_error = f"cycle {e.k}: {type(exc).__name__}: {exc}"
                self._diverged(e, mode, recorded, {"controller_error": self.controller_error})
            else:
                self.steps += 1  # (a held first-gear cycle too: one the service answered)
                if self.ctrl.fault is not None and self.controller_fault is None:
                    self.controller_fault = f"cycle {e.k}: {self.ctrl.fault}"
                self.phase_start.setdefault(Phase(e.cmd.phase).name.lower(), e.t_ctrl)
                cmd = e.cmd
                g = self.gate.check(e.t_chk, cmd.t_ps_nm, cmd.force1_n, cmd.force2_n, armed=True, phase=cmd.phase)
                if g.hard and not self.realtime_log:  # (realtime: the service's gate ran on its own clock)  # the service's gate trips here: what it sent is its fault ramp
                    self.gate_faults += 1
                    self.fault_ramp += 1
                    reason = f"TX gate: {describe_bits(g.bits)}"
                    if self.first_rx_fault is None:
                        self.first_rx_fault = {**self._where(e, e.t_log, None), "fault_bits": g.bits, "reason": reason}
                    self._trip(e.k, reason)
                    self._rx_trip_pending_check = True  # as for an RX trip: the service's next CTRL_STATUS must say not armed
                    self._row(e, mode, rec_values, None, False, False)
                elif e.status_unarmed is not None:  # the service tripped here, the re-run's checks did not
                    self._service_fault(e.k, e.status_unarmed)
                    self.steps -= 1  # stepped only to run the gate: a fault-ramp cycle, as before the gate ran here
                    self.fault_ramp += 1
                    self._row(e, mode, rec_values, None, False, False)
                else:
                    self.gate_clamped += int(g.clamped)
                    e.tx = replace(cmd, t_ps_nm=g.t_ps_nm, force1_n=g.force1_n, force2_n=g.force2_n)
                    if recorded is None:
                        self._row(e, mode, None, None, False, False)
                    else:
                        self._compare(e, mode, *recorded)
        else:
            self.not_rerun += 1
        # the stuck-at excitation: the forces the bench applies while the core runs (SafetyLayer.end_cycle)
        if self._armed and e.tx is not None:
            self.rx.note_command(e.tx.force1_n, e.tx.force2_n)
        else:
            self.rx.note_command(None)
        for _ in range(e.requests):
            self.ctrl.request_shift()

    def _compare(self, e: _Pending, mode: int, rec_values: dict[str, float], payload: bytes, t_log: float, rec: int) -> None:
        assert e.cmd is not None and e.tx is not None
        self.compared += 1
        err = None
        try:
            payload_re = self.codec.encode(COMMAND_FRAME, command_signals(e.tx, mode), e.counter)
            re_values = self.codec.decode(self.cmd_id, payload_re, self.codec.is_extended(COMMAND_FRAME)).signals
        except ValueError as exc:
            self.encode_errors += 1
            payload_re = b""
            re_values = {s: math.nan for s in _CMD_SIGNALS}
            err = str(exc)
        equal = payload_re == payload
        for s in _CMD_SIGNALS:
            d = re_values[s] - rec_values[s]
            if math.isnan(d):
                self._maxabs[s] = math.inf
                continue
            self._sumsq[s] += d * d
            self._maxabs[s] = max(self._maxabs[s], abs(d))
        if equal:
            self.equal += 1
        else:
            self.diverged += 1
            if self.first_divergence is None:
                self.first_divergence = {
                    **self._where(e, t_log, rec),
                    "phase": Phase(e.cmd.phase).name.lower(),
                    "recorded_hex": payload.hex(),
                    "recomputed_hex": payload_re.hex(),
                    "recorded": {s: rec_values[s] for s in (*_CMD_SIGNALS, "CtrlMode")},
                    "recomputed": {s: re_values[s] for s in _CMD_SIGNALS},
                    "recomputed_unquantised": {s: getattr(e.tx, a) for s, a in COMMAND_SIGNALS.items()},
                    **({"encode_error": err} if err else {}),
                }
        self._row(e, mode, rec_values, re_values, True, equal)

    def _where(self, e: _Pending, t_log: float, rec: int | None) -> dict[str, Any]:
        return {"cycle": e.k, "t_log_s": t_log - (self.t0 or 0.0), "t_ctrl_s": e.t_ctrl, "timestamp": t_log,
                "record": rec, "counter": e.counter}

    def _diverged(self, e: _Pending, mode: int, recorded: tuple[dict[str, float], bytes, float, int] | None,
                  reason: dict[str, Any]) -> None:
        """An armed set the re-run has no command for (the core raised): a divergence."""
        self.diverged += 1
        if self.first_divergence is None:
            where = self._where(e, recorded[2], recorded[3]) if recorded else self._where(e, e.t_log, None)
            self.first_divergence = {**where, **({"recorded_hex": recorded[1].hex()} if recorded else {}), **reason}
        self._row(e, mode, recorded[0] if recorded else None, None, False, False)

    # -- output ------------------------------------------------------------------------------

    def _row(self, e: _Pending, mode: int | None, rec_v: dict[str, float] | None,
             re_v: dict[str, float] | None, compared: bool, equal: bool) -> None:
        m, cmd = e.m, e.cmd
        nan = math.nan
        row: dict[str, Any] = {
            "cycle": e.k, "t_ctrl_s": e.t_ctrl, "t_log_s": e.t_log - (self.t0 or 0.0), "counter": e.counter,
            "phase": int(cmd.phase) if cmd is not None else None, "ctrl_mode": mode,
            "compared": int(compared), "equal": int(equal),
        }
        if cmd is not None:
            row.update({
                "t_ps_cmd_raw_nm": cmd.t_ps_nm, "force1_cmd_raw_n": cmd.force1_n, "force2_cmd_raw_n": cmd.force2_n,
                "slip_ref_rad_s": cmd.slip_ref_rad_s, "t_d_ref_nm": cmd.t_d_ref_nm, "t_v_hat_nm": cmd.t_v_hat_nm,
                "d_hat_n": cmd.d_hat_n, "mu_hat": cmd.mu_hat, "t_c2_req_nm": cmd.t_c2_req_nm,
                "e_ps_hat_nm": cmd.e_ps_hat_nm,
            })
        if m is not None:
            row.update({
                "w_ps_rad_s": m.w_ps_rad_s, "w_c1_rad_s": m.w_c1_rad_s, "w_c2_rad_s": m.w_c2_rad_s,
                "w_v_rad_s": m.w_v_rad_s, "slip_rad_s": m.w_ps_rad_s - m.w_c2_rad_s, "t_d_nm": m.t_d_nm,
                "t_ps_nm": m.t_ps_nm, "theta1_rad": m.theta1_rad, "force1_n": m.force1_n,
                "theta2_rad": m.theta2_rad, "force2_n": m.force2_n,
            })
        for s in _CMD_SIGNALS:
            r = rec_v[s] if rec_v is not None else nan
            q = re_v[s] if re_v is not None else nan
            row[f"rec_{s}"], row[f"re_{s}"], row[f"diff_{s}"] = r, q, q - r
        self.series.append(row)
        if self._csv is not None:
            self._csv.write(",".join(_fmt(row.get(c)) for c in RERUN_COLUMNS) + "\n")

    def finish(self) -> None:
        if self._pending is not None:
            self._resolve(self._pending, None)
        self.close()

    def close(self) -> None:
        if self._csv is not None:
            self._csv.close()
            self._csv = None

    @property
    def stopped(self) -> str | None:
        """Why the re-run first stopped comparing (its view and the service's parted), or None."""
        return self._first_stop

    def rms(self) -> dict[str, float] | None:
        if not self.compared:
            return None
        return {s: math.sqrt(v / self.compared) if not math.isinf(self._maxabs[s]) else math.inf
                for s, v in self._sumsq.items()}

    def max_abs(self) -> dict[str, float] | None:
        if not self.compared:
            return None
        return dict(self._maxabs)

    def summary(self) -> dict[str, Any]:
        return {
            "time_base": self.time_base,
            "sample_time_s": self.dt,
            "sets": self.sets,
            "steps": self.steps,
            "bench_init_cycles": self.bench_init_cycles,  # of the steps: first-gear commands while the bench said INIT
            "compared": self.compared,
            "equal": self.equal,
            "diverged": self.diverged,
            "safe_mode_cycles": self.safe_mode,
            "missing_command": self.missing_command,
            "unmatched_commands": self.unmatched_commands,
            "no_measurement": self.no_measurement,
            "rx_rejected": self.rx_rejected,
            "rx_faults": self.rx_faults,
            "first_rx_fault": self.first_rx_fault,
            "fault_ramp_cycles": self.fault_ramp,
            "service_faults": self.service_faults,
            "rx_verdict_mismatch": self.rx_mismatch,
            "service_first_trip": self.service_first_trip,
            "gate_faults": self.gate_faults,
            "gate_clamped_cycles": self.gate_clamped,
            "realtime_log": self.realtime_log,
            "stopped": self._first_stop,
            "config": self.config,
            "rx_checks": self.rx.stats(),
            "encode_errors": self.encode_errors,
            "shift_requests": self.shift_requests,
            "controller_resets": self.resets,
            "controller_error": self.controller_error,
            "controller_fault": self.controller_fault,
            "not_rerun_after_error": self.not_rerun,
            "phase_start_s": self.phase_start,
            "first_divergence": self.first_divergence,
        }

"""Safety layer of the controller: pure, I/O-free, clock-free.

Modules, one job each:

* :mod:`~brdct_hil.safety.rx_checks` -- :class:`RxChecks`: freshness, E2E, plausibility,
  stuck-at, hold-last-value; one :class:`RxResult` (ok, FaultBits, Measurement) per cycle.
* :mod:`~brdct_hil.safety.tx_gate` -- :class:`TxGate`: allow-list, absolute and rate limits,
  tie-up guard, nothing but safe-state commands while not armed.
* :mod:`~brdct_hil.safety.faults` -- :class:`FaultStateMachine`: DISARMED/ARMED/FAULT/SAFE,
  latching, the ordered safe ramp, reset and re-arm rules.
* :mod:`~brdct_hil.safety.buserrors` -- SocketCAN error frames, :class:`BusHealth`,
  :class:`SafeSender` (bounded retries, no crash).
* :mod:`~brdct_hil.safety.config` -- :class:`SafetyParams` from ``config/safety.yaml``.

:class:`SafetyLayer` wires them for a service loop. Per received frame::

    dec = codec.decode_message(msg)                 # keyed by (ID, ID format); remote/FD/error told apart
    if dec.status is FrameStatus.ERROR_FRAME:       # SocketCAN error frame: bus health
        safety.receive_error_frame(error_frame_of(msg), t)
    else:
        safety.receive(dec, t)

Per controller cycle ``k`` at core time ``t``::

    plan = safety.begin_cycle(t, run=run_requested, reset=reset_edge, phase=ctrl.phase)
    if plan.reset: ctrl = ShiftController(cfg, design)         # reset accepted: fresh core
    if plan.abort: ctrl.abort(t)                               # fault latched this cycle
    cmd = ctrl.step(plan.measurement) if plan.run_core else None
    tx = safety.end_cycle(t, cmd)
    if tx.abort: ctrl.abort(t)                                 # the TX gate tripped
    send CTRL_CMD(tx.t_ps_nm, tx.force1_n, tx.force2_n,
                  CtrlMode = ARMED/LOCKSTEP if tx.live else SAFE)     via safety.sender(bus.send)
    every 10th cycle CTRL_STATUS(Armed = tx.armed, FaultBits = tx.status_bits, ShiftPhase = ctrl.phase)

Every send goes through :meth:`SafetyLayer.sender` (allow-list, retries, failure count).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import can

from brdct_hil.bus.codec import BusCodec, DecodedFrame
from brdct_hil.bus.contract import BenchState, FaultBit
from brdct_hil.bus.interfaces import RxOptions
from brdct_hil.model.ballramp import BallRamp
from brdct_hil.model.signals import Command, Measurement, Phase
from brdct_hil.params import ControllerConfig
from brdct_hil.safety.buserrors import (
    BusCondition,
    BusHealth,
    ErrorFrame,
    SafeSender,
    SendResult,
    decode_error_frame,
    error_frame_of,
)
from brdct_hil.safety.config import SafetyParams, check_against_codec, load_safety
from brdct_hil.safety.faults import (
    FaultStateMachine,
    SafetyOutput,
    SafetyState,
    Transition,
    describe_bits,
)
from brdct_hil.safety.rx_checks import REQUIRED_INPUTS, RxChecks, RxResult
from brdct_hil.safety.tx_gate import CapacityEstimator, GateResult, TxGate

LOG = logging.getLogger(__name__)

#: A run request that has not armed for this long (inputs not usable, no fault latched) is logged once with the reason.
ARM_WAIT_REPORT_S = 1.0

__all__ = [
    "REQUIRED_INPUTS",
    "BusCondition",
    "BusHealth",
    "CapacityEstimator",
    "CyclePlan",
    "ErrorFrame",
    "FaultStateMachine",
    "GateResult",
    "LockExpectation",
    "RxChecks",
    "RxResult",
    "SafeSender",
    "SafetyLayer",
    "SafetyOutput",
    "SafetyParams",
    "SafetyState",
    "SendResult",
    "Transition",
    "TxCommand",
    "TxGate",
    "core_waits_for_bench",
    "decode_error_frame",
    "describe_bits",
    "error_frame_of",
    "load_safety",
]


@dataclass(frozen=True, slots=True)
class CyclePlan:
    """What the service does with the core this cycle (see the module docstring)."""

    state: SafetyState
    run_core: bool
    measurement: Measurement | None
    abort: bool
    reset: bool
    rx: RxResult


@dataclass(frozen=True, slots=True)
class TxCommand:
    """What the service sends this cycle."""

    t_ps_nm: float
    force1_n: float
    force2_n: float
    live: bool  # CtrlMode armed/lockstep (else safe)
    armed: bool  # CTRL_STATUS.Armed
    fault_bits: int  # latched reasons
    status_bits: int  # CTRL_STATUS.FaultBits: latched | active reasons | events since the last cycle
    abort: bool  # the TX gate latched a fault this cycle: abort the shift
    gate: GateResult


def core_waits_for_bench(rx: RxChecks, phase: int, samples: int) -> bool:
    """True while the armed core must take no sample: it has taken none yet (``samples``), the shift has not begun
    (first gear) and the bench's last E2E-accepted BENCH_STATUS says INIT (it holds its operating point until it sees
    an armed CTRL_CMD). The core's first sample is then the bench's first running one, as in lockstep; the service
    sends the core's first-gear command meanwhile (:meth:`brdct_hil.control.controller.ShiftController.hold_command`).
    Only before the first sample: an INIT after the core ran does not stop it (a review: a freeze there left 0.5 s
    holes in its clock and tare window). The one rule of the service and the replay's re-run. A bench that never
    says INIT is not affected."""
    return samples == 0 and phase == Phase.FIRST_GEAR and rx.bench_state == BenchState.INIT


class LockExpectation:
    """Which clutch the shift phase says is closed, for :meth:`RxChecks.evaluate`'s ``expect_locked``.

    While armed in first gear clutch 1 must be locked, in second gear clutch 2, each from
    ``after_s`` after arming or entering the phase (a re-armed clutch may need that long to
    close); None otherwise. One rule for the service's safety layer and the replay re-run.
    """

    __slots__ = ("after_s", "_armed_since", "_phase", "_phase_since")

    def __init__(self, after_s: float) -> None:
        self.after_s = after_s
        self._phase: int | None = None
        self._phase_since = 0.0
        self._armed_since = 0.0

    def armed_at(self, t_s: float) -> None:
        """The controller armed in the cycle at ``t_s``."""
        self._armed_since = t_s

    def __call__(self, t_s: float, phase: int, *, armed: bool) -> int | None:
        """The clutch (1, 2) that must be locked at ``t_s`` in ``phase``; ``armed``: armed before this cycle."""
        if phase != self._phase:
            self._phase = phase
            self._phase_since = t_s
        if not armed:
            return None
        if t_s - max(self._phase_since, self._armed_since) < self.after_s - 1e-12:
            return None
        return 1 if phase == Phase.FIRST_GEAR else 2 if phase == Phase.SECOND_GEAR else None


class SafetyLayer:
    """RX stage -> fault state machine -> TX gate for one controller (see the module docstring)."""

    def __init__(self, codec: BusCodec, params: SafetyParams, ctrl_cfg: ControllerConfig, *, t0_s: float | None = None,
                 source: str = "safety config", e2e: RxOptions | None = None) -> None:
        check_against_codec(params, codec, source)
        dt = ctrl_cfg.sample_time_s
        self.params = params
        self.dt_s = dt
        self.rx = RxChecks(codec, params, ctrl_cfg.powertrain, dt_s=dt, t0_s=t0_s, e2e=e2e)
        self.gate = TxGate(codec, params.tx, BallRamp(ctrl_cfg.ballramp), dt_s=dt, safe_force_n=params.safe_state.safe_force_n)
        self.sm = FaultStateMachine(params.safe_state, dt_s=dt, t0_s=0.0 if t0_s is None else t0_s)
        self.health = BusHealth(params.bus)
        self.expect_locked = LockExpectation(params.plausibility.expect_locked_after_s)
        self.arm_refused_cycles = 0  # cycles with run requested, not armed, inputs not usable
        self.arm_refused_reason: str | None = None
        self._arm_wait_since: float | None = None
        self._arm_wait_reported = False
        self._events = 0
        self._last_rx: RxResult | None = None

    # -- rx -----------------------------------------------------------------------------------

    def receive(self, decoded: DecodedFrame, t_s: float, wall_s: float | None = None) -> bool:
        """One received frame at ``t_s`` (``wall_s``: its receive stamp, lockstep; see :meth:`RxChecks.update`)."""
        return self.rx.update(decoded, t_s, wall_s)

    def receive_error_frame(self, frame: ErrorFrame, t_s: float) -> None:
        self.health.error_frame(frame, t_s)

    def sender(self, send: Callable[[can.Message], Any]) -> SafeSender:
        """A :class:`SafeSender` around ``send`` with this layer's allow-list and bus health."""
        return SafeSender(send, self.params.bus, allow=self.gate.allow_id, health=self.health)

    # -- cycle --------------------------------------------------------------------------------

    def begin_cycle(self, t_s: float, *, run: bool, reset: bool = False, phase: int = Phase.FIRST_GEAR,
                    sample_t_s: float | None = None) -> CyclePlan:
        """The RX verdict and the state machine at ``t_s`` (freshness, timers); the Measurement is stamped
        ``sample_t_s`` (the core's clock), default ``t_s``."""
        rx = self.rx.evaluate(t_s, self.expect_locked(t_s, phase, armed=self.sm.armed), sample_t_s)
        bus_fault, bus_warn = self.health.bits(t_s)
        fault = rx.fault_bits | bus_fault
        reason = "; ".join(f"{k}: {v}" for k, v in rx.reasons.items()) if rx.reasons else (describe_bits(fault) if fault else "")
        out = self.sm.update(t_s, inputs_ok=rx.ok, fault_bits=fault, run=run, reset=reset, last_sent=self.gate.last, reason=reason)
        self._events = rx.warn_bits | bus_warn | (fault if not out.armed else 0)
        if out.armed_now:
            self.expect_locked.armed_at(t_s)
            m = rx.measurement
            if m is not None:
                self.gate.reset_reference(t_s - self.dt_s, m.t_ps_nm, m.force1_n, m.force2_n)
        self._last_rx = rx
        self._note_arming(t_s, run and out.state is SafetyState.DISARMED, rx.ok, fault, reason)
        return CyclePlan(out.state, out.armed, rx.measurement if out.armed else None, out.tripped, out.reset, rx)

    def _note_arming(self, t_s: float, waiting: bool, inputs_ok: bool, fault: int, reason: str) -> None:
        """Run requested, not armed, no latched fault: count the cycles and keep why (the inputs'
        reasons); said once after ``ARM_WAIT_REPORT_S`` -- a controller that never arms must say why."""
        if not waiting or inputs_ok:
            self._arm_wait_since = None
            return
        self.arm_refused_cycles += 1
        self.arm_refused_reason = reason or describe_bits(fault) or "inputs not usable"
        if self._arm_wait_since is None:
            self._arm_wait_since = t_s
        elif not self._arm_wait_reported and t_s - self._arm_wait_since >= ARM_WAIT_REPORT_S:
            self._arm_wait_reported = True
            LOG.warning("run requested but not armed for %.1f s: %s", t_s - self._arm_wait_since, self.arm_refused_reason)

    def end_cycle(self, t_s: float, cmd: Command | None) -> TxCommand:
        sm, gate = self.sm, self.gate
        abort = False
        result: GateResult | None = None
        if sm.armed:
            if cmd is None:
                abort = sm.trip(t_s, FaultBit.INTERNAL, gate.last, "armed cycle without a command")
            else:
                g = gate.check(t_s, cmd.t_ps_nm, cmd.force1_n, cmd.force2_n, armed=True, phase=cmd.phase)
                if g.hard:
                    abort = sm.trip(t_s, g.bits, gate.last, f"TX gate: {describe_bits(g.bits)}")
                else:
                    result = g
                self._events |= g.bits
        if result is None:
            t_ps, f1, f2 = sm.safe_command(t_s)
            result = gate.check(t_s, t_ps, f1, f2, armed=False)
            if result.hard:
                sm.trip(t_s, result.bits, gate.last, f"TX gate (not armed): {describe_bits(result.bits)}")
            self._events |= result.bits
        live = sm.live
        if sm.armed:  # the stuck-at excitation: commands the bench applies (not the fault ramp's)
            self.rx.note_command(result.force1_n, result.force2_n)
        else:
            self.rx.note_command(None)
        status = (sm.fault_bits | self._events) & 0xFFFF
        return TxCommand(
            result.t_ps_nm, result.force1_n, result.force2_n, live, sm.armed, sm.fault_bits, status, abort, result
        )

    def trip(self, t_s: float, bits: int, reason: str = "") -> bool:
        """Latch a fault found outside the cycle (supervisor stop between cycles, shutdown); True if it tripped now."""
        return self.sm.trip(t_s, bits, self.gate.last, reason)

    # -- queries ------------------------------------------------------------------------------

    @property
    def state(self) -> SafetyState:
        return self.sm.state

    def detect_bound_s(self, name: str) -> float:
        return self.rx.detect_bound_s(name)

    def stats(self) -> dict[str, Any]:
        sm = self.sm
        return {
            "state": sm.state.value,
            "fault_bits": sm.fault_bits,
            "fault": describe_bits(sm.fault_bits),
            "first_fault": describe_bits(sm.first_fault_bits),
            "trips": sm.trips,
            "resets": sm.resets,
            "resets_refused": sm.resets_refused,
            "tripped_s": sm.tripped_s,
            "safe_reached_s": sm.safe_reached_s,
            "transitions": [
                {"t_s": tr.t_s, "from": tr.source.value, "to": tr.target.value, "bits": tr.bits, "reason": tr.reason}
                for tr in sm.transitions
            ],
            "arm_refused": {"cycles": self.arm_refused_cycles, "reason": self.arm_refused_reason},
            "rx": self.rx.stats(),
            "gate": self.gate.stats(),
            "bus": self.health.stats(),
        }


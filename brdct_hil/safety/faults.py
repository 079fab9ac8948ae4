"""Fault state machine: DISARMED -> ARMED -> FAULT (latched, ramping) -> SAFE -> (reset) DISARMED.

Pure and clock-free; one :meth:`FaultStateMachine.update` per controller cycle plus
:meth:`FaultStateMachine.trip` for faults found later in the cycle (the TX gate).

* **DISARMED** (initial): the safe command is sent with ``CtrlMode`` safe. Arms when the
  supervisor requests ``run`` and every input has been usable (fresh and plausible) for
  ``arm_fresh_s``. Input faults here block arming but are not latched.
* **ARMED**: the core runs and its gated command is sent live. Any fault reason (RX, bus, gate
  hard violation, supervisor ``stop``) trips: the reason bits are latched (``fault_bits``; the
  first reason is kept in ``first_fault_bits``), the caller aborts the shift
  (``ShiftController.abort``) because :attr:`SafetyOutput.tripped` is set.
* **FAULT** (latched): the safe ramp runs from the last command sent: PMSM torque to zero at
  ``torque_ramp_nm_s`` first; only once a zero torque has been sent do both actuators move to
  ``safe_force_n`` at ``force_ramp_n_s``. The ramp is sent live (``CtrlMode`` armed/lockstep) so
  the bench follows it; reasons found meanwhile are OR-ed into ``fault_bits``.
* **SAFE** (latched): the ramp is complete; the safe command is sent with ``CtrlMode`` safe.
  A supervisor reset request (rising edge, the caller detects it) is honoured only here and only
  after every input has been usable for ``rearm_fresh_s``; it clears the faults and returns to
  DISARMED (:attr:`SafetyOutput.reset`: the caller builds a fresh core), and straight on to ARMED
  in the same cycle when ``run`` is still requested. A reset that comes too early is refused and
  counted, and must be requested again.

Every transition is recorded with its time and reason (:attr:`FaultStateMachine.transitions`);
:meth:`FaultStateMachine.time_in_state` is the time since the last one.

Ramps step once per call (``rate * dt_s``) so their duration is a number of cycles, independent
of clock jitter; a late cycle makes them slower, never faster.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from brdct_hil.bus.contract import FaultBit
from brdct_hil.safety.config import SafeStateParams

__all__ = ["FaultStateMachine", "SafetyOutput", "SafetyState", "Transition", "describe_bits"]


class SafetyState(enum.Enum):
    DISARMED = "disarmed"
    ARMED = "armed"
    FAULT = "fault"  # latched, safe ramp in progress
    SAFE = "safe"  # latched, safe state reached


@dataclass(frozen=True, slots=True)
class Transition:
    t_s: float
    source: SafetyState
    target: SafetyState
    bits: int
    reason: str


@dataclass(frozen=True, slots=True)
class SafetyOutput:
    """What the caller does this cycle.

    ``armed``: run the core and send its gated command. ``live``: CTRL_CMD carries live values
    (``CtrlMode`` armed/lockstep): ARMED and the FAULT ramp; DISARMED and SAFE send ``CtrlMode``
    safe. ``tripped``: a fault was latched in this call (abort the shift). ``reset``: a reset was
    accepted (build a fresh core). ``armed_now``: armed in this call (bumpless gate reference).
    """

    state: SafetyState
    armed: bool
    live: bool
    fault_bits: int
    tripped: bool = False
    reset: bool = False
    armed_now: bool = False


#: (value, name) of every FaultBit as plain ints: no enum arithmetic per call (it ran every cycle).
_BIT_NAMES = tuple((int(b), b.name) for b in FaultBit if b.name)


def describe_bits(bits: int) -> str:
    """``"RX_TIMEOUT|HOLD_LIMIT"`` (``"none"`` for 0)."""
    bits = int(bits)
    names = [name for value, name in _BIT_NAMES if bits & value] if bits else None
    return "|".join(names) if names else "none"


def _toward(value: float, target: float, step: float) -> float:
    if value < target:
        return min(value + step, target)
    if value > target:
        return max(value - step, target)
    return target


class FaultStateMachine:
    """The controller's safety states (see the module docstring)."""

    def __init__(self, params: SafeStateParams, *, dt_s: float, t0_s: float = 0.0) -> None:
        self.params = params
        self.dt_s = dt_s
        self.state = SafetyState.DISARMED
        self.fault_bits = 0
        self.first_fault_bits = 0
        self.transitions: list[Transition] = []
        self._since = t0_s
        self._ok_since: float | None = None
        self._ramp = [0.0, params.safe_force_n, params.safe_force_n]
        self._t_step = params.torque_ramp_nm_s * dt_s
        self._f_step = params.force_ramp_n_s * dt_s
        self.trips = 0
        self.resets = 0
        self.resets_refused = 0
        self.safe_reached_s: float | None = None
        self.tripped_s: float | None = None

    # -- queries -------------------------------------------------------------------------------

    @property
    def armed(self) -> bool:
        return self.state is SafetyState.ARMED

    @property
    def live(self) -> bool:
        return self.state in (SafetyState.ARMED, SafetyState.FAULT)

    @property
    def latched(self) -> bool:
        return self.state in (SafetyState.FAULT, SafetyState.SAFE)

    def time_in_state(self, t_s: float) -> float:
        return t_s - self._since

    def inputs_ok_for(self, t_s: float) -> float:
        """How long the inputs have been usable without a break (0 when they are not)."""
        return 0.0 if self._ok_since is None else t_s - self._ok_since

    # -- transitions ----------------------------------------------------------------------------

    def _go(self, t_s: float, target: SafetyState, bits: int, reason: str) -> None:
        self.transitions.append(Transition(t_s, self.state, target, int(bits), reason))
        self.state = target
        self._since = t_s

    def trip(self, t_s: float, bits: int, last_sent: tuple[float, float, float], reason: str = "") -> bool:
        """Latch a fault with ``bits``; the ramp starts from ``last_sent``. True when this call tripped.

        Already latched: the bits are added. DISARMED: a hard fault latches too (nothing may arm
        until a reset); the ramp then starts from the (safe) command last sent.
        """
        bits = int(bits) or int(FaultBit.INTERNAL)
        if self.latched:
            self.fault_bits |= bits
            return False
        self.fault_bits = self.first_fault_bits = bits
        self.trips += 1
        self.tripped_s = t_s
        self.safe_reached_s = None
        self._ramp = list(last_sent)
        self._go(t_s, SafetyState.FAULT, bits, reason or describe_bits(bits))
        return True

    def update(
        self,
        t_s: float,
        *,
        inputs_ok: bool,
        fault_bits: int = 0,
        run: bool,
        reset: bool = False,
        last_sent: tuple[float, float, float] = (0.0, 0.0, 0.0),
        reason: str = "",
    ) -> SafetyOutput:
        """One cycle: input verdict, fault reasons, supervisor run request and reset edge."""
        ok = inputs_ok and not fault_bits
        if ok:
            if self._ok_since is None:
                self._ok_since = t_s
        else:
            self._ok_since = None
        state = self.state
        tripped = reset_done = armed_now = False
        if state is SafetyState.DISARMED:
            if run and ok and self.inputs_ok_for(t_s) >= self.params.arm_fresh_s - 1e-12:
                self._go(t_s, SafetyState.ARMED, 0, "run requested, inputs usable")
                armed_now = True
        elif state is SafetyState.ARMED:
            bits = int(fault_bits) or (0 if inputs_ok else int(FaultBit.INTERNAL))
            if bits:
                tripped = self.trip(t_s, bits, last_sent, reason)
            elif not run:
                tripped = self.trip(t_s, FaultBit.SUPERVISOR_STOP, last_sent, "supervisor stop")
        else:
            if fault_bits:
                self.fault_bits |= int(fault_bits)
            if reset:
                if state is SafetyState.SAFE and ok and self.inputs_ok_for(t_s) >= self.params.rearm_fresh_s - 1e-12:
                    self.fault_bits = self.first_fault_bits = 0
                    self.resets += 1
                    self._go(t_s, SafetyState.DISARMED, 0, "reset")
                    reset_done = True
                    if run and self.inputs_ok_for(t_s) >= self.params.arm_fresh_s - 1e-12:
                        self._go(t_s, SafetyState.ARMED, 0, "run requested, inputs usable (after reset)")
                        armed_now = True
                else:
                    self.resets_refused += 1
        return SafetyOutput(self.state, self.armed, self.live, self.fault_bits, tripped, reset_done, armed_now)

    # -- commands ---------------------------------------------------------------------------------

    def safe_command(self, t_s: float) -> tuple[float, float, float]:
        """The command of a not-armed cycle: the ramp step in FAULT, the safe command otherwise.

        Call once per cycle (the ramp advances one step per call). Reaching the end of the ramp
        moves FAULT -> SAFE.
        """
        safe = self.params.safe_force_n
        if self.state is not SafetyState.FAULT:
            return (0.0, safe, safe)
        ramp = self._ramp
        if ramp[0] != 0.0:
            ramp[0] = _toward(ramp[0], 0.0, self._t_step)  # forces frozen until a zero torque was sent
        else:
            ramp[1] = _toward(ramp[1], safe, self._f_step)
            ramp[2] = _toward(ramp[2], safe, self._f_step)
        if ramp[0] == 0.0 and ramp[1] == safe and ramp[2] == safe:
            self.safe_reached_s = t_s
            self._go(t_s, SafetyState.SAFE, self.fault_bits, "safe state reached")
        return (ramp[0], ramp[1], ramp[2])

    def ramp_bound_s(self, t_ps_nm: float, force1_n: float, force2_n: float) -> float:
        """Cycles (as seconds) the ramp from this command to the safe state takes, worst case +1 cycle."""
        p = self.params
        n_t = -(-abs(t_ps_nm) // self._t_step) if t_ps_nm else 0
        n_f = max(-(-abs(force1_n - p.safe_force_n) // self._f_step), -(-abs(force2_n - p.safe_force_n) // self._f_step))
        return (n_t + n_f + 1) * self.dt_s

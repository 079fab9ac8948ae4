"""TX gate: the last check before any frame leaves the controller (commaai panda ``tx_hook`` style).

Pure and clock-free. :meth:`TxGate.check` takes the command the core (or the safe-state ramp)
wants to send and returns a :class:`GateResult`: the command that may be sent, possibly clamped,
and :class:`~brdct_hil.bus.contract.FaultBit` violation bits; ``hard`` violations are faults.

Rules, in this order:

1. **Finite**: a NaN/inf value is ``INTERNAL`` (hard); the previous command is repeated.
2. **Armed** (the core is live):

   * absolute limits ``t_ps_min_nm..t_ps_max_nm``, ``force_min_n..force_max_n``: clamp,
     ``CMD_LIMIT`` (soft);
   * rate limits: at most ``rate * sample_time_s`` per cycle (``rate_max_gap_cycles`` steps after
     a late cycle) from the previous command: clamp, ``RATE_LIMIT`` (soft);
   * tie-up guard on the resulting forces: each clutch's torque capacity is estimated from its
     commanded force (:class:`CapacityEstimator`: inverse of the nominal ball-ramp
     ``force_for_torque`` at ``tie_up.mu``). In the torque phase ``cap1 + cap2 <= tp_gain |T_ps|
     + tp_margin_nm``; in every other phase ``min(cap1, cap2) <= single_capacity_nm`` (at most one
     clutch holds more than a small capacity). A violation is ``TIE_UP`` (hard); the previous
     command is repeated.

3. **Not armed** (disarmed, or the fault ramp): nothing but safe-state commands. A command is
   safe-ward when its PMSM torque lies between the previous torque and 0, and its forces equal
   the previous forces until the previous torque is 0 (then the torque must stay 0 and each
   force lie between its previous value and the safe force): torque to zero first, strictly
   before the actuators move. The same rate limits apply. Any
   other command is ``INTERNAL`` (hard) and is projected onto the safe-ward set.

The previous command (:attr:`TxGate.last`) is what the gate last let through; at arming,
:meth:`TxGate.reset_reference` sets it to the measured actuator state so that the first armed
command is rate-limited from where the bench really is (bumpless).

:meth:`TxGate.allow_id` is the allow-list: only the configured frames (CTRL_CMD, CTRL_STATUS)
may be sent by the controller.
"""

from __future__ import annotations

import bisect
import math
from typing import NamedTuple

from brdct_hil.bus.codec import BusCodec, frame_key
from brdct_hil.bus.contract import FaultBit
from brdct_hil.model.ballramp import BallRamp
from brdct_hil.model.signals import Phase
from brdct_hil.safety.config import TieUpParams, TxGateParams

__all__ = ["HARD_BITS", "CapacityEstimator", "GateResult", "TxGate"]

#: Violations that are faults (the rest are clamps reported in CTRL_STATUS).
HARD_BITS = int(FaultBit.TIE_UP | FaultBit.INTERNAL)


class GateResult(NamedTuple):
    t_ps_nm: float
    force1_n: float
    force2_n: float
    bits: int = 0  # FaultBit violations (CMD_LIMIT, RATE_LIMIT soft; TIE_UP, INTERNAL hard)
    hard: bool = False
    cap1_nm: float = 0.0  # capacity estimates of the returned forces
    cap2_nm: float = 0.0

    @property
    def clamped(self) -> bool:
        return bool(self.bits & (FaultBit.CMD_LIMIT | FaultBit.RATE_LIMIT))


class CapacityEstimator:
    """Torque capacity [N m] a clutch reaches in equilibrium under actuator force ``F`` [N].

    The inverse of :meth:`BallRamp.force_for_torque` at friction ``mu`` (monotonic: more torque
    needs more force), tabulated once over ``0..max_torque_nm`` and interpolated linearly.
    Forces below ``force_for_torque(0)`` (the plate does not reach the touch point) give 0;
    forces above the table extrapolate with the last slope (conservative: keeps growing).
    """

    __slots__ = ("forces", "torques", "slope")

    def __init__(self, ramp: BallRamp, mu: float, *, max_force_n: float, points: int = 2048) -> None:
        t_hi = 10.0
        while ramp.force_for_torque(t_hi, mu) < max_force_n and t_hi < 1e7:
            t_hi *= 2.0
        torques = [t_hi * i / (points - 1) for i in range(points)]
        forces = [ramp.force_for_torque(t, mu) for t in torques]
        if any(b <= a for a, b in zip(forces, forces[1:])):
            raise ValueError("force_for_torque is not strictly increasing: no capacity estimate")
        self.torques = torques
        self.forces = forces
        self.slope = (torques[-1] - torques[-2]) / (forces[-1] - forces[-2])

    def __call__(self, force_n: float) -> float:
        forces = self.forces
        if force_n <= forces[0]:
            return 0.0
        if force_n >= forces[-1]:
            return self.torques[-1] + (force_n - forces[-1]) * self.slope
        i = bisect.bisect_right(forces, force_n)
        f0, f1 = forces[i - 1], forces[i]
        t0, t1 = self.torques[i - 1], self.torques[i]
        return t0 + (t1 - t0) * (force_n - f0) / (f1 - f0)


def _clamp(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


def _between(v: float, a: float, b: float) -> float:
    """``v`` projected onto the closed interval spanned by ``a`` and ``b``."""
    return _clamp(v, a, b) if a <= b else _clamp(v, b, a)


class TxGate:
    """The controller's TX gate (see the module docstring for the rules)."""

    def __init__(
        self,
        codec: BusCodec,
        params: TxGateParams,
        ramp: BallRamp,
        *,
        dt_s: float,
        safe_force_n: float,
    ) -> None:
        self.params = params
        self.dt_s = dt_s
        self.safe_force_n = safe_force_n
        self.allowed_keys = frozenset(codec.key(n) for n in params.allowed_frames)  # (ID, ID format)
        tie: TieUpParams = params.tie_up
        self.capacity = CapacityEstimator(ramp, tie.mu, max_force_n=max(abs(params.force_max_n), abs(params.force_min_n)))
        self._t_step = params.t_ps_rate_nm_s * dt_s
        self._f_step = params.force_rate_n_s * dt_s
        self.last: tuple[float, float, float] = (0.0, safe_force_n, safe_force_n)
        self._t_last: float | None = None
        self.violations: dict[str, int] = {}
        self.checked = 0
        self.refused_ids = 0

    # -- allow-list ---------------------------------------------------------------------------

    def allow_id(self, arbitration_id: int, extended: bool = False) -> bool:
        """True when the controller may send ``arbitration_id`` (a 29-bit ID when ``extended``)."""
        if frame_key(arbitration_id, extended) in self.allowed_keys:
            return True
        self.refused_ids += 1
        return False

    # -- reference ------------------------------------------------------------------------------

    def reset_reference(self, t_s: float | None, t_ps_nm: float, force1_n: float, force2_n: float) -> None:
        """Set the previous command (bumpless arming from the measured actuator state)."""
        values = (t_ps_nm, force1_n, force2_n)
        if all(math.isfinite(v) for v in values):
            p = self.params
            self.last = (
                _clamp(t_ps_nm, p.t_ps_min_nm, p.t_ps_max_nm),
                _clamp(force1_n, p.force_min_n, p.force_max_n),
                _clamp(force2_n, p.force_min_n, p.force_max_n),
            )
        self._t_last = t_s

    def _steps(self, t_s: float) -> tuple[float, float]:
        last = self._t_last
        n = 1.0
        if last is not None:
            n = _clamp(round((t_s - last) / self.dt_s), 1.0, float(self.params.rate_max_gap_cycles))
        return self._t_step * n, self._f_step * n

    # -- the check --------------------------------------------------------------------------------

    def check(self, t_s: float, t_ps_nm: float, force1_n: float, force2_n: float, *, armed: bool, phase: int = Phase.FIRST_GEAR) -> GateResult:
        """Gate one command at ``t_s``; the returned values are what may be sent."""
        self.checked += 1
        t_step, f_step = self._steps(t_s)
        self._t_last = t_s
        t0, a0, b0 = self.last
        if not (math.isfinite(t_ps_nm) and math.isfinite(force1_n) and math.isfinite(force2_n)):
            return self._reject(FaultBit.INTERNAL, "non_finite")
        if armed:
            return self._armed(t_ps_nm, force1_n, force2_n, phase, t0, a0, b0, t_step, f_step)
        return self._not_armed(t_ps_nm, force1_n, force2_n, t0, a0, b0, t_step, f_step)

    def _armed(
        self, t: float, f1: float, f2: float, phase: int, t0: float, a0: float, b0: float, t_step: float, f_step: float
    ) -> GateResult:
        p = self.params
        bits = 0
        tc, f1c, f2c = _clamp(t, p.t_ps_min_nm, p.t_ps_max_nm), _clamp(f1, p.force_min_n, p.force_max_n), _clamp(f2, p.force_min_n, p.force_max_n)
        if (tc, f1c, f2c) != (t, f1, f2):
            bits |= FaultBit.CMD_LIMIT
            self._count("cmd_limit")
        tr, f1r, f2r = _clamp(tc, t0 - t_step, t0 + t_step), _clamp(f1c, a0 - f_step, a0 + f_step), _clamp(f2c, b0 - f_step, b0 + f_step)
        if (tr, f1r, f2r) != (tc, f1c, f2c):
            bits |= FaultBit.RATE_LIMIT
            self._count("rate_limit")
        cap1, cap2 = self.capacity(f1r), self.capacity(f2r)
        tie = self.params.tie_up
        if phase == Phase.TORQUE_PHASE:
            tied = cap1 + cap2 > tie.tp_gain * abs(tr) + tie.tp_margin_nm
        else:
            tied = min(cap1, cap2) > tie.single_capacity_nm
        if tied:
            return self._reject(bits | FaultBit.TIE_UP, "tie_up")
        self.last = (tr, f1r, f2r)
        return GateResult(tr, f1r, f2r, int(bits), False, cap1, cap2)

    def _not_armed(
        self, t: float, f1: float, f2: float, t0: float, a0: float, b0: float, t_step: float, f_step: float
    ) -> GateResult:
        safe = self.safe_force_n
        bits = 0
        # the safe-ward set: torque between t0 and 0; the forces frozen until the previous torque is 0,
        # then between the previous force and the safe force
        ts = _between(t, t0, 0.0)
        if t0 == 0.0:
            f1s, f2s = _between(f1, a0, safe), _between(f2, b0, safe)
        else:
            f1s, f2s = a0, b0
        if (ts, f1s, f2s) != (t, f1, f2):
            bits |= FaultBit.INTERNAL
            self._count("not_armed")
        tr = _clamp(ts, t0 - t_step, t0 + t_step)
        f1r, f2r = _clamp(f1s, a0 - f_step, a0 + f_step), _clamp(f2s, b0 - f_step, b0 + f_step)
        if (tr, f1r, f2r) != (ts, f1s, f2s):
            bits |= FaultBit.RATE_LIMIT
            self._count("rate_limit")
        self.last = (tr, f1r, f2r)
        return GateResult(tr, f1r, f2r, int(bits), bool(bits & HARD_BITS), self.capacity(f1r), self.capacity(f2r))

    def _reject(self, bits: int, kind: str) -> GateResult:
        self._count(kind)
        t0, a0, b0 = self.last
        return GateResult(t0, a0, b0, int(bits), True, self.capacity(a0), self.capacity(b0))

    def _count(self, kind: str) -> None:
        self.violations[kind] = self.violations.get(kind, 0) + 1

    def stats(self) -> dict[str, object]:
        return {"checked": self.checked, "violations": dict(self.violations), "refused_ids": self.refused_ids}

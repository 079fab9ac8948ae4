"""Shift references: torque-phase ramps and smooth inertia-phase references (paper Sec. II-A, V).

Torque phase (TP): the two clutch torques cross linearly, open loop. Inertia phase (IP):
slip speed and drive torque follow smooth (quintic, C2) transitions that end with zero
slip rate and zero slip acceleration, so that the lock-up is jerk-free.
"""

from __future__ import annotations

from dataclasses import dataclass


def quintic_blend(tau: float) -> tuple[float, float, float]:
    """``h(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5`` on [0, 1] and its first two derivatives.

    ``h(0) = 0``, ``h(1) = 1``; ``h' = h'' = 0`` at both ends.
    """
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0
    t2 = tau * tau
    t3 = t2 * tau
    h = t3 * (10.0 - 15.0 * tau + 6.0 * t2)
    dh = 30.0 * t2 * (1.0 - tau) * (1.0 - tau)
    ddh = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau)
    return h, dh, ddh


@dataclass(frozen=True)
class SmoothTransition:
    """``r(t) = start + (end - start) h((t - t0)/duration)`` with ``h`` of :func:`quintic_blend`."""

    t0_s: float
    duration_s: float
    start: float
    end: float

    def __call__(self, t_s: float) -> tuple[float, float]:
        """Value and time derivative at ``t_s``."""
        h, dh, _ = quintic_blend((t_s - self.t0_s) / self.duration_s)
        span = self.end - self.start
        return self.start + span * h, span * dh / self.duration_s


@dataclass(frozen=True)
class TorqueCrossing:
    """Linear TP hand-over: on-coming ``0 -> T0``, off-going capacity ``T0 (1 + margin) -> 0``."""

    t0_s: float
    duration_s: float
    torque0_nm: float
    margin: float

    def __call__(self, t_s: float) -> tuple[float, float]:
        """``(off-going capacity, on-coming torque)`` at ``t_s`` [N m]."""
        frac = min(max((t_s - self.t0_s) / self.duration_s, 0.0), 1.0)
        return self.torque0_nm * (1.0 - frac) * (1.0 + self.margin), self.torque0_nm * frac


@dataclass(frozen=True)
class QuinticTransition:
    """Quintic from ``(p0, v0, a0)`` at ``t0`` to ``(p1, 0, 0)`` at ``t0 + duration``.

    Starts with the measured rate (no kink at the hand-over from the torque phase) and ends
    with zero rate and zero acceleration (jerk-free lock-up).
    """

    t0_s: float
    duration_s: float
    p0: float
    v0: float
    p1: float
    a0: float = 0.0

    def _coeffs(self) -> tuple[float, float, float, float, float, float]:
        t = self.duration_s
        c0, c1, c2 = self.p0, self.v0, 0.5 * self.a0
        # remaining conditions at t: p = p1, v = 0, a = 0 -> solve for c3, c4, c5
        dp = self.p1 - (c0 + c1 * t + c2 * t * t)
        dv = -(c1 + 2.0 * c2 * t)
        da = -(2.0 * c2)
        t2, t3 = t * t, t * t * t
        c3 = (10.0 * dp - 4.0 * dv * t + 0.5 * da * t2) / t3
        c4 = (-15.0 * dp + 7.0 * dv * t - da * t2) / (t3 * t)
        c5 = (6.0 * dp - 3.0 * dv * t + 0.5 * da * t2) / (t3 * t2)
        return c0, c1, c2, c3, c4, c5

    def __post_init__(self) -> None:
        # once: the 1 kHz law evaluates it every sample (none for a zero duration: only the end value exists)
        object.__setattr__(self, "_c", self._coeffs() if self.duration_s > 0.0 else None)

    def __call__(self, t_s: float) -> tuple[float, float]:
        """Value and time derivative at ``t_s`` (held at the end value afterwards)."""
        tau = min(max(t_s - self.t0_s, 0.0), self.duration_s)
        if t_s - self.t0_s >= self.duration_s:
            return self.p1, 0.0
        c0, c1, c2, c3, c4, c5 = self._c if self._c is not None else self._coeffs()  # type: ignore[attr-defined]
        p = c0 + tau * (c1 + tau * (c2 + tau * (c3 + tau * (c4 + tau * c5))))
        v = c1 + tau * (2 * c2 + tau * (3 * c3 + tau * (4 * c4 + tau * 5 * c5)))
        return p, v

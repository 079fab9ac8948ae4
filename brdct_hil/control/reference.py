"""Shift references: torque-phase ramps and smooth inertia-phase references (paper Sec. II-A, V).

Torque phase (TP): the two clutch torques cross linearly, open loop. Inertia phase (IP):
slip speed and drive torque follow smooth (quintic, C2) transitions that end with zero
slip rate and zero slip acceleration, so that the lock-up is jerk-free.

The relations are plain functions (:func:`quintic_blend`, :func:`quintic_coefficients`,
:func:`quintic_at`, :func:`torque_crossing`): the controller's sample
(:mod:`brdct_hil.control.core_kernel`) runs them, compiled or not; the dataclasses below are
their object form.
"""

from __future__ import annotations

from dataclasses import dataclass


def py_max(a: float, b: float) -> float:
    """``max(a, b)`` as CPython's builtin picks (the first unless the second is greater)."""
    return b if b > a else a


def py_min(a: float, b: float) -> float:
    """``min(a, b)`` as CPython's builtin picks (the first unless the second is smaller)."""
    return b if b < a else a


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


def quintic_coefficients(
    duration_s: float, p0: float, v0: float, p1: float, a0: float
) -> tuple[float, float, float, float, float, float]:
    """``c0..c5`` of the quintic from ``(p0, v0, a0)`` at 0 to ``(p1, 0, 0)`` at ``duration_s`` (> 0)."""
    t = duration_s
    c0, c1, c2 = p0, v0, 0.5 * a0
    # remaining conditions at t: p = p1, v = 0, a = 0 -> solve for c3, c4, c5
    dp = p1 - (c0 + c1 * t + c2 * t * t)
    dv = -(c1 + 2.0 * c2 * t)
    da = -(2.0 * c2)
    t2, t3 = t * t, t * t * t
    c3 = (10.0 * dp - 4.0 * dv * t + 0.5 * da * t2) / t3
    c4 = (-15.0 * dp + 7.0 * dv * t - da * t2) / (t3 * t)
    c5 = (6.0 * dp - 3.0 * dv * t + 0.5 * da * t2) / (t3 * t2)
    return c0, c1, c2, c3, c4, c5


def quintic_at(
    t_rel_s: float, duration_s: float, p1: float, c0: float, c1: float, c2: float, c3: float, c4: float, c5: float
) -> tuple[float, float]:
    """Value and time derivative ``t_rel_s`` after the start (held at ``p1`` from ``duration_s`` on)."""
    if t_rel_s >= duration_s:
        return p1, 0.0
    tau = py_min(py_max(t_rel_s, 0.0), duration_s)
    p = c0 + tau * (c1 + tau * (c2 + tau * (c3 + tau * (c4 + tau * c5))))
    v = c1 + tau * (2 * c2 + tau * (3 * c3 + tau * (4 * c4 + tau * 5 * c5)))
    return p, v


def torque_crossing(t_s: float, t0_s: float, duration_s: float, torque0_nm: float, margin: float) -> tuple[float, float]:
    """Linear TP hand-over at ``t_s``: ``(off-going capacity, on-coming torque)`` [N m]."""
    frac = py_min(py_max((t_s - t0_s) / duration_s, 0.0), 1.0)
    return torque0_nm * (1.0 - frac) * (1.0 + margin), torque0_nm * frac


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
        return torque_crossing(t_s, self.t0_s, self.duration_s, self.torque0_nm, self.margin)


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

    def __post_init__(self) -> None:
        # once (none for a zero duration: only the end value exists)
        c = quintic_coefficients(self.duration_s, self.p0, self.v0, self.p1, self.a0) if self.duration_s > 0.0 else (0.0,) * 6
        object.__setattr__(self, "_c", c)

    def __call__(self, t_s: float) -> tuple[float, float]:
        """Value and time derivative at ``t_s`` (held at the end value afterwards)."""
        return quintic_at(t_s - self.t0_s, self.duration_s, self.p1, *self._c)  # type: ignore[attr-defined]

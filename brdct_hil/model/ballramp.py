"""Ball-ramp actuator kinematics of one BR-DCT clutch, paper eq. 4-19.

Pure functions of the angle ``theta`` (the ball-ramp actuation angle ``theta_BR``, eq. 9)
and the actuator force ``F_a``; plain Python floats so that the 1 ms control step and the
0.1 ms plant step stay fast. Shared physics: the controller evaluates it with its nominal
:class:`~brdct_hil.params.BallRampParams`, the virtual bench (``sim_ecu``) with its truth set.

Static free-body balance of the pressure plate (eq. 4, 5 with the inertia terms dropped),
eliminating the ball reaction ``F_b``, gives eq. 15 per friction interface::

    T_c = R_b tan(a) N - F_a (L R_a + R_b tan(a)) + F_s (R_s sin(b) + R_b cos(b) tan(a))

and with ``T_c = mu N R_c`` (eq. 7) the normal force of eq. 13. (The printed eq. 12-14
carry a sign slip on the ``F_s`` term; eq. 15 is consistent with eq. 4-5.) With
``surfaces`` friction interfaces (paper: 2) the clutch torque is eq. 18-19::

    T_c = f2(theta) - f1(theta) F_a,   f1 = 2 (L R_a + R_b tan a),
                                        f2 = 2 F_s (R_s sin b + R_b cos b tan a) + 2 R_b N tan a
"""

from __future__ import annotations

import math
from collections.abc import Callable

from brdct_hil.params import BallRampParams

#: Indices into :attr:`BallRamp.c`, the constants the plant's compiled step reads too.
RBT, TOUCH, K1, K2, A0, A_SLOPE, MU_L, AF, B, BF, R_A, R_S, FS0, KS, BETA0, KBETA, THETA_MAX, N, R_C = range(19)
#: Angles whose f1/f2 a BallRamp remembers (emptied when full: a step needs at most three).
_MEMO_ANGLES = 8


# The ramp relations used inside the plant's integration step, written once as plain functions
# of ``(theta, c)`` so that :mod:`sim_ecu.plant_kernel` can compile the very same source
# (``c`` = the constants tuple of :class:`BallRamp`, or its float64 array).
def lever_ratio_of(theta: float, c) -> float:  # type: ignore[no-untyped-def]
    """``L(theta)`` of eq. 11 (lever arm ``a = a0 + a_slope theta``)."""
    a, mu = c[A0] + c[A_SLOPE] * theta, c[MU_L]
    return (mu * mu * c[AF] + a + mu * (c[B] - c[BF])) / (mu * mu * c[BF] + c[B] + mu * (c[AF] - a))


def spring_force_of(theta: float, c) -> float:  # type: ignore[no-untyped-def]
    """Return spring force ``F_s(theta)`` [N]."""
    return c[FS0] + c[KS] * theta


def normal_force_of(theta: float, c) -> float:  # type: ignore[no-untyped-def]
    """Disk normal force ``N(theta)`` [N]: 0 before the touch point."""
    delta = c[RBT] * (theta - c[TOUCH])
    if delta <= 0.0:
        return 0.0
    return delta * (c[K1] + c[K2] * delta)


def g_force_of(theta: float, c) -> float:  # type: ignore[no-untyped-def]
    """``L R_a + R_b tan(alpha)`` [m]: the actuator-force lever of eq. 15."""
    return lever_ratio_of(theta, c) * c[R_A] + c[RBT]


def g_spring_of(theta: float, c) -> float:  # type: ignore[no-untyped-def]
    """``R_s sin(beta) + R_b cos(beta) tan(alpha)`` [m], ``beta = beta0 + k_beta theta``."""
    beta = c[BETA0] + c[KBETA] * theta
    return c[R_S] * math.sin(beta) + c[RBT] * math.cos(beta)


def torque_capacity_of(theta: float, mu: float, c) -> float:  # type: ignore[no-untyped-def]
    """Slipping clutch torque ``surfaces mu R_c N(theta)`` (eq. 7) [N m]."""
    return c[N] * mu * c[R_C] * normal_force_of(theta, c)


def f1_of(theta: float, c) -> float:  # type: ignore[no-untyped-def]
    """``f1(theta)`` of eq. 18 [m] (generalised to ``surfaces`` interfaces)."""
    return c[N] * g_force_of(theta, c)


def f2_of(theta: float, c) -> float:  # type: ignore[no-untyped-def]
    """``f2(theta)`` of eq. 19 [N m]."""
    return c[N] * (spring_force_of(theta, c) * g_spring_of(theta, c) + c[RBT] * normal_force_of(theta, c))


def clutch_torque_of(theta: float, force_n: float, c) -> float:  # type: ignore[no-untyped-def]
    """Clutch torque ``f2 - f1 F_a`` (eq. 15, 18-19) [N m]."""
    return f2_of(theta, c) - f1_of(theta, c) * force_n


def friction_coefficient_of(theta: float, force_n: float, c) -> float:  # type: ignore[no-untyped-def]
    """``mu = T_c / (surfaces R_c N)`` of eq. 14; NaN where the clutch is open (``N <= 1 N``)."""
    normal = normal_force_of(theta, c)
    if normal <= 1.0:
        return math.nan
    return clutch_torque_of(theta, force_n, c) / (c[N] * c[R_C] * normal)


def angle_for_normal_force_of(normal_n: float, c) -> float:  # type: ignore[no-untyped-def]
    """Inverse of :func:`normal_force_of` for ``N > 0`` (the touch point for ``N <= 0``) [rad]."""
    if normal_n <= 0.0:
        return c[TOUCH]
    k1, k2 = c[K1], c[K2]
    if k2 > 0.0:
        delta = (-k1 + math.sqrt(k1 * k1 + 4.0 * k2 * normal_n)) / (2.0 * k2)
    else:
        delta = normal_n / k1
    return c[TOUCH] + delta / c[RBT]


def force_for_torque_of(torque_nm: float, mu: float, c) -> float:  # type: ignore[no-untyped-def]
    """Actuator force whose equilibrium gives the clutch torque ``torque_nm`` (eq. 7, 13, 15) [N];
    see :meth:`BallRamp.force_for_torque`."""
    if torque_nm <= 0.0:
        torque_nm = 0.0
    theta = angle_for_normal_force_of(torque_nm / (c[N] * mu * c[R_C]), c)
    return (f2_of(theta, c) - torque_nm) / f1_of(theta, c)


class BallRamp:
    """Kinematics of one clutch actuator (eq. 6-19) with precomputed constants."""

    __slots__ = (
        "p",
        "n",
        "r_c",
        "r_a",
        "r_s",
        "rbt",
        "mu_l",
        "a0",
        "a_slope",
        "b",
        "af",
        "bf",
        "fs0",
        "ks",
        "beta0",
        "kbeta",
        "theta_touch",
        "theta_max",
        "k1",
        "k2",
        "c",
        "_f1_at",
        "_f2_at",
    )

    def __init__(self, p: BallRampParams) -> None:
        self.p = p
        self.n = float(p.surfaces)
        self.r_c = p.r_c_m
        self.r_a = p.r_a_m
        self.r_s = p.r_s_m
        self.rbt = p.r_b_m * math.tan(p.ramp_angle_rad)  # R_b tan(alpha) [m]
        self.mu_l = p.mu_lever
        self.a0 = p.lever_a_m
        self.a_slope = p.lever_a_slope_m_rad
        self.b = p.lever_b_m
        self.af = p.lever_af_m
        self.bf = p.lever_bf_m
        self.fs0 = p.spring_preload_n
        self.ks = p.spring_rate_n_rad
        self.beta0 = math.radians(p.spring_angle0_deg)
        self.kbeta = p.spring_angle_slope
        self.theta_touch = p.theta_touch_rad
        self.theta_max = p.theta_max_rad
        self.k1 = p.disk_k1_n_m
        self.k2 = p.disk_k2_n_m2
        consts = {RBT: self.rbt, TOUCH: self.theta_touch, K1: self.k1, K2: self.k2, A0: self.a0,
                  A_SLOPE: self.a_slope, MU_L: self.mu_l, AF: self.af, B: self.b, BF: self.bf,
                  R_A: self.r_a, R_S: self.r_s, FS0: self.fs0, KS: self.ks, BETA0: self.beta0,
                  KBETA: self.kbeta, THETA_MAX: self.theta_max, N: self.n, R_C: self.r_c}  # fmt: skip
        self.c = tuple(float(consts[i]) for i in range(len(consts)))
        # f1/f2 of the last few angles asked for: one controller step asks for them at the measured
        # angle (eq. 14, 15, the law), the previous sample's angle (the estimator's late inputs) and
        # the law's target angle; pure functions, so a repeat is free
        self._f1_at: dict[float, float] = {}
        self._f2_at: dict[float, float] = {}

    # -- lever (eq. 10-11) ----------------------------------------------------------------
    def lever_arm_a(self, theta: float) -> float:
        """Moment arm ``a`` of the release-bearing force; the lever turns with the ramp."""
        return self.a0 + self.a_slope * theta

    def lever_ratio(self, theta: float) -> float:
        """``L(theta)``: actuator rotational force per actuator force, eq. 11."""
        return lever_ratio_of(theta, self.c)

    def release_bearing_ratio(self, theta: float) -> float:
        """``T_r^a(theta) = F_a / F_r``, eq. 10."""
        a, mu = self.lever_arm_a(theta), self.mu_l
        return 1.0 + mu * (mu * self.bf - a) / (mu * self.af + self.b)

    # -- return spring and disk compression (pre-defined kinematics) ---------------------
    def spring_force(self, theta: float) -> float:
        """Return spring force ``F_s(theta)`` [N]."""
        return spring_force_of(theta, self.c)

    def spring_angle(self, theta: float) -> float:
        """Return spring angle ``beta(theta)`` [rad]."""
        return self.beta0 + self.kbeta * theta

    def plate_travel(self, theta: float) -> float:
        """Pressure plate displacement ``x_p = R_b theta tan(alpha)``, eq. 8 [m]."""
        return self.rbt * theta

    def normal_force(self, theta: float) -> float:
        """Disk normal force ``N(theta)`` [N]: 0 before the touch point."""
        return normal_force_of(theta, self.c)

    def normal_force_slope(self, theta: float) -> float:
        """``dN/dtheta`` [N/rad]."""
        delta = self.rbt * (theta - self.theta_touch)
        if delta <= 0.0:
            return 0.0
        return self.rbt * (self.k1 + 2.0 * self.k2 * delta)

    def angle_for_normal_force(self, normal_n: float) -> float:
        """Inverse of :meth:`normal_force` for ``N > 0`` (touch point for ``N <= 0``)."""
        return angle_for_normal_force_of(normal_n, self.c)

    # -- torque relations (eq. 15, 18, 19) -------------------------------------------------
    def g_force(self, theta: float) -> float:
        """``L R_a + R_b tan(alpha)`` [m]: the actuator-force lever of eq. 15."""
        return g_force_of(theta, self.c)

    def g_spring(self, theta: float) -> float:
        """``R_s sin(beta) + R_b cos(beta) tan(alpha)`` [m]: the spring lever of eq. 15."""
        return g_spring_of(theta, self.c)

    def _remembered(self, memo: dict[float, float], theta: float, of: Callable[[float, tuple[float, ...]], float]) -> float:
        """``of(theta, c)``, remembered in ``memo`` for up to :data:`_MEMO_ANGLES` angles (an unhashable
        angle, e.g. a 0-d array, is computed and not remembered)."""
        try:
            value = memo.get(theta)
        except TypeError:
            return of(theta, self.c)
        if value is None:
            value = of(theta, self.c)
            if len(memo) >= _MEMO_ANGLES:
                memo.clear()
            memo[theta] = value
        return value

    def f1(self, theta: float) -> float:
        """``f1(theta)`` of eq. 18 [m] (generalised to ``surfaces`` interfaces)."""
        return self._remembered(self._f1_at, theta, f1_of)

    def f2(self, theta: float) -> float:
        """``f2(theta)`` of eq. 19 [N m]."""
        return self._remembered(self._f2_at, theta, f2_of)

    def clutch_torque(self, theta: float, force_n: float) -> float:
        """Clutch torque from angle and actuator force, eq. 15/18-19: ``f2 - f1 F_a``."""
        return clutch_torque_of(theta, force_n, self.c)

    def friction_coefficient(self, theta: float, force_n: float) -> float | None:
        """Friction coefficient from the measured angle and force, eq. 14.

        ``mu = T_c / (surfaces R_c N)`` with ``T_c`` from eq. 15; ``None`` where the clutch
        is open (``N = 0``) and the relation says nothing.
        """
        mu = friction_coefficient_of(theta, force_n, self.c)
        return None if math.isnan(mu) else mu

    def equilibrium_force(self, theta: float, mu: float) -> float:
        """Actuator force that holds the ramp at ``theta`` while slipping with ``mu``, eq. 13.

        ``F_a (L R_a + R_b tan a) = N (R_b tan a - mu R_c) + F_s (R_s sin b + R_b cos b tan a)``.
        """
        return (
            self.normal_force(theta) * (self.rbt - mu * self.r_c)
            + self.spring_force(theta) * self.g_spring(theta)
        ) / self.g_force(theta)

    def force_for_torque(self, torque_nm: float, mu: float) -> float:
        """Actuator force whose equilibrium gives clutch torque ``torque_nm`` (eq. 7, 13, 15).

        The target angle ``theta*`` follows from ``T = surfaces mu R_c N(theta*)`` (eq. 7) and
        the force from eq. 15 evaluated there: ``F_a = (f2(theta*) - T) / f1(theta*)``. At a
        fixed *measured* angle eq. 15 has the opposite slope (``dT/dF_a = -f1``): inverting it
        there makes the quasi-static ramp run away, so the law inverts at the target angle.
        """
        return force_for_torque_of(torque_nm, mu, self.c)

    def torque_capacity(self, theta: float, mu: float) -> float:
        """Slipping clutch torque ``surfaces mu R_c N(theta)`` (eq. 7) [N m]."""
        return torque_capacity_of(theta, mu, self.c)

    def self_energising_margin(self, mu: float) -> float:
        """``R_b tan(a) - mu R_c`` [m]; must stay > 0 or the ramp self-locks."""
        return self.rbt - mu * self.r_c

"""Integration step of the plant truth as plain functions over flat state (one implementation).

:class:`sim_ecu.plant.BrdctPlant` keeps its state in one flat sequence ``x`` (indices below),
its parameters in ``p`` and the ball-ramp constants in ``c`` (:attr:`BallRamp.c` and the end-stop terms of
:func:`with_end_stops`). These
functions are the physics; they run as they are (the reference path, ``x`` a list of floats)
or, with the optional extra ``[fast]`` (numba), compiled from this very source: numba compiles
the same functions (``register_jitable``), nothing is written twice. ``BRDCT_HIL_JIT=0`` forces
the reference path.

Model (see :mod:`sim_ecu.plant`): quasi-static ball-ramp equilibrium per clutch (eq. 4-5
without plate inertia) solved by a safeguarded Newton from the previous angle, Dahl friction
between force sensor and ramp, stick/slip with lock-up detection, Heun's method for the shaft
and speeds with the clutch torques and lock state frozen over a step.
"""

from __future__ import annotations

import logging
import math
from typing import Any

from brdct_hil.model import ballramp as _br
from brdct_hil.model.ballramp import (
    N,
    R_C,
    THETA_MAX,
    g_force_of,
    g_spring_of,
    normal_force_of,
    spring_force_of,
    torque_capacity_of,
)
from brdct_hil.jit import compile_kernel

LOG = logging.getLogger(__name__)

# -- state x ------------------------------------------------------------------------------------
T, TPS, WPS, WOUT, WV, TWIST, CMD_TPS, CMD_F1, CMD_F2, HEAD_T, HEAD_F, DT = range(12)
#: per clutch, offset from its base C[k]
FS, TH, THR, DN, TEMP, LOCK, TQ = range(7)
C0, C1 = 12, 19
#: outputs of the current state (for the sensors and the truth record): T_v, T_d, mu of clutch 2
OUT_TV, OUT_TD, OUT_MU2 = 26, 27, 28
N_STATE = 29

# -- parameters p -------------------------------------------------------------------------------
(J_PS, J_OUT, J_V, R1, R2, K_D, C_D, PMSM_LAG, FORCE_LAG, SF_N, SF_REL, PRESLIDE, MU_BASE, MU_GAIN,
 MU_REF, STATIC_RATIO, TEMP_COEFF, TEMP_REF, HEAT_CAP, THERM_R, AMBIENT, ROLLING, AERO) = range(23)  # fmt: skip
N_PARAM = 23


def road_load(t: float, w_v: float, bt: Any, bb: Any, p: Any) -> float:
    """``T_v(t)`` [N m]: rolling resistance + aero + the brake profile ``(bt, bb)``."""
    last = len(bt) - 1
    if t <= bt[0]:
        brake = bb[0]
    elif t >= bt[last]:
        brake = bb[last]
    else:
        brake = bb[last]
        for i in range(last):
            if bt[i] <= t <= bt[i + 1]:
                brake = bb[i] + (bb[i + 1] - bb[i]) * (t - bt[i]) / (bt[i + 1] - bt[i])
                break
    sign = 1.0 if w_v > 0.0 else 0.0
    return sign * (p[ROLLING] + brake + p[AERO] * w_v * w_v)


def mu_of(x: Any, b: int, slip_rad_s: float, p: Any) -> float:
    """Friction coefficient of clutch ``b`` at this slip speed and its temperature."""
    base = p[MU_BASE] + p[MU_GAIN] * math.tanh(abs(slip_rad_s) / p[MU_REF])
    return base * (1.0 + p[TEMP_COEFF] * (x[b + TEMP] - p[TEMP_REF]))


def update_force(x: Any, b: int, command_n: float, lag: float, p: Any) -> None:
    """Force loop lag and the sensor-to-ramp friction ``d`` (Dahl hysteresis) of clutch ``b``.

    The parts between sensor and ramp slide when the applied force changes (the quasi-static
    plate follows the force). Their friction ``d`` follows a Dahl model in the force domain:
    with sliding level ``F_c = F_c0 + k |F|`` and presliding ratio ``kappa`` (0 < kappa < 1),
    right after a reversal a force change ``dF`` moves ``d`` by ``-kappa dF`` and the friction
    then saturates exponentially at ``-F_c sgn(F')``. ``kappa < 1`` keeps it passive: the force
    reaching the ramp never falls while the applied force rises (``kappa = 1`` is pure stick).
    Using the force state (not the angle, which itself depends on ``d``) avoids an algebraic loop.
    """
    step = (command_n - x[b + FS]) * lag  # lag = 1 - exp(-dt / T_force), see lag_factors
    x[b + FS] += step
    f_c = p[SF_N] + p[SF_REL] * abs(x[b + FS])
    if step != 0.0 and f_c > 0.0:
        target = -f_c if step > 0.0 else f_c
        frac = 1.0 - math.exp(-abs(step) * p[PRESLIDE] / (2.0 * f_c))
        x[b + DN] += (target - x[b + DN]) * frac


def balance(g: float, sg: float, n: float, force: float, torque_per_surface: float, locked: bool, s_mu: float,
            c: Any) -> float:  # fmt: skip
    """:func:`residual` from the angle's ramp terms ``g = L R_a + R_b tan a``, ``sg = F_s g_s``, ``n = N``."""
    t = torque_per_surface if locked else s_mu * c[R_C] * n
    return force * g - sg - n * c[_br.RBT] + t


def residual(theta: float, force: float, torque_per_surface: float, locked: bool, s_mu: float, c: Any) -> float:
    """Static balance of eq. 4-5 (inertia dropped), per interface.

    ``F (L R_a + R_b tan a) - F_s g_s - N R_b tan a + T/n``, where ``T/n = s mu R_c N`` when
    slipping (``s`` the slip sign) or the transmitted torque when locked.
    """
    sg = spring_force_of(theta, c) * g_spring_of(theta, c)
    return balance(g_force_of(theta, c), sg, normal_force_of(theta, c), force, torque_per_surface, locked, s_mu, c)


#: Ramp terms of :func:`balance` at the end stops (angle 0 and ``THETA_MAX``), appended by
#: :func:`with_end_stops` to the ramp constants: every angle solve tests both stops first.
G_LO, SG_LO, N_LO, G_HI, SG_HI, N_HI = range(_br.R_C + 1, _br.R_C + 7)


def with_end_stops(c: Any) -> list[float]:
    """The ramp constants ``c`` (:attr:`BallRamp.c`) with the end-stop terms appended."""
    out = [float(v) for v in c]
    for theta in (0.0, c[THETA_MAX]):
        out += [g_force_of(theta, c), spring_force_of(theta, c) * g_spring_of(theta, c), normal_force_of(theta, c)]
    return out


def solve_angle(theta0: float, force: float, torque_per_surface: float, locked: bool, s_mu: float, c: Any) -> float:
    """Ramp angle of the static balance: safeguarded Newton from the previous angle ``theta0``
    (``c`` with the end-stop terms of :func:`with_end_stops`)."""
    lo, hi = 0.0, c[THETA_MAX]
    f_lo = balance(c[G_LO], c[SG_LO], c[N_LO], force, torque_per_surface, locked, s_mu, c)
    if f_lo <= 0.0:
        return 0.0  # actuator cannot overcome the return spring preload: end stop
    if balance(c[G_HI], c[SG_HI], c[N_HI], force, torque_per_surface, locked, s_mu, c) >= 0.0:
        return hi  # against the end stop (a commanded force the disk cannot take)
    x = min(max(theta0, lo), hi)
    h = 1e-7
    for _ in range(60):
        fx = residual(x, force, torque_per_surface, locked, s_mu, c)
        if abs(fx) < 1e-9:
            return x
        if fx > 0.0:
            lo = x
        else:
            hi = x
        dfx = (residual(x + h, force, torque_per_surface, locked, s_mu, c) - fx) / h
        xn = x - fx / dfx if dfx < 0.0 else 0.5 * (lo + hi)
        if not lo < xn < hi:
            xn = 0.5 * (lo + hi)
        if hi - lo < 1e-12:
            return xn
        x = xn
    return x


def set_angle(x: Any, b: int, theta: float, dt: float) -> None:
    x[b + THR] = (theta - x[b + TH]) / dt
    x[b + TH] = theta


def slipping_torque(x: Any, b: int, slip_rad_s: float, dt: float, p: Any, c: Any) -> float:
    """Solve the ramp and return the kinetic friction torque (sign of the slip)."""
    s = 1.0 if slip_rad_s >= 0.0 else -1.0
    mu = mu_of(x, b, slip_rad_s, p)
    theta = solve_angle(x[b + TH], x[b + FS] + x[b + DN], 0.0, False, s * mu, c)
    set_angle(x, b, theta, dt)
    return s * torque_capacity_of(theta, mu, c)


def locked_angle(x: Any, b: int, torque_nm: float, dt: float, p: Any, c: Any) -> float:
    """Ramp angle while locked and transmitting ``torque_nm``; returns the static capacity."""
    theta = solve_angle(x[b + TH], x[b + FS] + x[b + DN], torque_nm / c[N], True, 0.0, c)
    set_angle(x, b, theta, dt)
    return torque_capacity_of(theta, mu_of(x, b, 0.0, p) * p[STATIC_RATIO], c)


def heat(x: Any, b: int, slip_rad_s: float, dt: float, p: Any) -> None:
    power = abs(x[b + TQ] * slip_rad_s)
    x[b + TEMP] += dt * (power - (x[b + TEMP] - p[AMBIENT]) / p[THERM_R]) / p[HEAT_CAP]


def drive_torque(twist: float, w_out: float, w_v: float, p: Any) -> float:
    return p[K_D] * twist + p[C_D] * (w_out - w_v)


def accel(w_ps: float, w_out: float, w_v: float, twist: float, tc0: float, tc1: float, t_v: float,
          locked: int, t_ps: float, p: Any) -> tuple[float, float, float, float, float]:  # fmt: skip
    """Derivatives ``(w_ps', w_out', w_v', twist')`` and the locked clutch's torque."""
    t_d = drive_torque(twist, w_out, w_v, p)
    r1, r2 = p[R1], p[R2]
    t_lock = 0.0
    if locked < 0:
        dw_ps = (t_ps - tc0 - tc1) / p[J_PS]
        dw_out = (r1 * tc0 + r2 * tc1 - t_d) / p[J_OUT]
    else:
        rk, rj, tj = (r1, r2, tc1) if locked == 0 else (r2, r1, tc0)
        dw_out = (rk * t_ps - rk * tj + rj * tj - t_d) / (p[J_PS] * rk * rk + p[J_OUT])
        dw_ps = rk * dw_out
        t_lock = t_ps - tj - p[J_PS] * dw_ps
    dw_v = (t_d - t_v) / p[J_V]
    return dw_ps, dw_out, dw_v, w_out - w_v, t_lock


def locked_index(x: Any) -> int:
    if x[C0 + LOCK] != 0.0:
        return 0
    if x[C1 + LOCK] != 0.0:
        return 1
    return -1


def clutch_torques(x: Any, t_v: float, p: Any, c: Any) -> tuple[float, float, int]:
    """Clutch torques for this step: slipping ones from the ramp, a locked one from dynamics."""
    dt = x[DT]
    tc0, tc1 = 0.0, 0.0
    locked = locked_index(x)
    if x[C0 + LOCK] == 0.0:
        tc0 = slipping_torque(x, C0, x[WPS] - p[R1] * x[WOUT], dt, p, c)
    if x[C1 + LOCK] == 0.0:
        tc1 = slipping_torque(x, C1, x[WPS] - p[R2] * x[WOUT], dt, p, c)
    if locked >= 0:
        b, rk = (C0, p[R1]) if locked == 0 else (C1, p[R2])
        t_lock = accel(x[WPS], x[WOUT], x[WV], x[TWIST], tc0, tc1, t_v, locked, x[TPS], p)[4]
        cap = locked_angle(x, b, t_lock, dt, p, c)
        if abs(t_lock) > cap:
            x[b + LOCK] = 0.0  # break-away: slips from the next step on
            slip = x[WPS] - rk * x[WOUT]
            t_k = math.copysign(torque_capacity_of(x[b + TH], mu_of(x, b, 0.0, p), c), t_lock if slip == 0.0 else slip)
            locked = -1
        else:
            t_k = t_lock
        if b == C0:
            tc0 = t_k
        else:
            tc1 = t_k
    x[C0 + TQ] = tc0
    x[C1 + TQ] = tc1
    return tc0, tc1, locked


def try_lock(x: Any, k: int, t_v: float, p: Any, c: Any) -> None:
    """Slip crossed zero: lock if the static capacity holds the torque lock-up needs."""
    b, rk = (C0, p[R1]) if k == 0 else (C1, p[R2])
    # momentum-conserving merge of the source and output inertias
    h = p[J_PS] * x[WPS] * rk + p[J_OUT] * x[WOUT]
    w_out = h / (p[J_PS] * rk * rk + p[J_OUT])
    tc0 = 0.0 if k == 0 else x[C0 + TQ]
    tc1 = 0.0 if k == 1 else x[C1 + TQ]
    t_lock = accel(rk * w_out, w_out, x[WV], x[TWIST], tc0, tc1, t_v, k, x[TPS], p)[4]
    cap = torque_capacity_of(x[b + TH], mu_of(x, b, 0.0, p) * p[STATIC_RATIO], c)
    if abs(t_lock) <= cap:
        x[b + LOCK] = 1.0
        x[WOUT] = w_out
        x[WPS] = rk * w_out


def delayed(queue: Any, x: Any, head: int, value: float) -> float:
    """Transport delay of ``len(queue)`` steps through a ring buffer (none when empty)."""
    n = len(queue)
    if n == 0:
        return value
    i = int(x[head])
    out = queue[i]
    queue[i] = value
    return out


def lag_factors(dt: float, p: Any) -> tuple[float, float]:
    """``1 - exp(-dt / T)`` of the PMSM torque lag and the actuator force lag (one step ``dt``)."""
    return 1.0 - math.exp(-dt / p[PMSM_LAG]), 1.0 - math.exp(-dt / p[FORCE_LAG])


def step(x: Any, p: Any, c: Any, qt: Any, qf1: Any, qf2: Any, bt: Any, bb: Any) -> None:
    """Advance one integration step ``x[DT]``."""
    lag_t, lag_f = lag_factors(x[DT], p)
    step_lagged(x, p, c, qt, qf1, qf2, bt, bb, lag_t, lag_f)


def step_lagged(x: Any, p: Any, c: Any, qt: Any, qf1: Any, qf2: Any, bt: Any, bb: Any, lag_t: float,
                lag_f: float) -> None:  # fmt: skip
    """:func:`step` with the :func:`lag_factors` of ``x[DT]`` given (computed once per :func:`advance`)."""
    dt = x[DT]
    tps_cmd = delayed(qt, x, HEAD_T, x[CMD_TPS])
    f1 = delayed(qf1, x, HEAD_F, x[CMD_F1])
    f2 = delayed(qf2, x, HEAD_F, x[CMD_F2])
    if len(qt) > 0:
        x[HEAD_T] = float((int(x[HEAD_T]) + 1) % len(qt))
    if len(qf1) > 0:
        x[HEAD_F] = float((int(x[HEAD_F]) + 1) % len(qf1))
    x[TPS] += (tps_cmd - x[TPS]) * lag_t
    update_force(x, C0, f1, lag_f, p)
    update_force(x, C1, f2, lag_f, p)
    t_v = road_load(x[T], x[WV], bt, bb, p)
    tc0, tc1, locked = clutch_torques(x, t_v, p, c)
    w_ps, w_out, w_v, twist = x[WPS], x[WOUT], x[WV], x[TWIST]
    k1 = accel(w_ps, w_out, w_v, twist, tc0, tc1, t_v, locked, x[TPS], p)
    k2 = accel(w_ps + dt * k1[0], w_out + dt * k1[1], w_v + dt * k1[2], twist + dt * k1[3], tc0, tc1, t_v, locked, x[TPS], p)
    new_ps = w_ps + 0.5 * dt * (k1[0] + k2[0])
    new_out = w_out + 0.5 * dt * (k1[1] + k2[1])
    if locked >= 0:
        new_ps = (p[R1] if locked == 0 else p[R2]) * new_out
    slip0 = w_ps - p[R1] * w_out
    slip1 = w_ps - p[R2] * w_out
    x[WPS] = new_ps
    x[WOUT] = new_out
    x[WV] = w_v + 0.5 * dt * (k1[2] + k2[2])
    x[TWIST] = twist + 0.5 * dt * (k1[3] + k2[3])
    heat(x, C0, slip0, dt, p)
    if x[C0 + LOCK] == 0.0 and locked < 0:
        after = x[WPS] - p[R1] * x[WOUT]
        if slip0 == 0.0 or after * slip0 <= 0.0:
            try_lock(x, 0, t_v, p, c)
    heat(x, C1, slip1, dt, p)
    if x[C1 + LOCK] == 0.0 and locked < 0:
        after = x[WPS] - p[R2] * x[WOUT]
        if slip1 == 0.0 or after * slip1 <= 0.0:
            try_lock(x, 1, t_v, p, c)
    x[T] += dt


def outputs(x: Any, p: Any, bt: Any, bb: Any) -> None:
    """Road load, drive torque and clutch 2's friction coefficient of the current state."""
    x[OUT_TV] = road_load(x[T], x[WV], bt, bb, p)
    x[OUT_TD] = drive_torque(x[TWIST], x[WOUT], x[WV], p)
    x[OUT_MU2] = mu_of(x, C1, x[WPS] - p[R2] * x[WOUT], p)


def advance(x: Any, p: Any, c: Any, qt: Any, qf1: Any, qf2: Any, bt: Any, bb: Any, n: int) -> None:
    """``n`` integration steps (one controller period of the zero-order-held command), then
    the :func:`outputs` of the new state."""
    lag_t, lag_f = lag_factors(x[DT], p)
    for _ in range(n):
        step_lagged(x, p, c, qt, qf1, qf2, bt, bb, lag_t, lag_f)
    outputs(x, p, bt, bb)


# -- compiled path --------------------------------------------------------------------------------
#: Functions numba compiles inline into the entry points (the ramp relations included).
_JITABLE = (
    _br.lever_ratio_of, spring_force_of, normal_force_of, g_force_of, g_spring_of, torque_capacity_of,
    road_load, mu_of, update_force, balance, residual, solve_angle, set_angle, slipping_torque, locked_angle, heat,
    drive_torque, accel, locked_index, clutch_torques, try_lock, delayed, lag_factors, step_lagged, step, outputs,
)  # fmt: skip
_compiled: dict[str, Any] | None = None


def compiled() -> dict[str, Any] | None:
    """The compiled entry points (``advance``, ``clutch_torques``) or ``None`` without numba
    (built once per process, see :mod:`brdct_hil.jit`)."""
    global _compiled
    if _compiled is None:
        _compiled = compile_kernel(
            "plant", (__file__, _br.__file__), _JITABLE, {"advance": advance, "clutch_torques": clutch_torques}
        ) or {}
    return _compiled or None

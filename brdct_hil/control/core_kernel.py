"""The controller core's per-sample work as plain functions over flat arrays (one source, two runs).

:class:`brdct_hil.control.controller.ShiftController` keeps its whole mutable state in one flat
sequence ``s`` (indices below) and its constants in another, ``p`` (the nominal ball-ramp
constants first, so that ``p`` is the ``c`` of :mod:`brdct_hil.model.ballramp`'s relations,
then the shift, limits and law constants, then the loop-shaping controller's matrices). One
sample is :func:`pre` (envelope, ``x`` of eq. 17a, ``f1`` of eq. 18, which model the estimator
uses) -> the disturbance estimator -> :func:`post` (eq. 14, phase machine, composite law eq.
22/32 with the reference feed-forward and the loop-shaping feedback, eq. 44-46, the ball-ramp
inversion, eq. 7, 13-15, the law's limits). The estimator runs either as its object
(:class:`~brdct_hil.control.estimator.DisturbanceKalman` or the EH-DOB, driven by
:meth:`ShiftController._observe`) or, for the Kalman filter, inside :func:`step_kalman` on the
filter's own flat state (:func:`kalman_begin_update` and its siblings, which the filter's
methods call too). :func:`step_kalman` is what numba compiles (:mod:`brdct_hil.jit`): the
whole sample in one call. Both runs do the same float operations in the same order; the
compiled sample equals the reference bit for bit (``tests/test_core_kernel.py``).

Nothing here raises for a state of the plant: a sample the law is not defined for returns a
fault code (:data:`FAULT_TIME` ...), which the controller turns into its fault message.
"""

from __future__ import annotations

import math
from typing import Any

from brdct_hil.jit import compile_kernel
from brdct_hil.control.reference import py_max, py_min, quintic_at, quintic_blend, quintic_coefficients, torque_crossing
from brdct_hil.control import reference as _ref
from brdct_hil.model import ballramp as _br
from brdct_hil.model.ballramp import f1_of, f2_of, force_for_torque_of, friction_coefficient_of, normal_force_of

# -- the core's envelope and thresholds (see brdct_hil.control.controller) ----------------------
MAX_SPEED_RAD_S = 1.0e4
MAX_TORQUE_NM = 1.0e5
MAX_FORCE_N = 1.0e5
MU_MIN_NORMAL_N = 150.0  # eq. 14 is ill-conditioned near the touch point
MU_MIN_SLIP_RAD_S = 1.0  # and says nothing about kinetic friction near lock-up
LOCKED_SLIP_RAD_S = 0.1  # clutch 1 counts as locked below this mean slip over LOCK_WINDOW samples
LOCK_WINDOW = 10
#: the ring of the slip (and of the PMSM speed) holds SLIP_RATE_WINDOW + 1 = 51 samples (51 ms at 1 ms; at a 2 ms
#: sample time 102 ms, and core.locked_early needs that long); the least-squares slip rate over all of them starts
#: the IP reference. 51: a realistic M/T encoder's slip (~0.07 rad/s RMS) gives
#: a slope within ~0.7 rad/s^2 (1 sigma); the former two-point difference over 10 ms scattered by +-10 rad/s^2 on the
#: default case and started the reference at -54 rad/s^2 against a true +1.2 with realistic_x3 sensors (a review)
SLIP_RATE_WINDOW = 50
TP_RATE_SAMPLES = 11  # the PMSM acceleration at the TP entry: a two-point rate over the newest 11 samples (10 ms)
#: the IP reference's start slope is held at or above ``-IP_START_SLOPE_MAX * p0 / T`` (for a slip ``p0 > 0``; mirrored
#: below 0): the quintic ``(p0, v0, 0) -> (0, 0, 0)`` is ``(1 - tau)^3 [p0 (1 + 3 tau + 6 tau^2) + v0 T tau (1 + 3 tau)]``,
#: which keeps the sign of ``p0`` on ``[0, 1)`` for every ``v0 > -2.5 p0 / T``; 2.0 leaves a margin (``p0 (1 + tau)``)
IP_START_SLOPE_MAX = 2.0
RPM = 2.0 * 3.141592653589793 / 60.0  # rad/s per rpm

# phases (brdct_hil.model.signals.Phase)
FIRST_GEAR, TORQUE_PHASE, INERTIA_PHASE, LOCKUP, SECOND_GEAR, ABORTED = 0.0, 1.0, 2.0, 3.0, 4.0, 5.0

# fault codes of pre/post
OK, FAULT_TIME, FAULT_ENVELOPE, FAULT_F1, FAULT_ESTIMATE, FAULT_NO_ESTIMATOR, FAULT_COMMAND = range(7)


def _seq(start: int, names: str) -> dict[str, int]:
    return {n: start + i for i, n in enumerate(names.split())}


# -- p: constants --------------------------------------------------------------------------------
_P = _seq(
    _br.R_C + 1,
    "DT RATIO2 RATIO12 J_PS MU_NOM MU_ALPHA TPS_LO TPS_HI F_LO F_HI D_LIM TH_LO TH_HI "
    "SH_TPS SH_CLAMP SH_OPEN SH_TRIGGER_RPM SH_TP_DUR SH_IP_DUR SH_MARGIN SH_LOCK_SLIP SH_LOCK_RAMP "
    "SH_LOCK_TIMEOUT SH_TP_FCOMP SH_IP_RAMP USE_TV USE_D LATE ROLLBACK CI00 CI01 CI10 CI11 A13 A33 "
    "BU00 BU01 BU10 BU11 SD_JV SD_JTOT USE_EPS GAP_ALPHA FG_MODE FB_N FB_DIAG FB_O E_O P_HEAD",
)
DT, RATIO2, RATIO12, J_PS, MU_NOM, MU_ALPHA = (_P[k] for k in "DT RATIO2 RATIO12 J_PS MU_NOM MU_ALPHA".split())
TPS_LO, TPS_HI, F_LO, F_HI, D_LIM, TH_LO, TH_HI = (_P[k] for k in "TPS_LO TPS_HI F_LO F_HI D_LIM TH_LO TH_HI".split())
SH_TPS, SH_CLAMP, SH_OPEN, SH_TRIGGER_RPM, SH_TP_DUR, SH_IP_DUR, SH_MARGIN = (
    _P[k] for k in "SH_TPS SH_CLAMP SH_OPEN SH_TRIGGER_RPM SH_TP_DUR SH_IP_DUR SH_MARGIN".split()
)
SH_LOCK_SLIP, SH_LOCK_RAMP, SH_LOCK_TIMEOUT, SH_TP_FCOMP, SH_IP_RAMP = (
    _P[k] for k in "SH_LOCK_SLIP SH_LOCK_RAMP SH_LOCK_TIMEOUT SH_TP_FCOMP SH_IP_RAMP".split()
)
USE_TV, USE_D, LATE, ROLLBACK = (_P[k] for k in "USE_TV USE_D LATE ROLLBACK".split())
CI00, CI01, CI10, CI11, A13, A33 = (_P[k] for k in "CI00 CI01 CI10 CI11 A13 A33".split())
BU00, BU01, BU10, BU11, SD_JV, SD_JTOT, USE_EPS, GAP_ALPHA, FG_MODE = (_P[k] for k in "BU00 BU01 BU10 BU11 SD_JV SD_JTOT USE_EPS GAP_ALPHA FG_MODE".split())
FB_N, FB_DIAG, FB_O, E_O, P_HEAD = (_P[k] for k in "FB_N FB_DIAG FB_O E_O P_HEAD".split())
# after P_HEAD: the loop-shaping controller [A (n x n) | B (n x 2) | C (2 x n) | D (2 x 2)], row-major,
# at p[FB_O]; then (Kalman filter, compiled sample only) its one-step matrices (one per mode: 2, or 3 with e_ps), row-major

# -- s: state (and the sample's inputs and outputs) ----------------------------------------------
_S = _seq(
    0,
    "PHASE REQUESTED ST0 ST1 ST2 ST3 ST4 ST5 T_LAST TH2_PREV MU_HAT C1_REL CR_T0 CR_TQ0 "
    "SR_T0 SR_C0 SR_C1 SR_C2 SR_C3 SR_C4 SR_C5 TD_T0 TD_0 LK_T0 LK_F0 LAST_TPS LAST_F2 HAS_LAST "
    "M_T M_WPS M_WC1 M_WC2 M_WV M_TH1 M_TH2 M_F1 M_F2 M_TPS M_TD "
    "O_TPS O_F1 O_F2 O_PHASE O_SREF O_TDREF O_TVHAT O_DHAT O_MUHAT O_TC2REQ O_EPSHAT "
    "X0 X1 X2 F1V OBS_MODE TH_PREV TC2_IN RESET_CH FA FB FE0 FE1 EPS_IN TPS_GAP GAP_N",
)
PHASE, REQUESTED, ST0, T_LAST, TH2_PREV, MU_HAT, C1_REL = (_S[k] for k in "PHASE REQUESTED ST0 T_LAST TH2_PREV MU_HAT C1_REL".split())
CR_T0, CR_TQ0, SR_T0, SR_C0, TD_T0, TD_0 = (_S[k] for k in "CR_T0 CR_TQ0 SR_T0 SR_C0 TD_T0 TD_0".split())
LK_T0, LK_F0, LAST_TPS, LAST_F2, HAS_LAST = (_S[k] for k in "LK_T0 LK_F0 LAST_TPS LAST_F2 HAS_LAST".split())
M_T, M_WPS, M_WC1, M_WC2, M_WV, M_TH1, M_TH2, M_F1, M_F2, M_TPS, M_TD = (
    _S[k] for k in "M_T M_WPS M_WC1 M_WC2 M_WV M_TH1 M_TH2 M_F1 M_F2 M_TPS M_TD".split()
)
O_TPS, O_F1, O_F2, O_PHASE, O_SREF, O_TDREF, O_TVHAT, O_DHAT, O_MUHAT, O_TC2REQ, O_EPSHAT = (
    _S[k] for k in "O_TPS O_F1 O_F2 O_PHASE O_SREF O_TDREF O_TVHAT O_DHAT O_MUHAT O_TC2REQ O_EPSHAT".split()
)
N_OUT = 11  # s[O_TPS : O_TPS + N_OUT]: the command and the telemetry, Command's field order
X0, X1, X2, F1V, OBS_MODE, TH_PREV, TC2_IN, RESET_CH = (_S[k] for k in "X0 X1 X2 F1V OBS_MODE TH_PREV TC2_IN RESET_CH".split())
FA, FB, FE0, FE1 = (_S[k] for k in "FA FB FE0 FE1".split())  # values a fault message names
EPS_IN, TPS_GAP, GAP_N = _S["EPS_IN"], _S["TPS_GAP"], _S["GAP_N"]  # the estimator's PMSM-shaft torque error e_ps [N m] for this sample (0: none)
#: ring buffers (values, then count and next write position): slip, w_ps, clutch-1 slip; then the
#: loop-shaping controller's state, then (compiled sample) the Kalman filter's flat state
H_SLIP = len(_S)
H_WPS = H_SLIP + SLIP_RATE_WINDOW + 3
H_SLIP1 = H_WPS + SLIP_RATE_WINDOW + 3
FB_X = H_SLIP1 + LOCK_WINDOW + 2
NAN = math.nan


def state_length(n_fb: int) -> int:
    """Length of ``s`` for a loop-shaping controller with ``n_fb`` states (its state and a scratch row;
    the Kalman filter's flat state follows in the compiled sample)."""
    return FB_X + 2 * n_fb


# -- small helpers (Python's own semantics, for equal results in both runs) ---------------------
def clamp(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


def ring_push(s: Any, o: int, cap: int, v: float) -> None:
    """Append ``v`` to the ring at ``s[o]`` (``cap`` values, count at ``o + cap``, head at ``o + cap + 1``)."""
    head = int(s[o + cap + 1])
    s[o + head] = v
    s[o + cap + 1] = (head + 1) % cap
    if s[o + cap] < cap:
        s[o + cap] += 1.0


def ring_rate(s: Any, o: int, cap: int, m: int, dt: float) -> float:
    """``(newest - oldest) / ((n - 1) dt)`` over the newest ``n = min(m, len)`` values, 0 for fewer than two."""
    n = int(s[o + cap])
    if n > m:
        n = m
    if n <= 1:
        return 0.0
    head = int(s[o + cap + 1])
    return (s[o + (head - 1) % cap] - s[o + (head - n) % cap]) / ((n - 1) * dt)


def ring_slope(s: Any, o: int, cap: int, dt: float) -> float:
    """Least-squares slope of the ring's values (oldest first, ``dt`` apart), 0 for fewer than two values.

    ``sum((i - (n - 1) / 2) x_i) / (n (n^2 - 1) / 12) / dt``: the rate that fits all ``n`` samples, not only
    the first and the last (a two-point difference carries both samples' noise undamped).
    """
    n = int(s[o + cap])
    if n <= 1:
        return 0.0
    head = int(s[o + cap + 1])
    mid = 0.5 * (n - 1)
    acc = 0.0
    for k in range(n):
        acc += (k - mid) * s[o + (head - n + k) % cap]
    return acc / (n * (n * n - 1) / 12.0) / dt


def ip_start_slope(p0: float, v0: float, duration_s: float) -> float:
    """``v0`` held where the IP slip reference from ``p0`` cannot cross zero (see ``IP_START_SLOPE_MAX``)."""
    if not duration_s > 0.0:
        return v0
    bound = -IP_START_SLOPE_MAX * p0 / duration_s
    if p0 > 0.0 and v0 < bound:
        return bound
    if p0 < 0.0 and v0 > bound:
        return bound
    return v0


def ring_absmax(s: Any, o: int, cap: int) -> float:
    """Largest ``|value|`` of the ring (0 when empty)."""
    n = int(s[o + cap])
    head = int(s[o + cap + 1])
    top = 0.0
    for k in range(n):
        v = abs(s[o + (head - n + k) % cap])
        if v > top:
            top = v
    return top


def ring_mean(s: Any, o: int, cap: int) -> float:
    """``sum(values) / len`` summed oldest first, as ``sum`` of a deque."""
    n = int(s[o + cap])
    head = int(s[o + cap + 1])
    acc = 0.0
    for k in range(n):
        acc += s[o + (head - n + k) % cap]
    return acc / n


def ring_clear(s: Any, o: int, cap: int) -> None:
    s[o + cap] = 0.0
    s[o + cap + 1] = 0.0


def reset_state(s: Any, p: Any) -> None:
    """A fresh core: first gear, no request, no phase started, the estimate of mu nominal."""
    for i in range(len(s)):
        s[i] = 0.0
    for i in range(6):
        s[ST0 + i] = NAN
    s[T_LAST] = -math.inf
    s[MU_HAT] = p[MU_NOM]
    for i in range(N_OUT):
        s[O_TPS + i] = NAN


# -- shift phase machine (brdct_hil.control.shift) -----------------------------------------------
def enter_phase(s: Any, phase: float, t_s: float) -> None:
    s[PHASE] = phase
    s[ST0 + int(phase)] = t_s


def elapsed(s: Any, t_s: float) -> float:
    """Time since the current phase began [s] (0 when it has no start)."""
    start = s[ST0 + int(s[PHASE])]
    return t_s - (start if start == start else t_s)


def seq_advance(s: Any, p: Any, t_s: float, clutch1_speed_rad_s: float, slip_rad_s: float) -> float:
    """One sample of the transition logic (paper Sec. II-A, V); returns the (possibly new) phase."""
    ph = s[PHASE]
    if ph == FIRST_GEAR:
        if not s[ST0] == s[ST0]:
            s[ST0] = t_s
        if s[REQUESTED] != 0.0 and clutch1_speed_rad_s >= p[SH_TRIGGER_RPM] * RPM:
            enter_phase(s, TORQUE_PHASE, t_s)
    elif ph == TORQUE_PHASE:
        if elapsed(s, t_s) >= p[SH_TP_DUR] - 1e-9:
            enter_phase(s, INERTIA_PHASE, t_s)
    elif ph == INERTIA_PHASE:
        tau = elapsed(s, t_s)
        if (tau >= p[SH_IP_DUR] - 1e-9 and abs(slip_rad_s) < p[SH_LOCK_SLIP]) or (
            tau >= p[SH_IP_DUR] + p[SH_LOCK_TIMEOUT] - 1e-9
        ) or locked_early(s, p):
            enter_phase(s, LOCKUP, t_s)
    elif ph == LOCKUP:
        if elapsed(s, t_s) >= p[SH_LOCK_RAMP] - 1e-9:
            enter_phase(s, SECOND_GEAR, t_s)
    return s[PHASE]


def locked_early(s: Any, p: Any) -> bool:
    """Clutch 2 holds while the IP reference still asks for slip: every measured slip of the last
    ``SLIP_RATE_WINDOW + 1`` samples below ``lockup_slip_rad_s``, and the reference either beyond twice it
    or on the other side of zero from where it started. Then the IP is over (its closed loop on a locked
    clutch pulled T_d 14 N m below its reference for 0.36 s in a review's case, the reference crossed zero),
    the lock-up ramp clamps it. Near the planned end the reference is below twice the threshold on its
    own side and the planned transition applies."""
    cap = SLIP_RATE_WINDOW + 1
    ref, start = s[O_SREF], s[SR_C0]  # (the previous sample's reference; the quintic's c0 is its start p0)
    if int(s[H_SLIP + cap]) < cap or not (abs(ref) > 2.0 * p[SH_LOCK_SLIP] or ref * start < 0.0):
        return False
    return ring_absmax(s, H_SLIP, cap) < p[SH_LOCK_SLIP]


# -- references (brdct_hil.control.reference) ----------------------------------------------------
def quintic_start(s: Any, t0_s: float, duration_s: float, p0: float, v0: float) -> None:
    """The IP slip reference: :func:`~brdct_hil.control.reference.quintic_coefficients` ``(p0, v0, 0) -> (0, 0, 0)``."""
    s[SR_T0] = t0_s
    if not duration_s > 0.0:  # only the end value exists (quintic_at never reads the coefficients)
        return
    c0, c1, c2, c3, c4, c5 = quintic_coefficients(duration_s, p0, v0, 0.0, 0.0)
    s[SR_C0], s[SR_C0 + 1], s[SR_C0 + 2], s[SR_C0 + 3], s[SR_C0 + 4], s[SR_C0 + 5] = c0, c1, c2, c3, c4, c5


# -- the loop-shaping controller (brdct_hil.control.loopshaping.DiscreteController.step) ---------
def fb_step(s: Any, p: Any, e0: float, e1: float) -> tuple[float, float]:
    """``u = C x + D e``, then ``x <- A x + B e`` (eq. 44-46 realised discretely), row sums left to right."""
    n = int(p[FB_N])
    oa = int(p[FB_O])
    ob = oa + n * n
    oc = ob + 2 * n
    od = oc + 2 * n
    u0 = 0.0
    u1 = 0.0
    for j in range(n):
        u0 += p[oc + j] * s[FB_X + j]
    for j in range(n):
        u1 += p[oc + n + j] * s[FB_X + j]
    u0 = u0 + p[od] * e0 + p[od + 1] * e1
    u1 = u1 + p[od + 2] * e0 + p[od + 3] * e1
    if p[FB_DIAG] != 0.0:
        for i in range(n):
            s[FB_X + i] = p[oa + i * n + i] * s[FB_X + i] + p[ob + 2 * i] * e0 + p[ob + 2 * i + 1] * e1
    else:  # general A: the new state from the old (the output rows above already read it)
        o_new = FB_X + n  # scratch after the state
        for i in range(n):
            acc = 0.0
            for j in range(n):
                acc += p[oa + i * n + j] * s[FB_X + j]
            s[o_new + i] = acc + p[ob + 2 * i] * e0 + p[ob + 2 * i + 1] * e1
        for i in range(n):
            s[FB_X + i] = s[o_new + i]
    return u0, u1


# -- one sample, before the estimator --------------------------------------------------------------
def set_measurement(
    s: Any, t: float, w_ps: float, w_c1: float, w_c2: float, w_v: float, th1: float, th2: float,
    f1: float, f2: float, t_ps: float, t_d: float,
) -> None:  # fmt: skip
    s[M_T], s[M_WPS], s[M_WC1], s[M_WC2], s[M_WV], s[M_TH1] = t, w_ps, w_c1, w_c2, w_v, th1
    s[M_TH2], s[M_F1], s[M_F2], s[M_TPS], s[M_TD] = th2, f1, f2, t_ps, t_d


def clutch2_torque_model(theta_rad: float, force_n: float, p: Any) -> float:
    """``T_c2`` of eq. 15 at an angle and force (0 below the touch point)."""
    if normal_force_of(theta_rad, p) > 0:
        return f2_of(theta_rad, p) - f1_of(theta_rad, p) * force_n
    return 0.0


def pre(s: Any, p: Any) -> int:
    """Envelope and time checks, ``x`` (eq. 17a), ``f1`` (eq. 18), the estimator's model for this sample
    (``s[OBS_MODE]``: 1 clutch 1 locked (TP), p[FG_MODE] in first gear (2: the Kalman design with d held), 0 eq. 16, -1 hold) and its clutch-2 torque input."""
    t = s[M_T]
    if not (s[T_LAST] <= t < math.inf):
        return FAULT_TIME
    s[T_LAST] = t
    w, f, tq = MAX_SPEED_RAD_S, MAX_FORCE_N, MAX_TORQUE_NM
    lo, hi = p[TH_LO], p[TH_HI]
    if not (
        -w <= s[M_WPS] <= w and -w <= s[M_WC1] <= w and -w <= s[M_WC2] <= w and -w <= s[M_WV] <= w
        and lo <= s[M_TH1] <= hi and lo <= s[M_TH2] <= hi and -f <= s[M_F1] <= f and -f <= s[M_F2] <= f
        and -tq <= s[M_TPS] <= tq and -tq <= s[M_TD] <= tq
    ):  # fmt: skip
        return FAULT_ENVELOPE
    s[X0] = s[M_WPS] - s[M_WC2]
    s[X1] = s[M_WC2] / p[RATIO2] - s[M_WV]
    s[X2] = s[M_TD]
    f1 = f1_of(s[M_TH2], p)
    s[F1V] = f1
    if not (0.0 < f1 < math.inf):
        return FAULT_F1
    # which model fits the clutches (see ShiftController._observe)
    ph = s[PHASE]
    mode = -1.0
    if ph == INERTIA_PHASE:
        # eq. 16 assumes T_c1 = 0: wait until clutch 1 is open (plate off its touch point)
        mode = 0.0 if normal_force_of(s[M_TH1], p) <= 0.0 else -1.0
    elif ph == FIRST_GEAR or ph == TORQUE_PHASE:
        ring_push(s, H_SLIP1, LOCK_WINDOW, s[M_WPS] - p[RATIO12] * s[M_WC2])
        if s[C1_REL] != 0.0 or abs(ring_mean(s, H_SLIP1, LOCK_WINDOW)) >= LOCKED_SLIP_RAD_S:
            s[C1_REL] = 1.0 if ph == TORQUE_PHASE else 0.0
        else:
            mode = p[FG_MODE] if ph == FIRST_GEAR else 1.0  # FG_MODE 2: the first-gear design (e_ps, d held)
    s[OBS_MODE] = mode
    s[TH_PREV] = s[TH2_PREV]
    s[TH2_PREV] = s[M_TH2]
    theta_in = s[TH_PREV] if p[LATE] != 0.0 else s[M_TH2]
    s[TC2_IN] = clutch2_torque_model(theta_in, s[M_F2], p) if mode >= 0.0 else 0.0
    return OK


# -- one sample, after the estimator ---------------------------------------------------------------
def limited(s: Any, p: Any) -> None:
    """The law's own command limits (the safety gate has its own)."""
    s[O_TPS] = clamp(s[O_TPS], p[TPS_LO], p[TPS_HI])
    s[O_F1] = clamp(s[O_F1], p[F_LO], p[F_HI])
    s[O_F2] = clamp(s[O_F2], p[F_LO], p[F_HI])


def set_command(s: Any, t_ps: float, f1: float, f2: float, phase: float, s_ref: float, td_ref: float, t_c2_req: float) -> None:
    s[O_TPS], s[O_F1], s[O_F2], s[O_PHASE] = t_ps, f1, f2, phase
    s[O_SREF], s[O_TDREF], s[O_TC2REQ] = s_ref, td_ref, t_c2_req


def enter(s: Any, p: Any, phase: float, obs_started: bool) -> int:
    """Entry actions of a new phase (TP: the hand-over torque; IP: the references; lock-up: the start)."""
    t = s[M_T]
    if phase == TORQUE_PHASE:
        if not obs_started:  # T_v_hat (the IP's end torque, eq. 32) would start at the IP from 0
            s[FA] = abs(s[M_WPS] - s[M_WC1])
            return FAULT_NO_ESTIMATOR
        # torque the locked clutch 1 carries now: T_c1 = T_ps - J_ps w_ps' (eq. 1 with T_c2 = 0)
        # (a two-point rate over 10 ms, as before the IP start slope became a fit: the 50-sample fit here moved the
        # hand-over torque and with it the EH-DOB's default case from 0.129 / 3.48 to 0.306 / 7.51; an 11-sample fit
        # gave T_d 4.55 -- the TP's figures are this sensitive to it, and nothing found it wrong)
        acc = ring_rate(s, H_WPS, SLIP_RATE_WINDOW + 1, TP_RATE_SAMPLES, p[DT])
        t_c1 = s[M_TPS] - p[J_PS] * acc
        if not 0.0 < t_c1 < 3.0 * abs(p[SH_TPS]) + 1.0:
            t_c1 = p[SH_TPS]  # implausible: fall back to the source torque
        s[CR_T0], s[CR_TQ0] = t, t_c1
        s[RESET_CH] = 1.0  # clutch 2 starts to engage: d becomes observable (the estimator's channel 1)
    elif phase == INERTIA_PHASE:
        rate = ip_start_slope(s[X0], ring_slope(s, H_SLIP, SLIP_RATE_WINDOW + 1, p[DT]), p[SH_IP_DUR])
        quintic_start(s, t, p[SH_IP_DUR], s[X0], rate)
        s[TD_T0], s[TD_0] = t, s[X2]
        for i in range(int(p[FB_N])):
            s[FB_X + i] = 0.0
    elif phase == LOCKUP:
        if s[HAS_LAST] != 0.0:
            s[LK_T0], s[LK_F0] = s[LAST_TPS], s[LAST_F2]
        else:
            s[LK_T0], s[LK_F0] = p[SH_TPS], p[SH_CLAMP]
    return OK


def inertia_phase(s: Any, p: Any, f1: float, tv_hat: float, d_hat: float) -> None:
    """Composite law ``u = alpha(x) + beta(x) D_hat`` (eq. 22, 32) along the IP references."""
    t = s[M_T]
    # slip reference (QuinticTransition) and its rate
    dur = p[SH_IP_DUR]
    o = SR_C0
    s_ref, s_ref_dot = quintic_at(t - s[SR_T0], dur, 0.0, s[o], s[o + 1], s[o + 2], s[o + 3], s[o + 4], s[o + 5])
    # drive-torque reference: to the second-gear steady torque of the current load estimate
    td0 = s[TD_0]
    if p[USE_TV] != 0.0:
        h, _, _ = quintic_blend((t - s[TD_T0]) / dur)
        r = p[RATIO2]
        td_end = tv_hat + p[SD_JV] * (r * p[SH_TPS] - tv_hat) / p[SD_JTOT]
        td_ref = td0 + (td_end - td0) * h
    else:
        td_ref = td0
    # alpha(x): nominal inverse along the reference + loop-shaping feedback on y_ref - y
    v0 = s_ref_dot - p[A13] * td_ref
    v1 = -p[A33] * td_ref
    t_ps_ff = p[CI00] * v0 + p[CI01] * v1
    t_c2_ff = p[CI10] * v0 + p[CI11] * v1
    b00, b01, b10, b11 = p[BU00], p[BU01] * f1, p[BU10] / f1, p[BU11]  # beta(f1) = S^-1 beta(1) S
    u0, u1 = fb_step(s, p, s_ref - s[X0], td_ref - s[X2])
    t_ps_alpha = t_ps_ff + u0
    t_c2_alpha = t_c2_ff + u1
    ramp_s = p[SH_IP_RAMP]
    g = 1.0 if ramp_s <= 0.0 else clamp((t - s[TD_T0]) / ramp_s, 0.0, 1.0)
    eps_hat = s[EPS_IN]  # post: e_ps_hat + the flange gap, 0 unless the law reads it
    t_ps = t_ps_alpha + b00 * tv_hat + g * b01 * d_hat - g * eps_hat  # e_ps acts as T_ps does: beta = -1
    t_c2_req = t_c2_alpha - f1 * b10 * tv_hat
    force2 = force_for_torque_of(t_c2_req, s[MU_HAT], p) + g * b11 * d_hat
    set_command(s, t_ps, p[SH_OPEN], force2, INERTIA_PHASE, s_ref, td_ref, t_c2_req)


def phase_command(s: Any, p: Any, phase: float, f1: float, tv_hat: float, d_hat: float) -> None:
    t = s[M_T]
    if phase == FIRST_GEAR:
        set_command(s, p[SH_TPS], p[SH_CLAMP], p[SH_OPEN], phase, NAN, NAN, NAN)
    elif phase == TORQUE_PHASE:
        cap1, t_c2 = torque_crossing(t, s[CR_T0], p[SH_TP_DUR], s[CR_TQ0], p[SH_MARGIN])
        force2 = force_for_torque_of(t_c2, p[MU_NOM], p)
        if p[SH_TP_FCOMP] != 0.0:
            force2 += p[BU11] * d_hat  # matched part of eq. 32: the actuator error
        force1 = force_for_torque_of(cap1, p[MU_NOM], p) if cap1 > 0 else p[SH_OPEN]
        set_command(s, p[SH_TPS], force1, force2, phase, NAN, NAN, t_c2)
    elif phase == INERTIA_PHASE:
        inertia_phase(s, p, f1, tv_hat, d_hat)
    elif phase == LOCKUP:
        frac = py_min(1.0, elapsed(s, t) / p[SH_LOCK_RAMP])
        t0, f0 = s[LK_T0], s[LK_F0]
        set_command(s, t0 + (p[SH_TPS] - t0) * frac, p[SH_OPEN], f0 + (p[SH_CLAMP] - f0) * frac, phase, NAN, NAN, NAN)
    elif phase == SECOND_GEAR:
        set_command(s, p[SH_TPS], p[SH_OPEN], p[SH_CLAMP], phase, NAN, NAN, NAN)
    else:
        set_command(s, 0.0, p[SH_OPEN], p[SH_OPEN], ABORTED, NAN, NAN, NAN)


def post(s: Any, p: Any, tv_est: float, d_est: float, obs_mode: float, obs_held: bool, obs_started: bool) -> int:
    """The rest of the sample from the estimates (eq. 14, phase machine, the law, the limits)."""
    s[RESET_CH] = 0.0
    tv_hat = tv_est if p[USE_TV] != 0.0 else 0.0  # what the law may read (LAW_ESTIMATES)
    d_hat = d_est if p[USE_D] != 0.0 else 0.0
    eps_hat = s[EPS_IN] if p[USE_EPS] != 0.0 else 0.0
    if not (math.isfinite(tv_hat) and math.isfinite(d_hat) and math.isfinite(eps_hat)):
        s[FE0], s[FE1] = tv_est, d_est  # s[EPS_IN] keeps the e_ps estimate for the message
        return FAULT_ESTIMATE
    eps_est = s[EPS_IN]  # the estimate (telemetry; not finite only where the law does not read it)
    lim_d = p[D_LIM]
    d_hat = clamp(d_hat, -lim_d, lim_d)  # a diverging estimate must not drive the actuator
    if math.isfinite(d_est):
        d_est = clamp(d_est, -lim_d, lim_d)
    if s[HAS_LAST] != 0.0 and p[GAP_ALPHA] > 0.0:  # the T_ps flange against the previous command, low-passed
        raw = s[M_TPS] - s[LAST_TPS]
        if s[GAP_N] == 0.0:
            s[TPS_GAP], s[GAP_N] = raw, 1.0
        else:
            s[TPS_GAP] += p[GAP_ALPHA] * (raw - s[TPS_GAP])
    # what the law reads: the estimate relative to the command (a flange zero error is not fed back), 0 if unused
    s[EPS_IN] = eps_hat + s[TPS_GAP] if p[USE_EPS] != 0.0 else 0.0
    theta2 = s[M_TH2]
    # eq. 14: friction coefficient of clutch 2 from its angle and (corrected) force
    if (
        s[PHASE] == INERTIA_PHASE
        and obs_mode == 0.0
        and not obs_held
        and normal_force_of(theta2, p) > MU_MIN_NORMAL_N
        and abs(s[X0]) > MU_MIN_SLIP_RAD_S
    ):
        mu_meas = friction_coefficient_of(theta2, s[M_F2] + d_hat, p)
        if 0.05 < mu_meas < 0.9:
            s[MU_HAT] += p[MU_ALPHA] * (mu_meas - s[MU_HAT])
    ring_push(s, H_SLIP, SLIP_RATE_WINDOW + 1, s[X0])
    ring_push(s, H_WPS, SLIP_RATE_WINDOW + 1, s[M_WPS])
    prev = s[PHASE]
    phase = seq_advance(s, p, s[M_T], s[M_WC1], s[X0])
    if phase != prev:
        code = enter(s, p, phase, obs_started)
        if code != OK:
            return code
    phase_command(s, p, phase, s[F1V], tv_hat, d_hat)
    limited(s, p)
    if not (math.isfinite(s[O_TPS]) and math.isfinite(s[O_F1]) and math.isfinite(s[O_F2])):
        return FAULT_COMMAND
    s[O_TVHAT], s[O_DHAT], s[O_MUHAT], s[O_EPSHAT] = tv_est, d_est, s[MU_HAT], eps_est
    s[LAST_TPS], s[LAST_F2], s[HAS_LAST] = s[O_TPS], s[O_F2], 1.0
    return OK


# -- the Kalman filter's flat state (brdct_hil.control.estimator.DisturbanceKalman) ---------------
# e[0:n] state, e[n:n+3] inputs [T_ps, T_c2,model, T_c1], e[n+3:n+7] the measurement y: e[0:n+7] is
# the vector the one-step matrix multiplies. Then, from b = n + 7:
K_F1, K_MODE, K_STARTED, K_HELD, K_INSET, K_COASTED, K_DH0, K_DH1, K_DH2, K_HN, K_HHEAD, K_HIST = range(12)
I_TV, I_EC, I_EPS = 4, 6, 8
N_PHYS = 9  # states before the T_d delay states
HIST_W = 5  # estimates kept per sample for a rollback: [T_v, T_v', e_c, e_c', e_ps] = e[4:9]


def kalman_length(n: int, history: int) -> int:
    """Length of the flat state of a filter with ``n`` states keeping ``history`` estimates."""
    return n + 7 + K_HIST + HIST_W * history + n


def kalman_publish(e: Any, n: int) -> None:
    b = n + 7
    e[b + K_DH0] = e[I_TV]
    e[b + K_DH1] = e[I_EC] / e[b + K_F1]
    e[b + K_DH2] = e[I_EPS]


def kalman_reset(e: Any, n: int, x0: float, x1: float, x2: float, x3: float, f1: float, est0: float, est1: float,
                 mode: float) -> None:  # fmt: skip
    """Start at the measurement with ``D_hat = (est0, est1)``, rates 0; the T_d delay states at ``x2``."""
    b = n + 7
    for i in range(N_PHYS, n):
        e[i] = x2
    e[0], e[1], e[2], e[3] = x0, x1, x2, x3
    e[4], e[5], e[6], e[7], e[I_EPS] = est0, 0.0, est1 * f1, 0.0, 0.0
    e[b + K_F1], e[b + K_MODE] = f1, mode
    e[b + K_STARTED], e[b + K_HELD], e[b + K_INSET] = 1.0, 0.0, 0.0
    e[b + K_HN], e[b + K_HHEAD] = 0.0, 0.0
    kalman_publish(e, n)


def kalman_reset_channel(e: Any, n: int, channel: int, estimate: float) -> None:
    """Restart one disturbance (``0``: T_v, ``1``: d) at ``estimate`` with zero rate."""
    b = n + 7
    i = I_TV if channel == 0 else I_EC
    e[i] = estimate if channel == 0 else estimate * e[b + K_F1]
    e[i + 1] = 0.0
    kalman_publish(e, n)


def kalman_hold(e: Any, n: int, history: int, rollback: int) -> None:
    """Freeze ``D_hat``; with ``rollback > 0`` first restore the estimate of that many samples ago."""
    b = n + 7
    hn = int(e[b + K_HN])
    if rollback > 0 and e[b + K_HELD] == 0.0 and hn > 0:
        k = rollback if rollback < hn else hn
        o = b + K_HIST + HIST_W * ((int(e[b + K_HHEAD]) - k) % history)
        for i in range(HIST_W):
            e[4 + i] = e[o + i]
        kalman_publish(e, n)
    e[b + K_HN], e[b + K_HHEAD] = 0.0, 0.0
    e[b + K_HELD], e[b + K_COASTED] = 1.0, 0.0


def kalman_coast(e: Any, n: int, dt: float, j_v: float, t_d: float) -> None:
    """While held: the wheel-speed state by eq. 3, ``J_v w_v' = T_d - T_v`` (``T_d`` measured)."""
    b = n + 7
    if e[b + K_HELD] != 0.0:
        e[3] += dt * (t_d - e[I_TV]) / j_v
        e[b + K_COASTED] = 1.0


def kalman_set_inputs(e: Any, n: int, t_ps_nm: float, t_c2_model_nm: float, t_c1_nm: float) -> None:
    e[n], e[n + 1], e[n + 2] = t_ps_nm, t_c2_model_nm, t_c1_nm
    e[n + 7 + K_INSET] = 1.0


def kalman_begin_update(e: Any, n: int, x0: float, x1: float, x2: float, x3: float, f1: float, mode: float) -> bool:
    """First half of an update: ``False`` when it resumed from a hold (done: physical states from the
    measurement, the wheel speed as coasted), ``True`` when the one-step product must follow."""
    b = n + 7
    if e[b + K_STARTED] == 0.0:
        raise RuntimeError("DisturbanceKalman.update before reset")
    if e[b + K_HELD] != 0.0:
        w_v = e[3] if e[b + K_COASTED] != 0.0 else x3
        e[0], e[1], e[2], e[3] = x0, x1, x2, w_v
        for i in range(N_PHYS, n):
            e[i] = x2
        e[b + K_HELD], e[b + K_INSET] = 0.0, 0.0
        e[b + K_F1], e[b + K_MODE] = f1, mode
        kalman_publish(e, n)
        return False
    if e[b + K_INSET] == 0.0:
        raise RuntimeError("DisturbanceKalman.update without set_inputs for the elapsed sample")
    e[n + 3], e[n + 4], e[n + 5], e[n + 6] = x0, x1, x2, x3
    return True


def kalman_end_update(e: Any, n: int, history: int, new: Any, f1: float, mode: float) -> None:
    """Second half: the product's rows ``new`` become the state; remember the estimate."""
    b = n + 7
    for i in range(n):
        e[i] = new[i]
    e[b + K_F1], e[b + K_MODE], e[b + K_INSET] = f1, mode, 0.0
    if history > 0:
        head = int(e[b + K_HHEAD])
        o = b + K_HIST + HIST_W * head
        for i in range(HIST_W):
            e[o + i] = e[4 + i]
        e[b + K_HHEAD] = (head + 1) % history
        if e[b + K_HN] < history:
            e[b + K_HN] += 1.0
    kalman_publish(e, n)


# -- the whole sample with the Kalman filter (what numba compiles) --------------------------------
def step_kalman(
    s: Any, p: Any, t: float, w_ps: float, w_c1: float, w_c2: float, w_v: float, th1: float, th2: float,
    f1m: float, f2m: float, t_ps: float, t_d: float,
) -> int:  # fmt: skip
    """:func:`pre`, the Kalman filter's sample (as :meth:`ShiftController._observe` drives it) and
    :func:`post`, on ``s`` with the filter's flat state at ``s[p[E_O]:]`` and its one-step matrices
    in ``p`` after the loop-shaping controller's."""
    set_measurement(s, t, w_ps, w_c1, w_c2, w_v, th1, th2, f1m, f2m, t_ps, t_d)
    code = pre(s, p)
    if code != OK:
        return code
    eo = int(p[E_O])
    e = s[eo:]
    nfb = int(p[FB_N])
    ko = int(p[FB_O]) + nfb * nfb + 4 * nfb + 4  # the filter's header in p: [n, history, dt, j_v]
    kn, kh = int(p[ko]), int(p[ko + 1])
    dt, j_v = p[ko + 2], p[ko + 3]
    steps = ko + 4
    b = kn + 7
    mode = s[OBS_MODE]
    f1 = s[F1V]
    late = p[LATE] != 0.0
    x0, x1, x2, x3 = s[X0], s[X1], s[X2], w_v
    if mode < 0.0:
        if e[b + K_STARTED] != 0.0 and e[b + K_HELD] == 0.0:
            kalman_hold(e, kn, kh, int(p[ROLLBACK]))
        if e[b + K_STARTED] != 0.0:
            kalman_coast(e, kn, dt, j_v, x2)
    else:
        if e[b + K_STARTED] == 0.0:
            kalman_reset(e, kn, x0, x1, x2, x3, f1, 0.0, 0.0, mode)
        else:
            if late:
                kalman_set_inputs(e, kn, t_ps, s[TC2_IN], 0.0)
            if kalman_begin_update(e, kn, x0, x1, x2, x3, f1, mode):
                # the elapsed sample's model: row i of its [(I-KH)Phi | (I-KH)Gamma | K] times e[0:n+7]
                o = steps + int(e[b + K_MODE]) * kn * (kn + 7)
                new = b + K_HIST + HIST_W * kh
                for i in range(kn):
                    acc = 0.0
                    row = o + i * (kn + 7)
                    for j in range(kn + 7):
                        acc += p[row + j] * e[j]
                    e[new + i] = acc
                kalman_end_update(e, kn, kh, e[new:new + kn], f1, mode)
        if not late:  # mode 0 runs with clutch 1 open; mode 1 has T_c1 internal
            kalman_set_inputs(e, kn, t_ps, s[TC2_IN], 0.0)
    s[EPS_IN] = e[b + K_DH2]
    code = post(s, p, e[b + K_DH0], e[b + K_DH1], e[b + K_MODE], e[b + K_HELD] != 0.0, e[b + K_STARTED] != 0.0)
    if s[RESET_CH] != 0.0:
        kalman_reset_channel(e, kn, 1, 0.0)
    return code


# -- compiled path ---------------------------------------------------------------------------------
_JITABLE = (
    _br.lever_ratio_of, _br.spring_force_of, normal_force_of, _br.g_force_of, _br.g_spring_of, f1_of, f2_of,
    _br.clutch_torque_of, friction_coefficient_of, _br.angle_for_normal_force_of, force_for_torque_of,
    clamp, py_max, py_min, ring_push, ring_rate, ring_slope, ip_start_slope, ring_absmax, locked_early, ring_mean, enter_phase, elapsed, seq_advance, quintic_blend,
    quintic_coefficients, quintic_at, torque_crossing, quintic_start, fb_step, set_measurement, clutch2_torque_model, pre, limited, set_command, enter,
    inertia_phase, phase_command, post, kalman_publish, kalman_reset, kalman_reset_channel, kalman_hold,
    kalman_coast, kalman_set_inputs, kalman_begin_update, kalman_end_update,
)  # fmt: skip
_compiled: dict[str, Any] | None = None


def compiled() -> dict[str, Any] | None:
    """The compiled entry point (``step_kalman``) or ``None`` without numba (see :mod:`brdct_hil.jit`)."""
    global _compiled
    if _compiled is None:
        _compiled = compile_kernel("controller core", (__file__, _br.__file__, _ref.__file__), _JITABLE,
                                   {"step_kalman": step_kalman}) or {}  # fmt: skip
    return _compiled or None

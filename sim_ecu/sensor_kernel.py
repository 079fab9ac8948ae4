"""The bench's sensor chain as plain functions over flat state (one implementation).

:mod:`sim_ecu.sensors` keeps each sensor's state in a flat sequence (indices below) and calls
these functions once per bench cycle: as they are (the reference path, lists of floats) or, with
the optional extra ``[fast]``, compiled by numba from this very source (:mod:`brdct_hil.jit`), all
ten channels of the ``realistic`` set in one call (:func:`bench_step`). The step draws no random
number: the noise of a quantised sensor arrives as its value, drawn ahead from the sensor's own
generator -- ``random.gauss`` on the reference path, :func:`gauss_block` (the same sequence
from the generator's Mersenne-Twister state) on the compiled one -- so both see the same values.

Models (see :mod:`sim_ecu.sensors` for the hardware classes):

* :func:`encoder_speed`: an incremental encoder's shaft angle integrated from the true speed
  (trapezoidal rule over the cycle), edges at ``n + e_n`` counts, the speed by the period (M/T)
  method or the count difference, the ECU crystal's scale error;
* :func:`quantised`: ``quantise(value + bias + noise)`` to the converter's resolution;
* :func:`delayed`: a latency of ``n`` cycles (a ring buffer filled with the first value).

A non-finite true value reads as NaN on an encoder (nothing to count; its state is kept), as
does a count position beyond 2^52 (no encoder counts that far; the float would no longer hold a
whole count), and passes unquantised through a converter: the consumer's range checks see it.
Every floor is taken in floats (:func:`floor_float`), so the compiled path cannot wrap an int64.
"""

from __future__ import annotations

import math
from typing import Any

from brdct_hil.jit import compile_kernel

# -- encoder state e ------------------------------------------------------------------------------
#: time and true speed of the last cycle, continuous count position, counts seen, last edge
#: (count, time), whether an edge was seen, last estimate, whether the first cycle has run
E_T, E_W, E_C, E_N, E_EDGE_N, E_EDGE_T, E_HAS_EDGE, E_EST, E_STARTED = range(9)
N_ENC_STATE = 9
# -- encoder parameters ep ------------------------------------------------------------------------
#: counts per revolution, count angle q [rad], 1.0 = period (M/T) method, capture clock [Hz], scale
EP_NREV, EP_Q, EP_PERIOD, EP_CLK, EP_SCALE = range(5)
N_ENC_PARAM = 5
# -- converter parameters ap ----------------------------------------------------------------------
AP_RES, AP_BIAS = range(2)
N_AN_PARAM = 2
# -- delay state ds (the ring buffer itself is a separate sequence) -------------------------------
#: latency in cycles, next slot, 1.0 once filled with the first value
DS_N, DS_HEAD, DS_FILLED = range(3)
N_DELAY_STATE = 3
#: channels of :func:`bench_step`: 4 encoders, then 6 converters (the order of ``SensorSet``)
N_ENC, N_AN = 4, 6


#: 2^52: every double of at least this magnitude is a whole number (and a floor of it converted to an
#: int64 would overflow long before the float runs out of range). A count position beyond it
#: reads NaN: no encoder counts that far (2e11 revolutions of the finest disk here).
_WHOLE = 4503599627370496.0


def floor_float(x: float) -> float:
    """``floor(x)`` as a float, for any double (NaN and +-inf pass through): the compiled
    ``math.floor`` converts to int64, which wraps above 2^63."""
    return float(math.floor(x)) if abs(x) < _WHOLE else x


def counted(c: float, err: Any, nr: int) -> int:
    """Edges passed at position ``c``: the largest ``n`` with ``n + e_n <= c`` (``|c| < 2^52``)."""
    n = int(math.floor(c))
    while n + err[n % nr] > c:
        n -= 1
    while n + 1 + err[(n + 1) % nr] <= c:
        n += 1
    return n


def edge_time(n: int, c: float, t_s: float, w_rad_s: float, err: Any, ep: Any) -> float:
    """Time stamp of the last edge passed (count ``n``, position ``c`` at ``t_s``), floored to the clock."""
    nr = int(ep[EP_NREV])
    pos = n + err[n % nr] if w_rad_s >= 0.0 else n + 1 + err[(n + 1) % nr]
    back = (c - pos) * ep[EP_Q] / w_rad_s if w_rad_s != 0.0 else 0.0
    t = t_s - max(0.0, back)
    clk = ep[EP_CLK]
    return floor_float(t * clk) / clk


def period_estimate(e: Any, ep: Any, err: Any, n: int, c: float, t_s: float, w_rad_s: float) -> float:
    """M/T speed: counts between the last edges of two cycles over the time between them;
    without a new edge the last estimate, bounded by one count over the elapsed time."""
    est = e[E_EST]
    if n == int(e[E_N]) or w_rad_s == 0.0:
        if e[E_HAS_EDGE] == 0.0:
            return 0.0
        bound = ep[EP_Q] / max(t_s - e[E_EDGE_T], 1e-9)
        return math.copysign(min(abs(est), bound), est)
    t_e = edge_time(n, c, t_s, w_rad_s, err, ep)
    had, prev_n, prev_t = e[E_HAS_EDGE], e[E_EDGE_N], e[E_EDGE_T]
    e[E_EDGE_N], e[E_EDGE_T], e[E_HAS_EDGE] = float(n), t_e, 1.0
    if had == 0.0 or t_e <= prev_t:
        return est
    return (n - int(prev_n)) * ep[EP_Q] / (t_e - prev_t)


def encoder_speed(e: Any, ep: Any, err: Any, t_s: float, w_rad_s: float) -> float:
    """One ECU cycle of an encoder at time ``t_s`` with true speed ``w_rad_s``: the speed it
    publishes before the latency (crystal scale error applied)."""
    if not (math.isfinite(t_s) and math.isfinite(w_rad_s)):
        return math.nan
    nr = int(ep[EP_NREV])
    if not abs(e[E_C]) < _WHOLE:  # a count position no encoder reaches (see _WHOLE)
        return math.nan
    if e[E_STARTED] == 0.0:  # first cycle: the shaft has been turning at w for a while
        e[E_STARTED], e[E_T], e[E_W] = 1.0, t_s, w_rad_s
        n = counted(e[E_C], err, nr)
        e[E_N] = float(n)
        if w_rad_s != 0.0:
            e[E_EDGE_N], e[E_EDGE_T], e[E_HAS_EDGE] = float(n), edge_time(n, e[E_C], t_s, w_rad_s, err, ep), 1.0
        e[E_EST] = w_rad_s
        return w_rad_s * ep[EP_SCALE]
    dt = t_s - e[E_T]
    c = e[E_C] + 0.5 * (e[E_W] + w_rad_s) * dt / ep[EP_Q]
    if not abs(c) < _WHOLE:  # non-finite, or a count position no encoder reaches: nothing to publish
        return math.nan
    n = counted(c, err, nr)
    if ep[EP_PERIOD] != 0.0:
        est = period_estimate(e, ep, err, n, c, t_s, w_rad_s)
    else:
        est = (n - int(e[E_N])) * ep[EP_Q] / dt if dt > 0.0 else e[E_EST]
    e[E_T], e[E_W], e[E_C], e[E_N], e[E_EST] = t_s, w_rad_s, c, float(n), est
    return est * ep[EP_SCALE]


def round_half_even(x: float) -> float:
    """``round(x)`` of Python (ties to even) as a float, ``x`` finite."""
    r = floor_float(x)
    frac = x - r  # exact: r and x are within one unit (0 from 2^52 on)
    if frac > 0.5 or (frac == 0.5 and r % 2.0 != 0.0):
        r += 1.0
    return r


def quantised(v: float, ap: Any, noise: float) -> float:
    """``quantise(v + bias + noise)`` to the resolution ``ap[AP_RES]`` (0: none)."""
    y = v + ap[AP_BIAS] + noise
    res = ap[AP_RES]
    if res > 0.0 and math.isfinite(y):
        y = round_half_even(y / res) * res
    return y


def delayed(buf: Any, ds: Any, v: float) -> float:
    """``v`` of ``ds[DS_N]`` cycles ago (the first value before that); ``buf`` holds ``ds[DS_N]`` slots."""
    n = int(ds[DS_N])
    if n == 0:
        return v
    if ds[DS_FILLED] == 0.0:
        for i in range(n):
            buf[i] = v
        ds[DS_FILLED] = 1.0
    h = int(ds[DS_HEAD])
    out = buf[h]
    buf[h] = v
    ds[DS_HEAD] = float((h + 1) % n)
    return out


def bench_step(
    t_s: float, x: Any, out: Any, enc: Any, enc_p: Any, err: Any, an_p: Any, noise: Any, k: int, buf: Any, ds: Any
) -> None:
    """One cycle of all ten channels: true values ``x`` (speeds w_ps, w_c1, w_c2, w_v, then
    theta1, force1, theta2, force2, T_ps, T_d) -> published values ``out`` in the same order.

    Per channel ``i``: ``enc[i]``/``enc_p[i]``/``err[i]`` (encoders, ``i < 4``), ``an_p[j]`` and
    the noise value ``noise[j][k]`` (converter ``j = i - 4``), ``buf[i]``/``ds[i]`` (latency).
    """
    for i in range(N_ENC):
        out[i] = delayed(buf[i], ds[i], encoder_speed(enc[i], enc_p[i], err[i], t_s, x[i]))
    for j in range(N_AN):
        i = N_ENC + j
        out[i] = delayed(buf[i], ds[i], quantised(x[i], an_p[j], noise[j][k]))


_TWO_PI = 2.0 * math.pi
_RES53 = 1.0 / 9007199254740992.0


def gauss_block(raw: Any, sigma: float, out: Any) -> None:
    """``out[i] = random.gauss(0.0, sigma)`` for a generator whose next 32-bit Mersenne-Twister
    outputs are ``raw`` (``2 len(out)`` of them, ``len(out)`` even): CPython's ``random()``
    (53 bits from two outputs) and its Box-Muller pair (``gauss`` returns the cosine value and
    keeps the sine one for the next call), operation for operation."""
    if len(out) % 2:
        raise ValueError("gauss_block fills pairs: len(out) must be even")
    for i in range(len(out) // 2):
        u1 = ((raw[4 * i] >> 5) * 67108864.0 + (raw[4 * i + 1] >> 6)) * _RES53
        u2 = ((raw[4 * i + 2] >> 5) * 67108864.0 + (raw[4 * i + 3] >> 6)) * _RES53
        x2pi = u1 * _TWO_PI
        g2rad = math.sqrt(-2.0 * math.log(1.0 - u2))
        out[2 * i] = 0.0 + (math.cos(x2pi) * g2rad) * sigma
        out[2 * i + 1] = 0.0 + (math.sin(x2pi) * g2rad) * sigma


# -- compiled path --------------------------------------------------------------------------------
_JITABLE = (floor_float, counted, edge_time, period_estimate, encoder_speed, round_half_even, quantised, delayed)
_compiled: dict[str, Any] | None = None


def compiled() -> dict[str, Any] | None:
    """The compiled entry points (``bench_step``, ``gauss_block``) or ``None`` without numba."""
    global _compiled
    if _compiled is None:
        entries = {"bench_step": bench_step, "gauss_block": gauss_block}
        _compiled = compile_kernel("sensor chain", (__file__,), _JITABLE, entries) or {}
    return _compiled or None

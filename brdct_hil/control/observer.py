"""Extended high-order disturbance observer (EH-DOB), paper eq. 48-55.

Estimates ``D = [T_v, d]`` (road load torque, actuator force uncertainty) of the BR-DCT
powertrain ``x' = f_BR(x, u; t) + F_BR(t) D`` (eq. 48-49, ``F_BR = b_d``)::

    z'  = F+' x + F+ f_BR(x, u; t) + D_hat            (51a)
    D_hat = sum_{k=0..q} Gamma_k g_k                   (51b; the text's k=5 is q, default 3)
    g_0 = F+ x - z,   g_k = int g_{k-1}                (52)

``F+`` is the pseudo-inverse of ``F_BR(t) = b_d(theta)`` (it changes with the actuator
angle through ``f1``; its time derivative enters through the ``F+' x`` term). Then
``g_0' = D - D_hat`` and the error obeys eq. 54; with all ``q+1`` poles of eq. 55 at
``-w_o`` the continuous gains are the binomial coefficients of ``(s + w_o)^(q+1)``.

Discrete time (sample time ``dt``): the ``F+' x`` term is taken exactly as the increment
``(F+_k - F+_{k-1}) x_k`` so that ``g_0,k - g_0,k-1 = F+_{k-1} (x_k - x_{k-1}) - dt (...)``
(product rule, no numerical differentiation of ``F+``), the drift ``A x`` is integrated with the trapezoidal
rule over the two measured samples, the inputs are held over the sample (as the bench
applies them), the integrators of eq. 52 are forward-Euler, and the gains are placed (Ackermann) so that the *discrete* error dynamics
have all poles at ``exp(-w_o dt)``: the sampled image of eq. 55. For sampled polynomial
disturbances of degree ``<= q`` the chain of ``q+1`` summators drives the error to zero.

The step is plain Python floats (no numpy) to keep well under 30 us per call.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence

import numpy as np

from brdct_hil.control.disturbance import DisturbanceEstimator
from brdct_hil.model.ballramp import BallRamp
from brdct_hil.model.powertrain import LinearPowertrain
from brdct_hil.params import ObserverParams


def binomial_gains(order_q: int, pole_rad_s: float) -> list[float]:
    """Continuous gains ``gamma_k`` with ``s^(q+1) + gamma_0 s^q + ... + gamma_q = (s + w)^(q+1)`` (eq. 55)."""
    n = order_q + 1
    return [math.comb(n, k + 1) * pole_rad_s ** (k + 1) for k in range(n)]


def chain_matrices(order_q: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Open-loop summator chain ``G_{k+1} = A0 G_k + b (D_k - D_hat_k)`` of eq. 52 (Euler)."""
    n = order_q + 1
    a0 = np.eye(n) + dt * np.eye(n, k=-1)
    b = np.zeros(n)
    b[0] = dt
    return a0, b


def discrete_gains(order_q: int, pole_rad_s: float, dt: float) -> list[float]:
    """Gains ``Gamma_k`` placing all ``q+1`` discrete error poles at ``p = exp(-w dt)``.

    In the delta operator ``delta = (z - 1)/dt`` the Euler summator chain is ``N - e_0 Gamma``
    (``N`` the shift), whose characteristic polynomial is ``delta^(q+1) + Gamma_0 delta^q + ... +
    Gamma_q``, the discrete twin of eq. 55. ``(z - p)^(q+1) = dt^(q+1) (delta + w_d)^(q+1)`` with
    ``w_d = (1 - p)/dt``, so the gains are the binomial coefficients of ``(delta + w_d)^(q+1)``
    (closed form: no ill-conditioned pole placement; ``w_d -> w`` as ``dt -> 0``).
    """
    w_d = (1.0 - math.exp(-pole_rad_s * dt)) / dt
    return binomial_gains(order_q, w_d)


def error_dynamics(order_q: int, gains: Sequence[float], dt: float) -> np.ndarray:
    """Closed-loop matrix ``A0 - b Gamma`` of the discrete estimation error (for tests/design)."""
    a0, b = chain_matrices(order_q, dt)
    return a0 - np.outer(b, np.asarray(gains, dtype=float))


class _ModeRows:
    """One model's rows for the observer: ``A``, ``B`` columns and the ``F+`` rows."""

    __slots__ = ("a", "b1", "b2", "bc1", "p1", "p2", "pa1", "pa2")

    def __init__(self, model: LinearPowertrain) -> None:
        self.a = [[float(v) for v in row] for row in model.a]
        self.b1 = [float(v) for v in model.b[:, 0]]
        self.b2 = [float(v) for v in model.b[:, 1]]
        self.bc1 = [float(v) for v in model.b_c1]
        # Closed-form pseudo-inverse of b_d = [e, f1 h], h = -B_2:
        # F+ = [[(hh e - eh h) / det], [(ee h - eh e) / (f1 det)]], det = ee hh - eh^2.
        ev = [float(v) for v in model.e]
        hv = [-v for v in self.b2]
        ee = sum(v * v for v in ev)
        hh = sum(v * v for v in hv)
        eh = sum(x * y for x, y in zip(ev, hv))
        det = ee * hh - eh * eh
        self.p1 = [(hh * ev[i] - eh * hv[i]) / det for i in range(3)]
        self.p2 = [(ee * hv[i] - eh * ev[i]) / det for i in range(3)]  # divided by f1 at run time
        # F+ A, precomputed (row 2 again without the 1/f1)
        self.pa1 = [sum(self.p1[i] * self.a[i][j] for i in range(3)) for j in range(3)]
        self.pa2 = [sum(self.p2[i] * self.a[i][j] for i in range(3)) for j in range(3)]


class EHDOB(DisturbanceEstimator):
    """Discrete EH-DOB of the BR-DCT powertrain (eq. 51-52) for ``D = [T_v, d]``.

    ``models[0]`` is the inertia-phase model of eq. 16 (clutch 1 open); further models (e.g.
    :meth:`LinearPowertrain.clutch1_locked` for first gear and the torque phase) may be
    selected per sample with ``mode``: a change of model is a jump of ``F_BR`` that eq. 51a's
    ``F+' x`` term absorbs, so the estimate stays continuous.

    Call :meth:`reset` once with the first measurement, then every sample :meth:`update`
    with the new measurement followed by :meth:`set_inputs` with the inputs that will act
    until the next sample. Every state exists from construction: before :meth:`reset`
    (:attr:`started` false) ``D_hat`` is the start estimate, :meth:`reset_channel` sets it,
    and only :meth:`update` refuses (``RuntimeError``: there is no previous measurement).
    """

    def __init__(
        self,
        model: LinearPowertrain | Sequence[LinearPowertrain],
        ramp: BallRamp,
        params: ObserverParams,
        dt: float,
        history_samples: int = 0,
    ) -> None:
        models = [model] if isinstance(model, LinearPowertrain) else list(model)
        self.model = models[0]
        self.ramp = ramp
        self.dt = dt
        self.q = params.order_q
        self.gains = [discrete_gains(self.q, w, dt) for w in params.poles_rad_s]
        self._modes = [_ModeRows(m) for m in models]
        self._mode = 0
        self._started = False
        self._fbr_proj: tuple[float, float] | None = None
        self._held = False
        self._history: deque[tuple[list[list[float]], list[float]]] = deque(maxlen=history_samples)
        # the last measurement, f1 and z: placeholders (the ramp at rest) until reset() sets them;
        # every attribute exists from construction, so each method is defined in every state
        self._x = [0.0, 0.0, 0.0]
        self._f1 = ramp.f1(0.0)
        self._z = [0.0, 0.0]
        self.reset_state()

    # -- helpers ---------------------------------------------------------------------------
    def pinv(self, f1: float, mode: int = 0) -> list[list[float]]:
        """``F+ = pinv(b_d(theta))`` (2x3) for the current ``f1(theta)``."""
        m = self._modes[mode]
        return [list(m.p1), [v / f1 for v in m.p2]]

    def drift(
        self, x: Sequence[float], t_ps_nm: float, t_c2_model_nm: float, t_c1_nm: float, mode: int = 0
    ) -> list[float]:
        """``f_BR(x, u; t) = f(x) + b_u u`` (eq. 49a), written as ``A x + B [T_ps, T_c2] + B_c1 T_c1``."""
        m = self._modes[mode]
        a, b1, b2, c1 = m.a, m.b1, m.b2, m.bc1
        return [
            a[i][0] * x[0] + a[i][1] * x[1] + a[i][2] * x[2]
            + b1[i] * t_ps_nm + b2[i] * t_c2_model_nm + c1[i] * t_c1_nm
            for i in range(3)
        ]

    def reset_state(self, estimate: Sequence[float] = (0.0, 0.0)) -> None:
        """Clear the summator chains; start ``D_hat`` at ``estimate`` (via the last summator)."""
        n = self.q + 1
        self.g = [[0.0] * n for _ in range(2)]
        for ch in range(2):
            self.g[ch][-1] = estimate[ch] / self.gains[ch][-1]
        self.d_hat = [float(estimate[0]), float(estimate[1])]
        self._started = False
        self._held = False
        self._history.clear()
        self._fbr_proj = None

    def reset(
        self,
        x: Sequence[float],
        f1: float,
        estimate: Sequence[float] = (0.0, 0.0),
        mode: int = 0,
    ) -> None:
        """Start at measurement ``x`` with ``g_0 = 0`` (``z = F+ x``) and ``D_hat = estimate``."""
        self.reset_state(estimate)
        m = self._modes[mode]
        p1, p2 = m.p1, m.p2
        self._x = [float(v) for v in x]
        self._f1 = f1
        self._mode = mode
        self._z = [
            p1[0] * x[0] + p1[1] * x[1] + p1[2] * x[2],
            (p2[0] * x[0] + p2[1] * x[1] + p2[2] * x[2]) / f1,
        ]
        self._fbr_proj = None
        self._started = True

    def reset_channel(self, channel: int, estimate: float = 0.0) -> None:
        """Restart one channel (e.g. ``d`` when its clutch starts to engage) at ``estimate``.

        Before :meth:`reset` only the channel's summators and estimate are set (``z`` follows
        from the first measurement there).
        """
        if self._started:
            m = self._modes[self._mode]
            row = m.p1 if channel == 0 else [v / self._f1 for v in m.p2]
            x = self._x
            self._z[channel] = row[0] * x[0] + row[1] * x[1] + row[2] * x[2]  # g_0 = 0
        g = self.g[channel]
        for k in range(len(g)):
            g[k] = 0.0
        g[-1] = estimate / self.gains[channel][-1]
        self.d_hat[channel] = float(estimate)

    def coast(self, x: Sequence[float]) -> None:
        """While held: nothing to carry (the EH-DOB has no wheel-speed state; see
        :meth:`brdct_hil.control.estimator.DisturbanceKalman.coast`)."""

    def hold(self, rollback_samples: int = 0) -> None:
        """Freeze ``D_hat`` (no model fits the plant right now, e.g. a clutch breaking away).

        ``rollback_samples > 0`` first restores the estimate of that many samples ago (from the
        ``history_samples`` kept): a model violation is detected some samples after it began,
        and the samples in between have already pulled the estimate away. The next
        :meth:`update` resumes bumplessly: ``z`` is re-based so that ``g_0`` and hence ``D_hat``
        continue from their frozen values.
        """
        if rollback_samples > 0 and not self._held and self._history:
            k = min(rollback_samples, len(self._history))
            g, d_hat = self._history[-k]
            self.g = [list(row) for row in g]
            self.d_hat = list(d_hat)
        self._history.clear()
        self._held = True
        self._fbr_proj = None

    def set_inputs(self, t_ps_nm: float, t_c2_model_nm: float, t_c1_nm: float) -> None:
        """Record the inputs acting over the coming sample (zero-order hold): ``F+ b_u u`` of eq. 51a."""
        m = self._modes[self._mode]
        bu = [m.b1[i] * t_ps_nm + m.b2[i] * t_c2_model_nm + m.bc1[i] * t_c1_nm for i in range(3)]
        p1, p2, f1 = m.p1, m.p2, self._f1
        self._fbr_proj = (
            p1[0] * bu[0] + p1[1] * bu[1] + p1[2] * bu[2],
            (p2[0] * bu[0] + p2[1] * bu[1] + p2[2] * bu[2]) / f1,
        )

    def update(self, x: Sequence[float], f1: float, mode: int = 0) -> tuple[float, float]:
        """Advance one sample to measurement ``x`` (``f1 = f1(theta_k)``, model ``mode``).

        Returns ``(T_v_hat, d_hat)``. Uses the inputs given to :meth:`set_inputs` at the
        previous sample.
        """
        if not self._started:
            raise RuntimeError("EHDOB.update before reset")
        if self._held:
            return self._resume(x, f1, mode)
        if self._fbr_proj is None:
            raise RuntimeError("EHDOB.update without set_inputs for the elapsed sample")
        dt = self.dt
        prev, cur = self._modes[self._mode], self._modes[mode]
        xp, f1p = self._x, self._f1
        x0, x1, x2 = float(x[0]), float(x[1]), float(x[2])
        dh = self.d_hat
        # eq. 51a: z_k = z_{k-1} + (F+_k - F+_{k-1}) x_k + dt (F+ f_BR + D_hat)_{k-1}, with the
        # drift A x of f_BR integrated by the trapezoidal rule (x_{k-1} and x_k are both measured)
        # and b_u u held over the sample. Taking the F+' x term as (F+_k - F+_{k-1}) x_k makes
        # g_0,k - g_0,k-1 = F+_{k-1} (x_k - x_{k-1} - dt f_BR) - dt D_hat = dt (D - D_hat) exactly.
        q1, q2, p1, p2 = prev.p1, prev.p2, cur.p1, cur.p2
        dfx0 = (p1[0] - q1[0]) * x0 + (p1[1] - q1[1]) * x1 + (p1[2] - q1[2]) * x2
        dfx1 = (p2[0] / f1 - q2[0] / f1p) * x0 + (p2[1] / f1 - q2[1] / f1p) * x1 + (
            p2[2] / f1 - q2[2] / f1p
        ) * x2
        m0, m1, m2 = 0.5 * (xp[0] + x0), 0.5 * (xp[1] + x1), 0.5 * (xp[2] + x2)
        pa1, pa2 = prev.pa1, prev.pa2
        pax0 = pa1[0] * m0 + pa1[1] * m1 + pa1[2] * m2
        pax1 = (pa2[0] * m0 + pa2[1] * m1 + pa2[2] * m2) / f1p
        fp = self._fbr_proj
        z0 = self._z[0] + dfx0 + dt * (pax0 + fp[0] + dh[0])
        z1 = self._z[1] + dfx1 + dt * (pax1 + fp[1] + dh[1])
        # eq. 52: g_0 = F+ x - z
        g0 = (p1[0] * x0 + p1[1] * x1 + p1[2] * x2 - z0, (p2[0] * x0 + p2[1] * x1 + p2[2] * x2) / f1 - z1)
        out = [0.0, 0.0]
        n = self.q + 1
        for ch in (0, 1):
            g = self.g[ch]
            gam = self.gains[ch]
            # integrators g_k = int g_{k-1} (forward Euler: use the previous g_{k-1}); eq. 51b
            acc = 0.0
            for k in range(n - 1, 0, -1):
                gk = g[k] + dt * g[k - 1]
                g[k] = gk
                acc += gam[k] * gk
            g[0] = g0[ch]
            out[ch] = acc + gam[0] * g0[ch]
        self._z = [z0, z1]
        self._x = [x0, x1, x2]
        self._f1 = f1
        self._mode = mode
        self._fbr_proj = None
        self.d_hat = out
        if self._history.maxlen:
            self._history.append(([list(self.g[0]), list(self.g[1])], out))
        return out[0], out[1]

    def _resume(self, x: Sequence[float], f1: float, mode: int) -> tuple[float, float]:
        """End a :meth:`hold`: re-base ``z`` so that ``g_0 = F+ x - z`` keeps its frozen value."""
        m = self._modes[mode]
        p1, p2 = m.p1, m.p2
        x0, x1, x2 = float(x[0]), float(x[1]), float(x[2])
        g0 = (self.g[0][0], self.g[1][0])
        self._z = [
            p1[0] * x0 + p1[1] * x1 + p1[2] * x2 - g0[0],
            (p2[0] * x0 + p2[1] * x1 + p2[2] * x2) / f1 - g0[1],
        ]
        self._x = [x0, x1, x2]
        self._f1 = f1
        self._mode = mode
        self._held = False
        self._fbr_proj = None
        return self.d_hat[0], self.d_hat[1]

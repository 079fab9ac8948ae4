"""Kalman filter with disturbance states for ``D = [T_v, d]`` (a successor of the EH-DOB).

Why a second estimator: the EH-DOB (eq. 51-52) projects the state derivative on
``F+ = pinv(b_d)``, and the two columns of eq. 16's ``b_d`` are nearly parallel (cosine -0.98):
``T_v`` and ``d`` both act on ``T_d'`` and ``twist'``, so its ``T_v`` row leans on the slip
channel, which ``T_v`` does not drive. Its estimate also feeds the measurement through with
the gain ``Gamma_0 F+`` (relative degree 0 from the sensors to ``D_hat``): sensor noise passes at
``(q + 1) w_o`` over the whole band. Here the wheel speed is a fourth measured state, and the
vehicle equation (eq. 3, ``J_v w_v' = T_d - T_v``, ``T_d`` measured) separates ``T_v`` from
``d``: ``w_v`` is driven by ``T_v`` alone.

Model (continuous, per clutch state; ``model`` is the :class:`LinearPowertrain` of eq. 42-43 or
its clutch-1-locked twin)::

    s = [slip, twist, T_d, w_v, T_v, T_v', e_c, e_c', e_ps]    e_c = f1(theta) d  [N m]
    [slip, twist, T_d]' = A x + B_1 (T_ps + e_ps) + B_2 (T_c2,model - e_c) + E T_v + B_c1 T_c1 + w_x
    w_v' = (T_d - T_v) / J_v + w_w
    T_v'' = w_v_jerk                                           (integrated random walk)
    e_c' = w_c_rate      (d_model random_walk, default; e_c' is then an inert state)
    e_c'' = w_c_jerk     (d_model integrated)
    e_ps' = w_ps_rate    (t_ps_error_rate_psd > 0; else e_ps is inert, as e_c')
    y = [slip, twist, T_d, w_v] = H s + v

``e_ps`` is a torque error on the PMSM shaft: the PMSM-side inertia error times ``w_ps'`` (the
virtual bench's ``J_ps`` is 8 % above the nominal; ``w_ps'`` swings 0 -> -40 -> 0 rad/s^2 through
the inertia phase) and the ``T_ps`` flange's zero drift. Without it those land in ``d_hat`` (the
slip equation sees ``e_ps`` and ``e_c`` alike), and the law compensates them through the clutch
actuator, which moves ``T_c2`` and so ``T_d``. The output shaft tells the two apart -- ``T_c2``
acts on both shafts (``-B_2``), ``e_ps`` on the PMSM's only -- so with clutch 1 open they are
separable; with clutch 1 locked the shafts are one and the columns parallel
(:func:`ps_error_separable`): one of the pair is then held (no gain) -- ``d`` in first gear (clutch 2
open: its torque and error are 0; a third design, mode :attr:`DisturbanceKalman.first_gear_mode`),
``e_ps`` in the torque phase. The law compensates it where it acts, through ``T_ps`` (``beta = -1``,
:mod:`brdct_hil.control.composite`), relative to the command (``shift.ps_flange_gap_tau_s``: a
flange zero error is not fed back as torque). README design decision 16.

``T_c2 = f2 - f1 (F_a + d) = T_c2,model - f1 d`` (eq. 15, 18-19) with ``T_c2,model`` from the
measured angle and force, so the filter is linear time-invariant and ``d_hat = e_c_hat / f1``.
``T_v`` is a double integrator: constant and ramp loads are estimated without steady-state error
(the internal model of eq. 50 with ``q = 1``). ``d`` is a random walk by default: constant ``d``
without error, a ramp with a constant lag error (the rate times ~16 ms: ~0.16 N for the inertia
phase's ~10 N/s drift; T_v_hat then carries ~0.4 N m of it, as d and T_v share ``T_d'``). Why not
a double integrator for ``d`` too: its transfer from ``d`` to ``d_hat`` (the DOB's Q) peaks at
1.5 near 20-25 Hz (type 2 always overshoots), and the compensation loop through the clutch
actuator has an uncertain gain -- right after a reversal the sensor-to-ramp friction absorbs up
to 80 % of a force change (Dahl presliding), a lighter bench makes the slip respond more than
modelled: a 20-22 Hz limit cycle with the bench's inertias 13-16 % below the truth's. The random
walk's Q stays at or below 1 at every frequency (``tests/test_estimator.py``); that removes the
peak, it is no small-gain guarantee for the whole loop (the law and the actuator lag are in it too):
the margin against a lighter bench still depends on the density, which is chosen for it
(``config/controller.yaml``, ``tests/test_robustness.py``).

Design (offline, scipy, once per model): zero-order-hold discretisation with Van Loan's method
for the process noise, the steady-state gain from the discrete algebraic Riccati equation,
measurement noise ``R = M diag(s_ps^2, s_c2^2, s_v^2, s_Td^2) M^T`` from the sensors
(``M`` maps ``[w_ps, w_c2, w_v, T_d]`` noise onto ``y``; slip and twist share ``w_c2``, twist and
``w_v`` share ``w_v``). The bandwidth is what the DARE makes of these densities: for the
``T_v`` channel the load's jerk density ``q_v`` against the white model-error density ``m_w`` of
eq. 3 (``J_v`` uncertain) puts a pole pair near ``(q_v / (J_v^2 m_w))^(1/4)``; the wheel
encoder's noise ``s_v^2 dt`` would set ``(q_v / (J_v^2 s_v^2 dt))^(1/6)`` if it were the larger
(with the realistic encoder it is not; ``tests/test_estimator.py``).

Per sample (no scipy: one 10 x 17 product in a fixed order, plain floats or its compiled twin):
``s_k = (I - K H) Phi s_k-1 + (I - K H) Gamma u_k-1 + K y_k``. Error dynamics ``e_k = (I - K H) Phi e_k-1``: its eigenvalues are
:attr:`DisturbanceKalman.error_poles`.

The interface is :class:`brdct_hil.control.disturbance.DisturbanceEstimator`'s, as the EH-DOB's
(:class:`brdct_hil.control.observer.EHDOB`), with ``x`` extended by the wheel speed:
``[slip, twist, T_d, w_v]``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from operator import mul
from typing import Any

import numpy as np

from brdct_hil.control.disturbance import DisturbanceEstimator
from brdct_hil.control import core_kernel as core
from brdct_hil.control import kernel as control_kernel
from brdct_hil.control.kernel import plain_sum
from brdct_hil.errors import ConfigError
from brdct_hil.jit import kernel_for, warm_up
from brdct_hil.model.powertrain import LinearPowertrain
from brdct_hil.params import KalmanParams, ObserverParams

N_STATE = 9
N_MEAS = 4
N_IN = 3  # [T_ps, T_c2,model, T_c1]
I_TV, I_EC, I_EPS = core.I_TV, core.I_EC, core.I_EPS


@dataclass(frozen=True)
class KalmanDesign:
    """One model's discrete filter: ``Phi``, ``Gamma``, ``H``, gain ``K`` and the one-step matrix."""

    phi: np.ndarray
    gamma: np.ndarray
    h: np.ndarray
    gain: np.ndarray
    step: np.ndarray  # [(I - K H) Phi | (I - K H) Gamma | K], n x (n + 7); n = 8 + T_d delay states
    q_d: np.ndarray
    r: np.ndarray

    @property
    def error_matrix(self) -> np.ndarray:
        """``(I - K H) Phi``: the a-posteriori estimation error of one sample."""
        n = self.phi.shape[0]
        return self.step[:, :n]

    @property
    def error_poles(self) -> np.ndarray:
        """Eigenvalues of the error dynamics (discrete, inside the unit circle)."""
        return np.linalg.eigvals(self.error_matrix)


#: With ``d_model: random_walk`` the state ``e_c'`` is inert: no noise, no coupling, this decay
#: (it starts at 0 and stays 0), so that both models share one state layout.
INERT_RATE_DECAY_PER_S = 100.0


def continuous_model(model: LinearPowertrain, d_model: str = "random_walk", ps_error: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(A_s, B_s, H)`` of the augmented model in the module doc (``d_model``: how ``e_c = f1 d``
    moves, ``"random_walk"`` ``e_c' = w`` or ``"integrated"`` ``e_c'' = w``)."""
    a = np.zeros((N_STATE, N_STATE))
    a[:3, :3] = model.a
    a[:3, I_TV] = model.e
    a[:3, I_EC] = -model.b[:, 1]
    j_v = model.params.j_v_kg_m2
    a[3, 2], a[3, I_TV] = 1.0 / j_v, -1.0 / j_v
    a[I_TV, I_TV + 1] = 1.0
    if d_model == "integrated":
        a[I_EC, I_EC + 1] = 1.0
    else:
        a[I_EC + 1, I_EC + 1] = -INERT_RATE_DECAY_PER_S
    if ps_error:
        a[:3, I_EPS] = model.b[:, 0]  # a torque on the PMSM shaft acts as T_ps does
    else:
        a[I_EPS, I_EPS] = -INERT_RATE_DECAY_PER_S
    b = np.zeros((N_STATE, N_IN))
    b[:3, 0], b[:3, 1], b[:3, 2] = model.b[:, 0], model.b[:, 1], model.b_c1
    h = np.hstack([np.eye(N_MEAS), np.zeros((N_MEAS, N_STATE - N_MEAS))])
    return a, b, h


def measurement_noise(p: KalmanParams, ratio2: float) -> np.ndarray:
    """``R`` of ``y = [slip, twist, T_d, w_v]`` from the sensors ``[w_ps, w_c2, w_v, T_d]``."""
    m = np.array([[1.0, -1.0, 0.0, 0.0], [0.0, 1.0 / ratio2, -1.0, 0.0], [0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 1.0, 0.0]])
    s = np.diag([p.speed_noise_rad_s[0] ** 2, p.speed_noise_rad_s[1] ** 2, p.speed_noise_rad_s[2] ** 2, p.t_d_noise_nm**2])
    return m @ s @ m.T


def _delay_drive_torque(
    phi: np.ndarray, gamma: np.ndarray, q_d: np.ndarray, h: np.ndarray, lag: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Append ``lag`` discrete delay states ``T_d,k-1 .. T_d,k-lag``; the flange measures the last."""
    if lag == 0:
        return phi, gamma, q_d, h
    n0 = phi.shape[0]
    n = n0 + lag
    phi2 = np.zeros((n, n))
    phi2[:n0, :n0] = phi
    phi2[n0, 2] = 1.0
    for i in range(1, lag):
        phi2[n0 + i, n0 + i - 1] = 1.0
    gamma2 = np.vstack([gamma, np.zeros((lag, gamma.shape[1]))])
    q2 = np.zeros((n, n))
    q2[:n0, :n0] = q_d
    h2 = np.hstack([h, np.zeros((h.shape[0], lag))])
    h2[2, 2], h2[2, n - 1] = 0.0, 1.0
    return phi2, gamma2, q2, h2


def design(model: LinearPowertrain, p: KalmanParams, dt: float, *, hold_d: bool = False) -> KalmanDesign:
    """:func:`_design`; a design that fails numerically (a Riccati equation without a stabilising
    solution, non-finite matrices from extreme densities) is a ConfigError naming the keys."""
    try:
        with np.errstate(over="raise", invalid="raise", divide="raise"):
            return _design(model, p, dt, hold_d=hold_d)
    except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
        raise ConfigError(f"controller config: the Kalman filter design fails numerically ({exc}); "
                          "check observer.kalman.* and powertrain.*") from None


def ps_error_separable(model: LinearPowertrain, tol: float = 1e-9) -> bool:
    """Whether a torque error on the PMSM shaft (``e_ps``, acting as ``T_ps`` does: ``B_1``) can be told
    from the clutch-2 torque error (``-B_2``): not while clutch 1 is locked, where both act on the one
    merged shaft (:meth:`LinearPowertrain.clutch1_locked`: the two columns are parallel)."""
    b1, b2 = model.b[:, 0], model.b[:, 1]
    cos = abs(float(b1 @ b2)) / (float(np.linalg.norm(b1)) * float(np.linalg.norm(b2)))
    return cos < 1.0 - tol


def _design(model: LinearPowertrain, p: KalmanParams, dt: float, *, hold_d: bool = False) -> KalmanDesign:
    """Discretise (ZOH, Van Loan) and solve the DARE for the steady-state gain (offline, scipy).

    With ``t_ps_error_rate_psd > 0`` on a model where ``e_ps`` cannot be told from ``d``
    (:func:`ps_error_separable`), one of the two is held: the DARE is solved without it (one random
    walk of the pair would be unobservable, no stabilising solution), it gets no gain and acts on the
    other states as a known input; its error pole is 1 (it neither grows nor decays). Held is
    ``e_ps`` (the torque phase: clutch 2 engages, its error moves), or ``d`` with ``hold_d`` (first
    gear: clutch 2 is open, its torque and error are 0, and what the merged shaft shows is e_ps)."""
    import scipy.linalg as la

    use_eps = p.t_ps_error_rate_psd > 0.0
    if hold_d and (not use_eps or ps_error_separable(model)):
        raise ValueError("hold_d is for a model where e_ps is estimated and not separable from d")
    held_eps = use_eps and not ps_error_separable(model) and not hold_d
    a, b, h = continuous_model(model, p.d_model, use_eps)
    n = N_STATE
    d_noise = [p.t_c2_rate_psd, 0.0] if p.d_model == "random_walk" else [0.0, p.t_c2_jerk_psd]
    if hold_d:
        d_noise = [0.0, 0.0]
    qc = np.diag([*p.model_psd, 0.0, p.t_v_jerk_psd, *d_noise, 0.0 if held_eps else p.t_ps_error_rate_psd])
    # Van Loan: expm([[-A, Qc], [0, A^T]] dt) -> Phi and Q_d
    vl = la.expm(np.block([[-a, qc], [np.zeros((n, n)), a.T]]) * dt)
    phi = vl[n:, n:].T
    q_d = phi @ vl[:n, n:]
    q_d = 0.5 * (q_d + q_d.T)
    zoh = la.expm(np.block([[a, b], [np.zeros((N_IN, n + N_IN))]]) * dt)
    gamma = zoh[:n, n:]
    phi, gamma, q_d, h = _delay_drive_torque(phi, gamma, q_d, h, p.t_d_latency_samples)
    n = phi.shape[0]
    r = measurement_noise(p, model.params.ratio2)
    held = {I_EPS} if held_eps else {I_EC, I_EC + 1} if hold_d else set()
    keep = [i for i in range(n) if i not in held]
    ix = np.ix_(keep, keep)
    prior_k = la.solve_discrete_are(phi[ix].T, h[:, keep].T, q_d[ix], r)
    gain = np.zeros((n, h.shape[0]))
    gain[keep] = prior_k @ h[:, keep].T @ np.linalg.inv(h[:, keep] @ prior_k @ h[:, keep].T + r)
    ikh = np.eye(n) - gain @ h
    step = np.hstack([ikh @ phi, ikh @ gamma, gain])
    return KalmanDesign(phi=phi, gamma=gamma, h=h, gain=gain, step=step, q_d=q_d, r=r)


_DESIGNS: dict[tuple[object, ...], KalmanDesign] = {}


def cached_design(model: LinearPowertrain, p: KalmanParams, dt: float, *, hold_d: bool = False) -> KalmanDesign:
    """:func:`design`, computed once per model, parameters and sample time (a fresh controller
    after a safety reset must not stall the service's cycle for the DARE)."""
    key = (model.a.tobytes(), model.b.tobytes(), model.e.tobytes(), model.b_c1.tobytes(), repr(p), dt, hold_d)
    found = _DESIGNS.get(key)
    if found is None:
        found = _DESIGNS[key] = design(model, p, dt, hold_d=hold_d)
    return found


class DisturbanceKalman(DisturbanceEstimator):
    """Steady-state Kalman filter for ``[T_v, d]`` with one design per clutch state (``models``)."""

    def __init__(
        self,
        model: LinearPowertrain | Sequence[LinearPowertrain],
        ramp: object,
        params: ObserverParams,
        dt: float,
        history_samples: int = 0,
        *,
        compiled: bool | None = None,
    ) -> None:
        """``compiled``: the one-step product compiled by numba (:mod:`brdct_hil.control.kernel`;
        ``None``: when installed, ``True`` requires it); the estimates are the same bit for bit."""
        models = [model] if isinstance(model, LinearPowertrain) else list(model)
        if params.kalman is None:
            raise ValueError("observer.kalman parameters are required")
        self.model = models[0]
        self.dt = dt
        self.designs = [cached_design(m, params.kalman, dt) for m in models]
        # the mode of first gear: with e_ps, a third design (clutch 1 locked, clutch 2 open: e_ps is
        # estimated and d held at 0), else the locked model's (mode 1)
        self._first_gear_mode = 1
        kp = params.kalman
        self._eps = kp.t_ps_error_rate_psd > 0.0
        if self._eps and len(models) > 1 and not ps_error_separable(models[1]):
            self.designs.append(cached_design(models[1], kp, dt, hold_d=True))
            self._first_gear_mode = 2
        # rows of the one-step matrix as tuples: the product in plain floats, in a fixed order, is
        # bit-reproducible (a BLAS product may sum in an order that depends on memory alignment,
        # and the replay re-runs the controller bit for bit)
        self._steps = [tuple(tuple(float(v) for v in row) for row in d.step) for d in self.designs]
        self.n = n = self.designs[0].phi.shape[0]
        self.history_samples = history_samples
        self._j_v = self.model.params.j_v_kg_m2
        kernel = kernel_for("estimator", control_kernel.compiled, compiled)
        self._matvec = kernel["matvec"] if kernel is not None else None
        # the whole state in one flat sequence (brdct_hil.control.core_kernel: its kalman_* functions
        # are these methods' bodies, and the controller's compiled sample runs them on this state)
        size = core.kalman_length(n, history_samples)
        self._e: Any = [0.0] * size
        if self._matvec is not None:
            self._step_arrays = [np.array(rows, dtype=np.float64) for rows in self._steps]
            self._sa = np.zeros(n)
            # compile (or load the cache) now, not in a cycle; a failure runs the plain-float product
            if not warm_up("estimator", self._matvec, self._step_arrays[0], np.zeros(n + N_IN + N_MEAS), self._sa.copy(),
                           required=bool(compiled)):  # fmt: skip
                self._matvec = None
            else:
                self._e = np.zeros(size)
        self._e[n + 7 + core.K_F1] = 1.0

    def bind(self, buffer: Any) -> None:
        """Keep the state in ``buffer`` (a float64 array of :func:`core_kernel.kalman_length`: a view into
        the controller's state, which its compiled sample updates in place); the state is copied there."""
        buffer[:] = self._e
        self._e = buffer

    @property
    def _b(self) -> int:
        return self.n + 7

    @property
    def started(self) -> bool:
        return bool(self._e[self._b + core.K_STARTED] != 0.0)

    @property
    def held(self) -> bool:
        return bool(self._e[self._b + core.K_HELD] != 0.0)

    @property
    def mode(self) -> int:
        return int(self._e[self._b + core.K_MODE])

    @property
    def d_hat(self) -> list[float]:  # type: ignore[override]
        """``[T_v_hat N m, d_hat N]``: ``T_v`` and ``e_c / f1`` of the state."""
        b = self._b
        return [float(self._e[b + core.K_DH0]), float(self._e[b + core.K_DH1])]

    @property
    def e_ps_hat(self) -> float:
        """The torque error on the PMSM shaft ``e_ps`` [N m] (0 without that state)."""
        return float(self._e[self._b + core.K_DH2])

    @property
    def estimates_ps_error(self) -> bool:
        """The filter has its ``e_ps`` state (``t_ps_error_rate_psd > 0``; 0 is the former filter)."""
        return self._eps

    @property
    def first_gear_mode(self) -> int:
        """2 with ``e_ps`` where the locked model cannot tell it from ``d`` (the design with ``d`` held), else 1."""
        return self._first_gear_mode

    @property
    def state(self) -> list[float]:
        """The filter's state ``s`` (module doc; the ``T_d`` delay states last)."""
        return [float(v) for v in self._e[: self.n]]

    @property
    def error_poles(self) -> np.ndarray:
        return self.designs[0].error_poles

    def reset(self, x: Sequence[float], f1: float, estimate: Sequence[float] = (0.0, 0.0), mode: int = 0) -> None:
        """Start at the measurement ``x = [slip, twist, T_d, w_v]`` with ``D_hat = estimate``, rates 0."""
        core.kalman_reset(self._e, self.n, float(x[0]), float(x[1]), float(x[2]), float(x[3]), f1,
                          float(estimate[0]), float(estimate[1]), float(mode))  # fmt: skip

    def reset_channel(self, channel: int, estimate: float = 0.0) -> None:
        """Restart one disturbance (``0``: T_v, ``1``: d) at ``estimate`` with zero rate."""
        core.kalman_reset_channel(self._e, self.n, channel, float(estimate))

    def hold(self, rollback_samples: int = 0) -> None:
        """Freeze ``D_hat`` (no model fits); optionally restore the estimate of ``rollback_samples`` ago."""
        core.kalman_hold(self._e, self.n, self.history_samples, rollback_samples)

    def coast(self, x: Sequence[float]) -> None:
        """While held: carry the wheel-speed state by the vehicle equation (eq. 3, ``J_v w_v' = T_d - T_v``,
        ``T_d`` measured), which holds whatever the clutches do."""
        core.kalman_coast(self._e, self.n, self.dt, self._j_v, float(x[2]))

    def set_inputs(self, t_ps_nm: float, t_c2_model_nm: float, t_c1_nm: float) -> None:
        """The inputs acting over the coming sample (zero-order hold)."""
        core.kalman_set_inputs(self._e, self.n, t_ps_nm, t_c2_model_nm, t_c1_nm)

    def update(self, x: Sequence[float], f1: float, mode: int = 0) -> tuple[float, float]:
        """Advance one sample to ``x = [slip, twist, T_d, w_v]``; returns ``(T_v_hat, d_hat)``.

        Resuming from a hold, the physical states come from the measurement and the wheel speed
        as coasted (filtered before the hold, then eq. 3): one raw encoder sample instead puts its
        noise into ``w_v``, and ``J_v w_v'`` turns it into ``T_v`` -- +-80 N m for ~0.15 s at every
        IP start with the realistic wheel encoder (slip RMS 0.07-0.135 over shift points 296-302 rpm,
        T_v error 3.8-8.2 N m; with the coasted state 0.067-0.089, 3.0-3.2 N m).
        """
        e, n = self._e, self.n
        if core.kalman_begin_update(e, n, float(x[0]), float(x[1]), float(x[2]), float(x[3]), f1, float(mode)):
            old = int(e[n + 7 + core.K_MODE])  # the elapsed sample's model
            if self._matvec is None:
                new: Any = [plain_sum(map(mul, row, e)) for row in self._steps[old]]
            else:  # the same product compiled (brdct_hil.control.kernel)
                self._matvec(self._step_arrays[old], e, self._sa)
                new = self._sa
            core.kalman_end_update(e, n, self.history_samples, new, f1, float(mode))
        b = n + 7
        return float(e[b + core.K_DH0]), float(e[b + core.K_DH1])

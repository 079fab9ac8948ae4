"""Feedback law ``alpha`` for the project plant: Glover-McFarlane loop shaping (paper eq. 44-46).

Plant: the linear powertrain of eq. 42-43 from ``u = [T_ps, T_c2]`` to ``y = [slip, T_d]``.
Shaping: ``Gs = W2 G W1`` with ``W2 = diag(output_scale)`` (slip in rad/s and T_d in N m are
of very different size) and ``W1 = diag(input_scale) diag(k_i (s + z_i)/s)`` (integral
action). ``K_inf`` from :func:`~brdct_hil.control.loopshaping.ncfsyn`; the final controller
``K = W1 K_inf W2`` maps ``e = y_ref - y`` to ``u`` in N m and is discretised (Tustin) at the
controller sample time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from brdct_hil.control.loopshaping import (
    DiscreteController,
    LoopShapingDesign,
    StateSpace,
    discretize,
    feedback_closed_loop,
    integral_weight,
    is_stable,
    modal_form,
    loopshape,
    series,
)
from brdct_hil.model.powertrain import LinearPowertrain
from brdct_hil.errors import ConfigError
from brdct_hil.params import ControllerConfig


@dataclass(frozen=True)
class FeedbackDesign:
    """Continuous design, its discrete runtime form and the discrete closed-loop check."""

    design: LoopShapingDesign
    plant_d: StateSpace  # ZOH plant at the sample time
    controller_d: StateSpace  # Tustin controller at the sample time
    closed_loop_poles_d: np.ndarray
    stable_d: bool

    @property
    def gamma_min(self) -> float:
        return self.design.gamma_min

    @property
    def gamma(self) -> float:
        return self.design.gamma

    @property
    def epsilon(self) -> float:
        return self.design.epsilon

    def runtime(self) -> DiscreteController:
        return DiscreteController(self.controller_d)


def powertrain_plant(model: LinearPowertrain) -> StateSpace:
    """``G(s)``: ``[T_ps, T_c2] -> [slip, T_d]`` (eq. 42-43).

    Parameters
    ----------
    model : LinearPowertrain
        Nominal powertrain (``a``, ``b``, ``c`` of eq. 42-43).

    Returns
    -------
    StateSpace
        Continuous, 3 states, 2 inputs (N m), 2 outputs (rad/s, N m), no feedthrough.
    """
    return StateSpace(model.a, model.b, model.c, np.zeros((2, 2)))


#: The config keys the feedback design depends on (named when the synthesis fails numerically).
DESIGN_KEYS = ("powertrain.*", "loopshaping.w1_gain", "loopshaping.w1_zero_rad_s", "loopshaping.output_scale",
               "loopshaping.input_scale", "loopshaping.gamma_factor", "sample_time_s")


_DESIGNS: dict[str, FeedbackDesign] = {}


def cached_design_feedback(cfg: ControllerConfig) -> FeedbackDesign:
    """:func:`design_feedback` synthesised once per controller configuration in a process.

    The loop-shaping synthesis costs about as much as a whole offline shift; the design is a
    pure function of the configuration (keyed by its full ``repr``), so the runs of a campaign
    that differ only in the plant share it. Its runtime state comes from ``runtime()`` per use.
    """
    key = repr(cfg)
    design = _DESIGNS.get(key)
    if design is None:
        if len(_DESIGNS) >= 64:
            _DESIGNS.clear()
        design = _DESIGNS[key] = design_feedback(cfg)
    return design


def design_feedback(cfg: ControllerConfig) -> FeedbackDesign:
    """Synthesise and discretise ``alpha``'s feedback part for ``cfg``.

    ``W1 = diag(k_i (s + z_i)/s) diag(input_scale)``, ``W2 = diag(output_scale)``,
    ``K = W1 K_inf W2`` by :func:`~brdct_hil.control.loopshaping.loopshape`; the runtime
    controller is ``K`` by Tustin at ``cfg.sample_time_s`` in modal form, checked against
    the ZOH plant in a discrete closed loop.

    Parameters
    ----------
    cfg : ControllerConfig
        ``powertrain`` (the nominal model of eq. 42-43), ``loopshaping`` (``w1_gain``,
        ``w1_zero_rad_s``, ``input_scale``, ``output_scale``, ``gamma_factor``) and
        ``sample_time_s``.

    Returns
    -------
    FeedbackDesign
        Continuous design (``gamma_min``, ``gamma``, ``epsilon``), discrete plant and
        controller, discrete closed-loop poles and their stability.

    Raises
    ------
    ConfigError
        The synthesis failed numerically (a Riccati equation without a stabilising solution, a
        shaped plant it cannot stabilise, a singular or non-finite matrix): the message names
        the keys the design depends on.

    References
    ----------
    BR-DCT paper, eq. 42-46 (plant, shaping, ``gamma`` and ``epsilon``).
    """
    try:
        with np.errstate(over="raise", invalid="raise", divide="raise"):
            return _design_feedback(cfg)
    except (ArithmeticError, ValueError, np.linalg.LinAlgError) as exc:
        raise ConfigError(f"controller config: the loop-shaping design fails numerically ({exc}); "
                          f"check {', '.join(DESIGN_KEYS)}") from None


def _design_feedback(cfg: ControllerConfig) -> FeedbackDesign:
    ls = cfg.loopshaping
    model = LinearPowertrain.from_params(cfg.powertrain)
    plant = powertrain_plant(model)
    w1 = series(integral_weight(2, ls.w1_gain, ls.w1_zero_rad_s), StateSpace.static(np.diag(ls.input_scale)))
    design = loopshape(plant, w1, ls.gamma_factor, w2=np.diag(ls.output_scale))
    dt = cfg.sample_time_s
    k_d = modal_form(discretize(design.controller, dt, "tustin"))
    g_d = discretize(plant, dt, "zoh")
    cl = feedback_closed_loop(g_d, k_d)
    poles = cl.poles()
    return FeedbackDesign(design, g_d, k_d, poles, bool(is_stable(cl)))


def operating_f1(cfg: ControllerConfig) -> float:
    """``f1`` (eq. 18) at the inertia-phase operating point: clutch 2 carrying the source torque."""
    from brdct_hil.model.ballramp import BallRamp

    ramp = BallRamp(cfg.ballramp)
    torque = max(abs(cfg.shift.t_ps_nm), 1.0)
    theta = ramp.angle_for_normal_force(torque / (ramp.n * cfg.mu_nominal * ramp.r_c))
    return ramp.f1(theta)


def observer_filter(order_q: int, pole_rad_s: float, w: np.ndarray) -> np.ndarray:
    """Ideal EH-DOB filter ``Q(jw) = D_hat/D = (gamma_0 s^q + ... + gamma_q)/(s + w_o)^(q+1)`` (eq. 54-55)."""
    from brdct_hil.control.observer import binomial_gains

    s = 1j * np.asarray(w, dtype=float)
    gam = binomial_gains(order_q, pole_rad_s)
    num = sum(g * s ** (order_q - k) for k, g in enumerate(gam))
    return num / (s + pole_rad_s) ** (order_q + 1)


def disturbance_sensitivity(cfg: ControllerConfig, law: str, w: np.ndarray) -> np.ndarray:
    """``|e_i / D_j|(jw)`` of the linearised composite loop (paper Fig. 12).

    ``e = -y`` (zero references), ``D = [T_v, d]``. With ``y = G u + G_d D``, ``u = -K y + beta_T Q D``
    (``beta_T`` is eq. 32 or 24 in torque coordinates, ``Q`` the ideal observer filter):
    ``e = -(I + G K)^-1 (G beta_T Q + G_d) D``.

    Parameters
    ----------
    cfg : ControllerConfig
        Controller configuration (powertrain, loop shaping, observer poles and order).
    law : {"proposed", "matched", "conventional", "none"}
        Compensation gain (:class:`~brdct_hil.control.composite.CompensationGain`).
    w : ndarray
        Frequencies in rad/s.

    Returns
    -------
    ndarray
        Shape ``(2, 2, len(w))``: rows ``[slip, T_d]``, columns ``[T_v, d]``; rad/s and N m
        per N m (``T_v``) or per N (``d``).

    Raises
    ------
    ValueError
        An unknown ``law``, or a design :func:`design_feedback` cannot make.

    References
    ----------
    BR-DCT paper, eq. 24, 32 (``beta``), 42-46 (``G``, ``K``), 54-55 (``Q``), Fig. 12.
    """
    from brdct_hil.control.composite import CompensationGain

    model = LinearPowertrain.from_params(cfg.powertrain)
    f1 = operating_f1(cfg)
    beta = np.array(CompensationGain(model, law)(f1))
    beta_t = np.vstack([beta[0], -f1 * beta[1]])  # T_c2 = f2 - f1 F_a: force row -> torque row
    g_dist = model.b_d(f1)
    design = cached_design_feedback(cfg).design
    g = design.plant.freqresp(w)  # (2, 2, n)
    k = design.controller.freqresp(w)
    qs = [observer_filter(cfg.observer.order_q, p, w) for p in cfg.observer.poles_rad_s]
    out = np.empty((2, 2, len(w)))
    eye = np.eye(3)
    for i, wi in enumerate(np.asarray(w, dtype=float)):
        gd = model.c @ np.linalg.solve(1j * wi * eye - model.a, g_dist)
        q = np.diag([qs[0][i], qs[1][i]])
        gi, ki = g[:, :, i], k[:, :, i]
        t = -np.linalg.solve(np.eye(2) + gi @ ki, gi @ beta_t @ q + gd)
        out[:, :, i] = np.abs(t)
    return out


def max_disturbance_sensitivity_db(cfg: ControllerConfig, law: str, w: np.ndarray | None = None) -> float:
    """Largest ``|e_i / D_j|`` of :func:`disturbance_sensitivity` over frequency, in dB."""
    w = np.logspace(-2, 3, 400) if w is None else w
    mag = disturbance_sensitivity(cfg, law, w)
    return float(20.0 * np.log10(np.max(mag)))

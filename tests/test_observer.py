"""EH-DOB (eq. 48-55): error dynamics, polynomial disturbances, F+ and its derivative."""

import math

import numpy as np
import pytest
from scipy.linalg import expm

from brdct_hil.model.ballramp import BallRamp
from brdct_hil.model.powertrain import LinearPowertrain
from brdct_hil.control.observer import EHDOB, binomial_gains, discrete_gains, error_dynamics
from brdct_hil.params import ObserverParams

DT = 1e-3


def test_binomial_gains_eq55():
    assert binomial_gains(3, 50.0) == [4 * 50.0, 6 * 50.0**2, 4 * 50.0**3, 50.0**4]
    assert binomial_gains(1, 10.0) == [20.0, 100.0]


@pytest.mark.parametrize("q,w", [(3, 50.0), (3, 20.0), (2, 80.0), (1, 30.0), (5, 40.0)])
def test_discrete_error_poles_are_the_sampled_eq55_poles(q, w):
    gains = discrete_gains(q, w, DT)
    ev = np.linalg.eigvals(error_dynamics(q, gains, DT))
    np.testing.assert_allclose(ev, math.exp(-w * DT), atol=2e-3)  # a (q+1)-fold pole: roots spread ~eps^(1/(q+1))
    poly = np.poly(error_dynamics(q, gains, DT))
    np.testing.assert_allclose(poly, np.poly(np.full(q + 1, math.exp(-w * DT))), atol=1e-12)
    # the continuous equivalents are the configured -w
    assert np.all(np.abs(np.log(ev.astype(complex)) / DT + w) < 2.0)
    # and for small dt the discrete gains tend to the continuous binomial ones
    cont = binomial_gains(q, w)
    fine = discrete_gains(q, w, 1e-5)
    np.testing.assert_allclose(fine, cont, rtol=5e-3)


def _models():
    from brdct_hil.params import load_controller

    cfg = load_controller()
    return cfg, [LinearPowertrain.from_params(cfg.powertrain), LinearPowertrain.clutch1_locked(cfg.powertrain)]


def _simulate(model_idx, dist, steps=2000, q=3, poles=(50.0, 50.0), exact_plant=False, theta_amp=0.004):
    """Observer on measurements of the nominal model.

    ``exact_plant=False``: the measurements follow the observer's own discrete model (trapezoidal
    drift, inputs and disturbance held over the sample), so eq. 54 must hold to rounding even with
    a time-varying F_BR. ``exact_plant=True``: the continuous model is integrated exactly (matrix
    exponential, constant angle), which the observer only approximates.
    """
    cfg, models = _models()
    model = models[model_idx]
    ramp = BallRamp(cfg.ballramp)
    obs = EHDOB(models, ramp, ObserverParams(order_q=q, poles_rad_s=list(poles)), DT)
    amp = 0.0 if exact_plant else theta_amp

    def theta(t):
        return 0.04 + amp * math.sin(3 * t)

    a = model.a
    lhs = np.eye(3) - 0.5 * DT * a
    rhs_m = np.eye(3) + 0.5 * DT * a
    aug_exp = None
    x = np.array([10.0, 0.0, 200.0])
    obs.reset(x, ramp.f1(theta(0.0)), mode=model_idx)
    errs = []
    for k in range(steps):
        t = k * DT
        th = theta(t)
        f1, f2 = ramp.f1(th), ramp.f2(th)
        tps, force = 17.0 + 2.0 * math.sin(2 * t), 60.0 + 10.0 * math.sin(5 * t)
        d_k = np.asarray(dist(t), dtype=float)
        obs.set_inputs(tps, f2 - f1 * force, 0.0)
        drive = model.b @ [tps, f2 - f1 * force] + model.b_d(f1) @ d_k
        if exact_plant:
            if aug_exp is None:
                aug = np.zeros((4, 4))
                aug[:3, :3] = a
                aug[3, 3] = 0.0
                aug_exp = aug
            aug_exp[:3, 3] = drive
            x = (expm(aug_exp * DT) @ np.append(x, 1.0))[:3]
        else:
            x = np.linalg.solve(lhs, rhs_m @ x + DT * drive)
        est = obs.update(x, ramp.f1(theta(t + DT)), model_idx)
        # the internal model extrapolates: after x_k the estimate is the disturbance of sample k
        errs.append(np.array(est) - np.asarray(dist(t + DT), dtype=float))
    return np.array(errs)


@pytest.mark.parametrize("mode", [0, 1])
@pytest.mark.parametrize("degree", [0, 1, 2, 3])
def test_polynomial_disturbance_of_degree_le_q_is_estimated_exactly(mode, degree):
    """Eq. 54: d^(q+1) = 0 -> e_d -> 0, for sampled polynomials of degree <= q = 3, with the
    actuator angle (hence F_BR and F+) moving all the time."""
    coeffs_tv = [120.0, 40.0, -15.0, 6.0][: degree + 1]
    coeffs_d = [-10.0, 8.0, -3.0, 1.5][: degree + 1]

    def dist(t):
        return [sum(c * t**i for i, c in enumerate(coeffs_tv)), sum(c * t**i for i, c in enumerate(coeffs_d))]

    e = _simulate(mode, dist)
    assert np.abs(e[:20]).max() > 1.0  # there was an initial error to remove
    assert np.abs(e[-100:]).max() < 1e-6  # and it is gone (rounding level relative to ~100)


def test_degree_q_plus_1_leaves_the_predicted_error():
    """The counter-case: for d = c t^4 (outside q = 3), eq. 54 in steady state gives
    ``Gamma_q e = d^(4) = 24 c``: a constant error 24 c / Gamma_q, which we must see exactly."""
    e = _simulate(0, lambda t: [100.0 + 20.0 * t**4, 2.0 * t**4], steps=3000)
    gq = discrete_gains(3, 50.0, DT)[-1]
    np.testing.assert_allclose(np.abs(e[-1]), [24 * 20.0 / gq, 24 * 2.0 / gq], rtol=2e-3)


def test_exact_continuous_plant_is_tracked_closely():
    """Against the exact continuous plant the discretisation leaves a small residual only."""
    e = _simulate(0, lambda t: [150.0 + 30.0 * t, -12.0 + 5.0 * t], steps=1500, exact_plant=True)
    assert np.abs(e[-300:, 0]).max() < 0.5  # N m of T_v, out of 150-200
    assert np.abs(e[-300:, 1]).max() < 0.05  # N of d


def test_pinv_closed_form_matches_numpy(ctrl_cfg):
    model = LinearPowertrain.from_params(ctrl_cfg.powertrain)
    obs = EHDOB(model, BallRamp(ctrl_cfg.ballramp), ctrl_cfg.observer, DT)
    for f1 in (0.3, 0.43, 0.6):
        np.testing.assert_allclose(obs.pinv(f1), np.linalg.pinv(model.b_d(f1)), rtol=1e-10, atol=1e-12)


def test_hold_and_mode_switch_are_bumpless(ctrl_cfg):
    models = [LinearPowertrain.from_params(ctrl_cfg.powertrain), LinearPowertrain.clutch1_locked(ctrl_cfg.powertrain)]
    ramp = BallRamp(ctrl_cfg.ballramp)
    obs = EHDOB(models, ramp, ctrl_cfg.observer, DT)
    x = [5.0, 0.01, 150.0]
    obs.reset(x, 0.43, estimate=(130.0, 12.0), mode=1)
    assert obs.d_hat == [130.0, 12.0]
    obs.hold()
    # resume under the other model, far from the old state: the estimate continues unchanged
    est = obs.update([9.0, -0.02, 90.0], 0.45, mode=0)
    assert est == pytest.approx((130.0, 12.0))
    obs.reset_channel(1, 0.0)
    assert obs.d_hat[1] == 0.0 and obs.d_hat[0] == pytest.approx(130.0)


def test_update_requires_inputs(ctrl_cfg):
    obs = EHDOB(LinearPowertrain.from_params(ctrl_cfg.powertrain), BallRamp(ctrl_cfg.ballramp), ctrl_cfg.observer, DT)
    with pytest.raises(RuntimeError):
        obs.update([0, 0, 0], 0.4)
    obs.reset([0, 0, 0], 0.4)
    with pytest.raises(RuntimeError):
        obs.update([0, 0, 0], 0.4)

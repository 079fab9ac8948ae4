"""Kalman filter with disturbance states (brdct_hil/control/estimator.py): error poles, the
bandwidth's dependence on the sensor noise, zero steady-state error on constant and ramp
disturbances, and the EH-DOB of the paper still selectable."""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import pytest
import yaml

from brdct_hil.control.controller import ShiftController
from brdct_hil.control.estimator import I_EC, I_EPS, N_STATE, DisturbanceKalman, continuous_model, design, ps_error_separable
from brdct_hil.errors import ConfigError
from brdct_hil.model.ballramp import BallRamp
from brdct_hil.model.powertrain import LinearPowertrain
from brdct_hil.control.observer import EHDOB
from brdct_hil.params import CONFIG_DIR, ControllerConfig, from_mapping

DT = 1e-3


@pytest.fixture(scope="module")
def models(ctrl_cfg):
    return LinearPowertrain.from_params(ctrl_cfg.powertrain), LinearPowertrain.clutch1_locked(ctrl_cfg.powertrain)


@pytest.fixture(scope="module")
def kp(ctrl_cfg):
    return ctrl_cfg.observer.kalman


@pytest.mark.parametrize("which", [0, 1])
def test_error_poles_are_stable_and_are_the_filters_error_dynamics(models, kp, which):
    """The eigenvalues of (I - K H) Phi are inside the unit circle, and the filter's estimation
    error on noise-free data from its own model evolves exactly as e_k = ((I - K H) Phi)^k e_0."""
    d = design(models[which], kp, DT)
    poles = np.sort(np.abs(d.error_poles))
    if which == 1:  # clutch 1 locked: e_ps is held (not separable from d there), its pole is 1
        assert poles[-1] == pytest.approx(1.0, abs=1e-12) and not d.gain[I_EPS].any()
        poles = poles[:-1]
    assert poles[-1] < 1.0
    n = d.phi.shape[0]
    rng = np.random.default_rng(4)
    s_true = rng.normal(size=n) * [1, 0.1, 20, 1, 50, 10, 5, 1, 2, 20][:n]
    s_hat = s_true + rng.normal(size=n) * [0.1, 0.01, 1, 0.05, 30, 5, 3, 1, 1, 1][:n]
    e0 = s_hat - s_true
    u = np.array([17.0, 20.0, 0.0])
    for _ in range(25):
        s_true = d.phi @ s_true + d.gamma @ u
        s_hat = d.step @ np.concatenate([s_hat, u, d.h @ s_true])
    e25 = np.linalg.matrix_power(d.error_matrix, 25) @ e0
    np.testing.assert_allclose(s_hat - s_true, e25, rtol=1e-7, atol=1e-9)


def _slow_poles(d, k=3):
    """|s| of the slowest complex error poles: the T_v channel's pair (the real ones are the T_d delay's
    at z = 0, the inert states' and e_ps's random walk, which has one real pole)."""
    z = d.error_poles
    z = z[np.abs(z.imag) > 1e-9]
    return np.sort(np.abs(np.log(z.astype(complex)) / DT))[:k]


def test_load_channel_bandwidth_follows_from_the_noise_densities(models, kp, ctrl_cfg):
    """T_v channel: the load jerk density q_v against the vehicle equation's model-error density
    m_w (eq. 3 with J_v uncertain) sets the slowest pole pair at (q_v / (J_v^2 m_w))^(1/4); with
    the realistic wheel encoder the sensor noise is not the limit (tripling it moves the pole < 5 %)."""
    j_v = ctrl_cfg.powertrain.j_v_kg_m2
    slow = _slow_poles(design(models[0], kp, DT))[0]
    radius = (kp.t_v_jerk_psd / (j_v**2 * kp.model_psd[3])) ** 0.25
    assert slow == pytest.approx(radius, rel=0.1)
    m9 = dataclasses.replace(kp, model_psd=[*kp.model_psd[:3], 9 * kp.model_psd[3]])
    assert _slow_poles(design(models[0], m9, DT))[0] == pytest.approx(radius / 9**0.25, rel=0.1)
    w3 = dataclasses.replace(kp, speed_noise_rad_s=[*kp.speed_noise_rad_s[:2], 3 * kp.speed_noise_rad_s[2]])
    assert _slow_poles(design(models[0], w3, DT))[0] == pytest.approx(slow, rel=0.05)


def _d_channel_pole(d) -> float:  # type: ignore[no-untyped-def]
    """|s| of the complex error-pole pair whose eigenvector has the largest share of e_c = f1 d."""
    w, v = np.linalg.eig(d.error_matrix)
    share = [(abs(v[I_EC, i]) / np.linalg.norm(v[:, i]), i) for i in range(w.size) if abs(w[i].imag) > 1e-9]
    i = max(share)[1]
    return float(abs(np.log(complex(w[i]))) / DT)


def test_actuator_channel_bandwidth_falls_with_the_sensor_noise(models, kp):
    """d channel (its complex pole pair): set by the slip encoders and the torque flange; noisier
    sensors give a slower channel, a larger rate density a faster one."""
    fast = _d_channel_pole(design(models[0], kp, DT))
    assert 200.0 < fast < 1000.0
    for noisy in (
        dataclasses.replace(kp, t_d_noise_nm=3 * kp.t_d_noise_nm),
        dataclasses.replace(kp, speed_noise_rad_s=[3 * kp.speed_noise_rad_s[0], *kp.speed_noise_rad_s[1:]]),
    ):
        assert _d_channel_pole(design(models[0], noisy, DT)) < 0.95 * fast
    assert _d_channel_pole(design(models[0], dataclasses.replace(kp, t_c2_rate_psd=16 * kp.t_c2_rate_psd), DT)) > 1.2 * fast


def _q_gain(d, f_hz: float, n: int = 2000) -> float:  # type: ignore[no-untyped-def]
    """|Q| at ``f_hz``: RMS of the filter's e_c over that of a sinusoidal e_c in its own model,
    noise-free, after the transient (the DOB's transfer from d to d_hat)."""
    x = np.zeros(d.phi.shape[0])
    s = np.zeros_like(x)
    w = 2.0 * np.pi * f_hz * DT
    out, inp = [], []
    for k in range(n):
        x[I_EC], x[I_EC + 1] = math.sin(w * k), 0.0
        x = d.phi @ x
        x[I_EC], x[I_EC + 1] = math.sin(w * (k + 1)), 0.0
        s = d.step @ np.concatenate([s, np.zeros(3), d.h @ x])
        if k >= n // 2:
            out.append(s[I_EC])
            inp.append(x[I_EC])
    return float(np.sqrt(np.mean(np.square(out)) / np.mean(np.square(inp))))


def test_d_channel_never_amplifies_but_the_integrated_model_does(models, kp):
    """The DOB's Q (d -> d_hat) of the random-walk d channel stays <= 1 at every frequency, so the
    compensation loop through an actuator whose gain is uncertain by up to 80 % (Dahl presliding
    right after a reversal) or a lighter bench cannot close a small-gain loop above 1; the integrated
    random walk's Q peaks near 1.5 at 20-25 Hz, where the bench with 16-20 % less inertia
    limit-cycled (scenario inertia_minus_20)."""
    freqs = (1.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 40.0, 60.0, 100.0)
    rw = [_q_gain(design(models[0], kp, DT), f) for f in freqs]
    assert max(rw) <= 1.0 + 2e-3
    # no steady-state error: Q -> 1 (at 1 Hz 0.955: the PMSM-shaft error e_ps takes a part of a slow d
    # that the output shaft has not yet told apart; without e_ps 0.996)
    assert _q_gain(design(models[0], kp, DT), 0.1, n=40_000) == pytest.approx(1.0, abs=0.01)
    assert rw[0] > 0.9
    integ = [_q_gain(design(models[0], dataclasses.replace(kp, d_model="integrated"), DT), f) for f in freqs]
    assert max(integ) > 1.4 and freqs[int(np.argmax(integ))] in (20.0, 25.0)


def _simulate(model, kp, tv, ec, n_steps, sub=10, eps=None, out=None):
    """Continuous plant (eq. 42-43 + eq. 3, RK4 at dt/sub) with T_v(t), e_c(t) = f1 d(t) and a torque
    error on the PMSM shaft eps(t) (acting as T_ps does); the filter runs at dt on its exact
    measurements. Returns the estimation errors (T_v, e_c) per sample (``out``: a list that gets the
    e_ps estimates)."""
    a, b, _ = continuous_model(model)
    a_p = a[:4, :4]

    def f(x, t, u):
        dist = np.array([tv(t), ec(t)])
        e_ps = 0.0 if eps is None else eps(t)
        return a_p @ x + b[:4] @ (u + np.array([e_ps, 0.0, 0.0])) + a[:4, [4, 6]] @ dist

    filt = DisturbanceKalman(model, None, dataclasses.replace(_observer_params(kp)), DT)
    x = np.array([2.0, 0.0, 150.0, 2.0])
    u = np.array([17.0, 15.0, 0.0])
    filt.reset(x, 1.0)
    h = DT / sub
    errs = []
    for k in range(n_steps):
        filt.set_inputs(*u)
        t = k * DT
        for i in range(sub):
            ti = t + i * h
            k1 = f(x, ti, u)
            k2 = f(x + 0.5 * h * k1, ti + 0.5 * h, u)
            k3 = f(x + 0.5 * h * k2, ti + 0.5 * h, u)
            k4 = f(x + h * k3, ti + h, u)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        tv_hat, d_hat = filt.update(x, 1.0)
        errs.append((tv_hat - tv(t + DT), d_hat - ec(t + DT)))
        if out is not None:
            out.append(filt.e_ps_hat)
    return np.array(errs)


def _observer_params(kp):
    from brdct_hil.params import ObserverParams

    return ObserverParams(order_q=3, poles_rad_s=[10.0, 50.0], kind="kalman", kalman=dataclasses.replace(kp, t_d_latency_samples=0))


@pytest.mark.parametrize(
    "name,tv,ec",
    [
        ("constant", lambda t: 120.0, lambda t: 6.0),
        ("ramp", lambda t: 60.0 + 114.0 * t, lambda t: -3.0 + 20.0 * t),
    ],
)
@pytest.mark.parametrize("d_model", ["random_walk", "integrated"])
def test_zero_steady_state_error_on_constant_and_ramp_disturbances(models, kp, name, tv, ec, d_model):
    """T_v (a double integrator): no error on a constant or a ramp load. d: none on a constant; on a
    ramp none with the integrated model, a constant lag with the random walk (type 1): here 20 N m/s
    of e_c = f1 d (46 N/s of d, 4-5x the inertia phase's drift) followed late (0.33 N m without the
    PMSM-shaft error state, 0.64 with it: e_ps takes a part of the ramp), and T_v_hat off by 3.8 N m
    (2.0 without e_ps; d and T_v share T_d')."""
    err = _simulate(models[0], dataclasses.replace(kp, d_model=d_model), tv, ec, 1500)
    late = err[-300:]  # after 1.2 s; the slowest pole is ~20 rad/s
    if name == "ramp" and d_model == "random_walk":  # a constant lag, which T_d' = ... + 47 T_c2 also shows in T_v
        for col, hi in ((0, 4.5), (1, 0.8)):
            assert 0.05 < np.mean(np.abs(late[:, col])) < hi and np.std(late[:, col]) < 1e-5, col
    else:
        assert np.max(np.abs(late[:, 0])) < 1e-3, name  # T_v [N m]
        assert np.max(np.abs(late[:, 1])) < 1e-4, name  # e_c = f1 d [N m]
    assert np.max(np.abs(err[:50, 0])) > 1.0  # it did start from a wrong estimate


def test_a_torque_error_on_the_pmsm_shaft_is_told_from_d(models, kp):
    """A constant torque error on the PMSM shaft (a J_ps error times a steady w_ps', a T_ps flange zero
    drift) with d = 0: the filter puts it into e_ps and leaves d_hat at 0 -- the output shaft tells them
    apart, T_c2 acts on both shafts, e_ps on the PMSM's only. Without that state (density 0) it lands in
    d_hat, which the law would then compensate through the clutch actuator."""
    assert kp.t_ps_error_rate_psd > 0.0
    got: list[float] = []
    err = _simulate(models[0], kp, lambda t: 120.0, lambda t: 0.0, 1500, eps=lambda t: 1.5, out=got)
    late = err[-300:]
    assert np.max(np.abs(np.array(got[-300:]) - 1.5)) < 1e-3
    assert np.max(np.abs(late[:, 1])) < 1e-3 and np.max(np.abs(late[:, 0])) < 1e-2
    off: list[float] = []
    lumped = _simulate(models[0], dataclasses.replace(kp, t_ps_error_rate_psd=0.0), lambda t: 120.0, lambda t: 0.0,
                       1500, eps=lambda t: 1.5, out=off)[-300:]  # fmt: skip
    # d_hat takes about half of it (0.73 N m of e_c = f1 d: the slip equation asks for 1.43, the output shaft
    # for none, and the filter weighs the two)
    assert np.mean(lumped[:, 1]) > 0.5 and max(map(abs, off)) == 0.0


def test_pmsm_shaft_error_is_held_while_clutch_1_is_locked(models, kp):
    """With clutch 1 locked both errors act on the one merged shaft (parallel columns): e_ps is not
    separable there, gets no gain and is carried unchanged (error pole 1, the DARE solved without it);
    with density 0 the state is inert (no coupling, no gain)."""
    assert ps_error_separable(models[0]) and not ps_error_separable(models[1])
    locked = design(models[1], kp, DT)
    assert not locked.gain[I_EPS].any() and locked.phi[I_EPS, I_EPS] == pytest.approx(1.0, abs=1e-12)
    assert np.abs(locked.phi[:3, I_EPS]).max() > 0.0  # it still acts on the shaft (as a known input)
    open_ = design(models[0], kp, DT)
    assert np.abs(open_.gain[I_EPS]).max() > 0.0
    inert = design(models[0], dataclasses.replace(kp, t_ps_error_rate_psd=0.0), DT)
    assert not inert.gain[I_EPS].any() and not inert.phi[:I_EPS, I_EPS].any()
    # first gear (clutch 2 open: its torque and error are 0): the merged shaft's error is e_ps, d is held
    first = design(models[1], kp, DT, hold_d=True)
    assert not first.gain[I_EC].any() and np.abs(first.gain[I_EPS]).max() > 0.0
    poles = np.sort(np.abs(first.error_poles))
    assert poles[-1] == pytest.approx(1.0, abs=1e-12) and poles[-2] < 1.0  # the held e_c
    filt = DisturbanceKalman(list(models), None, _observer_params(kp), DT)
    assert filt.first_gear_mode == 2 and len(filt.designs) == 3
    off = DisturbanceKalman(list(models), None, _observer_params(dataclasses.replace(kp, t_ps_error_rate_psd=0.0)), DT)
    assert off.first_gear_mode == 1 and len(off.designs) == 2  # density 0: the former filter
    with pytest.raises(ConfigError):
        design(models[0], kp, DT, hold_d=True)  # separable: nothing to hold


def test_a_parabolic_load_leaves_a_constant_error(models, kp):
    """The internal model is a double integrator: a constant load acceleration is not followed
    without error (the test above can fail)."""
    err = _simulate(models[0], kp, lambda t: 60.0 + 200.0 * t * t, lambda t: 0.0, 1500)
    assert np.mean(np.abs(err[-300:, 0])) > 0.05


def test_reset_channel_and_hold(models, kp):
    filt = DisturbanceKalman(list(models), None, _observer_params(kp), DT, history_samples=20)
    filt.reset((1.0, 0.0, 150.0, 2.0), 0.5, estimate=(100.0, 4.0))
    assert filt.d_hat == pytest.approx([100.0, 4.0])
    filt.reset_channel(1, 0.0)
    assert filt.d_hat[1] == 0.0 and filt.d_hat[0] == pytest.approx(100.0)
    for _ in range(5):
        filt.set_inputs(17.0, 10.0, 0.0)
        filt.update((1.0, 0.0, 150.0, 2.0), 0.5)
    frozen = list(filt.d_hat)
    filt.hold()
    assert filt.held
    tv, d = filt.update((3.0, 0.1, 140.0, 2.1), 0.5)  # resume: same estimate, states from the measurement
    assert (tv, d) == pytest.approx(frozen)
    with pytest.raises(RuntimeError):
        filt.update((3.0, 0.1, 140.0, 2.1), 0.5)  # no inputs for the elapsed sample


def test_kind_selects_the_estimator(ctrl_cfg):
    assert ctrl_cfg.observer.kind == "kalman"
    assert isinstance(ShiftController(ctrl_cfg).observer, DisturbanceKalman)
    paper = dataclasses.replace(ctrl_cfg, observer=dataclasses.replace(ctrl_cfg.observer, kind="ehdob"))
    ctrl = ShiftController(paper)
    assert isinstance(ctrl.observer, EHDOB)
    assert ctrl.observer.gains[0][0] == pytest.approx(4 * (1 - math.exp(-10.0 * DT)) / DT)  # eq. 55 binomial, q = 3


@pytest.mark.parametrize(
    "edit,match",
    [
        (lambda o: o.update(kind="luenberger"), r"observer\.kind: must be one of ehdob, kalman"),
        (lambda o: o.pop("kalman"), r"observer\.kalman: kind kalman needs the kalman block"),
        (lambda o: o["kalman"].update(speed_noise_rad_s=[0.03, 0.05]), r"speed_noise_rad_s: needs 3 positive"),
        (lambda o: o["kalman"].update(input_latency_samples=2), r"input_latency_samples: must be 0 or 1"),
    ],
)
def test_observer_config_errors(edit, match):
    data = yaml.safe_load((CONFIG_DIR / "controller.yaml").read_text())
    edit(data["observer"])
    with pytest.raises(ConfigError, match=match):
        from_mapping(ControllerConfig, data, "controller.yaml")


def test_n_state_layout(models, kp):
    d = design(models[0], kp, DT)
    assert d.phi.shape[0] == N_STATE + kp.t_d_latency_samples
    assert d.h[2, -1] == 1.0 if kp.t_d_latency_samples else d.h[2, 2] == 1.0  # the flange reads the delayed torque
    assert BallRamp  # imported for the controller's kinematics


def test_hold_coasts_the_wheel_speed_on_the_vehicle_equation(models, kp, ctrl_cfg):
    """While held, ``w_v`` follows eq. 3 (``J_v w_v' = T_d - T_v``, measured T_d, held T_v_hat) and the
    resume keeps it instead of one raw wheel-encoder sample (whose noise became a T_v jump of
    +-80 N m at every IP start). Without coasting, the resume takes the measured ``w_v``."""
    j_v = ctrl_cfg.powertrain.j_v_kg_m2
    filt = DisturbanceKalman(list(models), None, _observer_params(kp), DT)
    filt.reset((1.0, 0.0, 150.0, 2.0), 0.5, estimate=(110.0, 0.0))
    filt.hold()
    for _ in range(40):  # 40 ms held, T_d 150 against T_v_hat 110: w_v' = 40 / J_v
        filt.coast((3.0, 0.0, 150.0, 9.99))
    expect = 2.0 + 0.040 * 40.0 / j_v
    assert filt.state[3] == pytest.approx(expect, rel=1e-9)
    filt.update((3.0, 0.0, 150.0, 2.5), 0.5)  # a noisy wheel sample at the resume is not taken
    assert filt.state[3] == pytest.approx(expect, rel=1e-9) and filt.state[0] == 3.0 and not filt.held
    plain = DisturbanceKalman(list(models), None, _observer_params(kp), DT)
    plain.reset((1.0, 0.0, 150.0, 2.0), 0.5, estimate=(110.0, 0.0))
    plain.hold()
    plain.update((3.0, 0.0, 150.0, 2.5), 0.5)
    assert plain.state[3] == 2.5
    plain.coast((3.0, 0.0, 150.0, 2.5))  # not held: no effect
    assert plain.state[3] == 2.5


def test_both_estimators_share_the_controller_interface(ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    """The controller drives either estimator through DisturbanceEstimator only (an estimator that lacked
    one of its methods could not be constructed)."""
    import dataclasses as dc

    from brdct_hil.control.controller import ShiftController
    from brdct_hil.control.disturbance import DisturbanceEstimator

    with pytest.raises(TypeError):
        DisturbanceEstimator()  # type: ignore[abstract]
    for kind in ("kalman", "ehdob"):
        c = ShiftController(dc.replace(ctrl_cfg, observer=dc.replace(ctrl_cfg.observer, kind=kind)))
        obs = c.observer
        assert isinstance(obs, DisturbanceEstimator) and not obs.started and not obs.held and obs.mode == 0


@functools.cache
def _sensor_offsets_bench():  # type: ignore[no-untyped-def]
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("brdct_sensor_offsets", Path(__file__).resolve().parents[1] / "benchmarks" / "sensor_offsets.py")
    mod = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    spec.loader.exec_module(mod)  # type: ignore[union-attr]
    return mod


def _offsets(plant, force_bias_n: float, angle_bias_rad: float):  # type: ignore[no-untyped-def]
    """``benchmarks/sensor_offsets.py``'s ``with_offsets`` (the plant with those zero errors), same seed."""
    return _sensor_offsets_bench().with_offsets(plant, force_bias_n, angle_bias_rad, plant.sensors.seed)


def test_d_hat_carries_the_sensors_zero_errors_as_eq_15_says(ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    """``d_hat`` is the clutch-2 torque error of eq. 15 at the *measured* angle and force: a load-cell
    zero error moves its mean one for one (``f1 (F_a + d)``: only the sum is seen), an angle zero error
    by ``d/dtheta [(f2 - T_c2) / f1]`` of the nominal ball ramp; the estimator's own error (the std)
    stays, and the law, which compensates ``d_hat``, still meets the acceptance. (The physical ``d`` is
    known only to the sensors' calibration; ``benchmarks/sensor_offsets.py`` runs all signs.) Untared: the
    first-gear tare, on by default, removes these zero errors (tests/test_tare.py)."""
    import dataclasses

    from brdct_hil.metrics import compute_metrics
    from brdct_hil.simulate import run_offline
    from sim_ecu.plant_params import load_plant

    ctrl_cfg = dataclasses.replace(ctrl_cfg, tare=None)
    plant = load_plant()
    f0 = plant.sensors.realistic.actuator_force.bias
    a0 = plant.sensors.realistic.actuator_angle.bias
    assert f0 != 0.0 and a0 != 0.0  # the realistic set has both

    def metrics(fb: float, ab: float) -> dict:
        tr = run_offline(ctrl_cfg, _offsets(plant, fb, ab), law="proposed")
        return compute_metrics(tr.data, ctrl_cfg, "proposed", max_sensitivity_db=None)

    base, no_force, no_angle = metrics(f0, a0), metrics(0.0, a0), metrics(f0, 0.0)
    d_force = (base["d_error_mean_n"] - no_force["d_error_mean_n"]) / f0
    assert d_force == pytest.approx(-1.0, abs=0.05)
    ramp = BallRamp(ctrl_cfg.ballramp)
    tr = run_offline(ctrl_cfg, plant, law="proposed")
    ip_theta = float(np.median(np.array(tr["theta2_rad"])[np.array(tr["phase"]) == 2]))  # the inertia phase's angle
    t_c2 = 20.0  # N m, the IP's clutch-2 torque (the derivative barely depends on it: f2 - T_c2 over f1)
    h = 1e-6
    slope = ((ramp.f2(ip_theta + h) - t_c2) / ramp.f1(ip_theta + h) - (ramp.f2(ip_theta - h) - t_c2) / ramp.f1(ip_theta - h)) / (2 * h)
    d_angle = (base["d_error_mean_n"] - no_angle["d_error_mean_n"]) / a0
    assert d_angle == pytest.approx(slope, rel=0.1)
    for m in (base, no_force, no_angle):
        assert m["d_error_std_n"] == pytest.approx(base["d_error_std_n"], rel=0.1)
        assert m["locked_up"] and not m["diverged"]
        assert m["rms_slip_error_rad_s"] <= 0.15 and m["rms_drive_torque_error_nm"] <= 4.0


def test_a_load_step_is_followed_as_fast_as_its_information_allows(models, kp) -> None:  # type: ignore[no-untyped-def]
    """A 40 N m T_v step (scenario ``load_step``): the filter follows half of it within 40 ms, and the
    step's signature in the innovations it leaves carries a GLR statistic (known onset,
    ``(sum_k rho_k' S^-1 rho_k) dT_v^2``) far below a usable 1 kHz detection threshold (~25): a jump
    detector on this filter could not find the step before the filter has followed it."""
    import scipy.linalg as la

    d = design(models[0], kp, DT)
    prior = la.solve_discrete_are(d.phi.T, d.h.T, d.q_d, d.r)
    s_inv = np.linalg.inv(d.h @ prior @ d.h.T + d.r)
    err = np.zeros(d.phi.shape[0])
    err[4] = 1.0  # the truth's T_v stepped by 1 N m at k = 0, the filter's did not
    followed, info = [], 0.0
    for k in range(1000):
        prior_err = err if k == 0 else d.phi @ err
        nu = d.h @ prior_err
        info += float(nu @ s_inv @ nu)
        err = prior_err - d.gain @ nu
        followed.append(1.0 - err[4])
    assert followed[-1] == pytest.approx(1.0, abs=1e-3)  # no steady-state error on a step
    half = next(k for k, f in enumerate(followed) if f >= 0.5)
    assert 10 <= half <= 40
    assert info * 40.0**2 < 25.0

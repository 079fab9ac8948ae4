"""The controller's sample as one kernel (``brdct_hil.control.core_kernel``): the compiled sample
(numba, ``step_kalman``) gives the reference path's commands, telemetry and fault messages bit for
bit, on whole shifts of every law and estimator option and on hostile measurement sequences; the
kernel's loop-shaping step is ``DiscreteController.step``; the reference path runs without numba."""

from __future__ import annotations

import math
import random
from dataclasses import replace

import numpy as np
import pytest

from brdct_hil.control import core_kernel as core
from brdct_hil.control.controller import Measurement, ShiftController
from brdct_hil.control.loopshaping import DiscreteController, StateSpace
from brdct_hil.params import load_controller
from sim_ecu.plant import BrdctPlant, PlantCommand
from sim_ecu.plant_params import load_plant
from sim_ecu.sensors import BenchSensors

needs_numba = pytest.mark.skipif(core.compiled() is None, reason="numba not installed (extra [fast])")

_FIELDS = ("phase", "t_ps_nm", "force1_n", "force2_n", "slip_ref_rad_s", "t_d_ref_nm", "t_v_hat_nm", "d_hat_n", "mu_hat", "t_c2_req_nm", "e_ps_hat_nm")


def _same(a: object, b: object) -> bool:
    for f in _FIELDS:
        u, v = getattr(a, f), getattr(b, f)
        if not (u == v or (isinstance(u, float) and math.isnan(u) and math.isnan(v))):
            return False
        if isinstance(u, float) and u == 0.0 and math.copysign(1.0, u) != math.copysign(1.0, v):
            return False  # -0.0 vs 0.0: the same operations give the same signed zero
    return True


def _closed_loop(cfg, plant_cfg, duration_s: float = 2.6):  # type: ignore[no-untyped-def]
    """A shift closed on the reference controller; the same measurements through a compiled one."""
    ref, fast = ShiftController(cfg, compiled=False), ShiftController(cfg, compiled=True)
    assert fast.compiled and not ref.compiled
    plant, chain = BrdctPlant(plant_cfg), BenchSensors(plant_cfg, compiled=False)
    s = cfg.shift
    plant.preload(PlantCommand(s.t_ps_nm, s.clamp_force_n, s.open_force_n))
    for c in (ref, fast):
        c.request_shift()
    n_sub = round(cfg.sample_time_s / plant_cfg.integration_step_s)
    phases = set()
    for k in range(int(duration_s / cfg.sample_time_s)):
        m = chain(plant.sensors())
        a, b = ref.step(m), fast.step(m)
        assert _same(a, b), (k, a, b)
        phases.add(int(a.phase))
        plant.set_command(PlantCommand(a.t_ps_nm, a.force1_n, a.force2_n))
        plant.advance(n_sub)
    assert ref.fault == fast.fault
    assert ref.seq.phase_start_s == fast.seq.phase_start_s and ref.mu_hat == fast.mu_hat
    assert ref.observer.d_hat == fast.observer.d_hat
    return phases, ref


def _kalman(cfg, **changes):  # type: ignore[no-untyped-def]
    kp = replace(cfg.observer.kalman, **changes)
    return replace(cfg, observer=replace(cfg.observer, kalman=kp))


@needs_numba
@pytest.mark.parametrize("law", ["proposed", "matched", "conventional", "none"])
def test_compiled_sample_equals_the_reference_on_a_whole_shift(law: str) -> None:
    cfg, plant_cfg = load_controller(), load_plant()
    phases, ref = _closed_loop(replace(cfg, law=law), plant_cfg)
    assert phases == {0, 1, 2, 3, 4} and ref.fault is None  # first gear to second, every branch


@needs_numba
@pytest.mark.parametrize(
    "variant",
    ["inputs_on_time", "t_d_two_late", "no_compensation_ramp", "tp_force_compensation", "lower_trigger"],
)
def test_compiled_sample_equals_the_reference_on_every_option(variant: str) -> None:
    """Each option of the core takes another path through the kernel (inputs before/after the update,
    T_d delay states, the d blend-in, the TP force correction, another shift point)."""
    cfg, plant_cfg = load_controller(), load_plant()
    if variant == "inputs_on_time":
        cfg = _kalman(cfg, input_latency_samples=0)
    elif variant == "t_d_two_late":
        cfg = _kalman(cfg, t_d_latency_samples=2)
    elif variant == "no_compensation_ramp":
        cfg = replace(cfg, shift=replace(cfg.shift, ip_compensation_ramp_s=0.0))
    elif variant == "tp_force_compensation":
        cfg = replace(cfg, shift=replace(cfg.shift, tp_force_compensation=True))
    else:
        cfg = replace(cfg, shift=replace(cfg.shift, trigger_clutch1_rpm=280.0))
    phases, _ = _closed_loop(cfg, plant_cfg)
    assert {1, 2, 3} <= phases


def _hostile(rng: random.Random, n: int) -> list[Measurement]:
    """Plausible measurements with spikes: NaN, inf, beyond the envelope, time backwards, huge values."""
    out, t = [], 0.0
    base = dict(w_ps_rad_s=31.4, w_c1_rad_s=31.4, w_c2_rad_s=20.0, w_v_rad_s=5.0, theta1_rad=0.03,
                theta2_rad=0.02, force1_n=250.0, force2_n=0.0, t_ps_nm=17.0, t_d_nm=150.0)  # fmt: skip
    bad = (math.nan, math.inf, -math.inf, 1e6, -1e6, 1e300, 0.0, -0.0)
    for _ in range(n):
        t += rng.choice((1e-3, 1e-3, 1e-3, 0.0, -1e-3, 0.2))
        values = {k: v * (1.0 + rng.gauss(0.0, 0.05)) for k, v in base.items()}
        if rng.random() < 0.05:
            values[rng.choice(list(values))] = rng.choice(bad)
        if rng.random() < 0.02:
            values["theta2_rad"] = rng.choice((-1.0, 0.5, 0.16, -0.16))
        out.append(Measurement(t_s=t if rng.random() > 0.01 else rng.choice(bad), **values))
    return out


@needs_numba
@pytest.mark.parametrize("seed", range(6))
def test_hostile_sequences_give_the_same_commands_and_faults(seed: int) -> None:
    """Random sequences from a fresh core each (most end in a core fault): both paths agree sample by
    sample, and on the fault message, the phase and the abort."""
    cfg = load_controller()
    rng = random.Random(seed)
    faults = 0
    for _ in range(20):
        ref, fast = ShiftController(cfg, compiled=False), ShiftController(cfg, compiled=True)
        ref.request_shift()
        fast.request_shift()
        for m in _hostile(rng, 200):
            a, b = ref.step(m), fast.step(m)
            assert _same(a, b), (m, a, b)
            assert ref.fault == fast.fault and ref.phase == fast.phase
        faults += ref.fault is not None
    assert faults >= 5  # the sequences did reach the fault paths


@needs_numba
def test_each_fault_message_is_the_reference_one() -> None:
    """One constructed sample per fault code the nominal ramp can reach (its f1 > 0 over the whole
    envelope); the compiled core names the same reason."""
    cfg = load_controller()
    good = Measurement(t_s=0.0, w_ps_rad_s=31.4, w_c1_rad_s=31.4, w_c2_rad_s=20.0, w_v_rad_s=5.0, theta1_rad=0.03,
                       theta2_rad=0.02, force1_n=250.0, force2_n=0.0, t_ps_nm=17.0, t_d_nm=150.0)  # fmt: skip
    cases = {
        "time": [good, replace(good, t_s=-1.0)],
        "envelope": [replace(good, force2_n=2e5)],
        "no estimator": [replace(good, t_s=k * 1e-3, w_ps_rad_s=38.0, w_c1_rad_s=35.0) for k in range(5)],
    }
    expect = {"time": "sample time -1.0 s", "envelope": "force2 = 200000.0 N",
              "no estimator": "the disturbance estimator never ran"}  # fmt: skip
    for name, ms in cases.items():
        ref, fast = ShiftController(cfg, compiled=False), ShiftController(cfg, compiled=True)
        for c in (ref, fast):
            c.request_shift()
            for m in ms:
                c.step(m)
        assert ref.fault is not None and ref.fault == fast.fault, (name, ref.fault, fast.fault)
        assert expect[name] in ref.fault, (name, ref.fault)


def test_loop_shaping_step_is_the_discrete_controller_step() -> None:
    """``core_kernel.fb_step`` on the design's controller (diagonal modal form) and on a dense one."""
    cfg = load_controller()
    ref = ShiftController(cfg, compiled=False)
    rng = np.random.default_rng(3)
    dense = StateSpace(rng.normal(size=(4, 4)) * 0.3, rng.normal(size=(4, 2)), rng.normal(size=(2, 4)), rng.normal(size=(2, 2)), dt=1e-3)
    for fb in (ref.design.runtime(), DiscreteController(dense)):
        ctrl = ShiftController(cfg, compiled=False)
        ctrl.fb = fb
        p = ctrl._constants()
        s = [0.0] * core.state_length(fb.n_states)
        core.reset_state(s, p)
        fb.state = tuple(rng.normal(size=fb.n_states))
        s[core.FB_X : core.FB_X + fb.n_states] = fb.state
        for _ in range(50):
            e = (float(rng.normal()), float(rng.normal()) * 10.0)
            u = fb.step(e)
            v = core.fb_step(s, p, *e)
            assert v == pytest.approx(u, rel=1e-15, abs=1e-12)
            assert s[core.FB_X : core.FB_X + fb.n_states] == pytest.approx(list(fb.state), rel=1e-15, abs=1e-12)


@needs_numba
def test_the_compiled_entry_is_the_same_source_run_interpreted() -> None:
    """``step_kalman`` interpreted on the compiled controller's arrays gives the compiled result (untared: the
    first-gear tare corrects the readings in ``ShiftController.step``, before the kernel)."""
    cfg, plant_cfg = replace(load_controller(), tare=None), load_plant()
    fast = ShiftController(cfg, compiled=True)
    fast.request_shift()
    plant, chain = BrdctPlant(plant_cfg), BenchSensors(plant_cfg, compiled=False)
    s = cfg.shift
    plant.preload(PlantCommand(s.t_ps_nm, s.clamp_force_n, s.open_force_n))
    for k in range(1500):  # first gear, the torque phase, into the inertia phase
        m = chain(plant.sensors())
        twin = fast._s.copy()
        args = (m.t_s, m.w_ps_rad_s, m.w_c1_rad_s, m.w_c2_rad_s, m.w_v_rad_s, m.theta1_rad, m.theta2_rad, m.force1_n,
                m.force2_n, m.t_ps_nm, m.t_d_nm)  # fmt: skip
        code = core.step_kalman(twin, fast._p, *args)
        cmd = fast.step(m)
        assert code == 0 and np.array_equal(twin, fast._s, equal_nan=True), k
        plant.set_command(PlantCommand(cmd.t_ps_nm, cmd.force1_n, cmd.force2_n))
        plant.advance(round(cfg.sample_time_s / plant_cfg.integration_step_s))
    assert fast.phase >= 2


def test_ehdob_and_no_numba_run_the_reference_path(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    cfg = load_controller()
    ehdob = replace(cfg, observer=replace(cfg.observer, kind="ehdob"))
    assert not ShiftController(ehdob).compiled  # the compiled sample carries the Kalman filter only
    monkeypatch.setattr(core, "compiled", lambda: None)
    assert not ShiftController(cfg).compiled
    with pytest.raises(RuntimeError, match="needs numba"):
        ShiftController(cfg, compiled=True)


# -- the IP reference's start slope (a review: a two-point rate over 10 ms started it at -54 rad/s^2 against a true
# +1.2 with realistic_x3 sensors; the reference crossed zero and clutch 2 locked 0.36 s before the planned IP end) --
def _ring_of(values: list[float], cap: int) -> list[float]:
    s = [0.0] * (cap + 2)
    for v in values:
        core.ring_push(s, 0, cap, v)
    return s


def test_ring_slope_fits_every_sample_of_the_window() -> None:
    cap, dt = core.SLIP_RATE_WINDOW + 1, 1e-3
    line = [16.0 + 2.7 * k * dt for k in range(3 * cap)]  # more than the ring holds: the last cap values count
    assert core.ring_slope(_ring_of(line, cap), 0, cap, dt) == pytest.approx(2.7, rel=1e-9)
    assert core.ring_slope(_ring_of([5.0], cap), 0, cap, dt) == 0.0
    assert core.ring_slope(_ring_of([], cap), 0, cap, dt) == 0.0
    assert core.ring_slope(_ring_of([1.0, 1.5], cap), 0, cap, dt) == pytest.approx(500.0)
    # a slip measured with 0.07 rad/s of white noise (a realistic M/T encoder): the fit's spread against the former
    # two-point difference over 10 ms (sqrt(2) 0.07 / 0.01 = 9.9 rad/s^2 expected)
    rng = np.random.default_rng(7)
    fits, two_point = [], []
    for _ in range(400):
        noisy = [v + rng.normal(0.0, 0.07) for v in line[:cap]]
        fits.append(core.ring_slope(_ring_of(noisy, cap), 0, cap, dt) - 2.7)
        two_point.append((noisy[-1] - noisy[-11]) / (10 * dt) - 2.7)
    expected = 0.07 / dt * math.sqrt(12.0 / (cap * (cap * cap - 1)))  # 0.66 rad/s^2
    assert np.std(fits) == pytest.approx(expected, rel=0.15) and abs(np.mean(fits)) < 0.2
    assert np.std(two_point) > 8.0


@pytest.mark.parametrize("p0", [16.2, 0.4, -3.0])
@pytest.mark.parametrize("duration_s", [0.2, 0.8])
def test_the_ip_reference_never_crosses_zero(p0: float, duration_s: float) -> None:
    from brdct_hil.control.reference import quintic_at, quintic_coefficients

    tau = np.linspace(0.0, duration_s, 2001)[:-1]
    bound = -2.5 * p0 / duration_s  # where the quintic's bracket p0 (1 + 3 tau + 6 tau^2) + v0 T tau (1 + 3 tau) hits 0
    for v0 in (-500.0, 1.5 * bound, 1.01 * bound, 0.5 * bound, 0.0, 3.0, -bound, 200.0):
        held = core.ip_start_slope(p0, v0, duration_s)
        c = quintic_coefficients(duration_s, p0, held, 0.0, 0.0)
        ref = np.array([quintic_at(t, duration_s, 0.0, *c)[0] for t in tau])
        assert np.all(ref * math.copysign(1.0, p0) > 0.0), (v0, held, ref.min(), ref.max())
        if (v0 - core.IP_START_SLOPE_MAX / 2.5 * bound) * math.copysign(1.0, p0) >= 0.0:
            assert held == v0  # within the bound: the measured slope as it is
    # the bound is the mathematics' own: just past it, the unheld quintic does cross zero
    c = quintic_coefficients(duration_s, p0, 1.05 * bound, 0.0, 0.0)
    assert min(quintic_at(t, duration_s, 0.0, *c)[0] * math.copysign(1.0, p0) for t in tau) < 0.0
    assert core.ip_start_slope(p0, -1e9, 0.0) == -1e9  # no duration: nothing to hold (only the end value exists)


def test_a_noisy_shift_runs_its_planned_inertia_phase(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """The review's case (realistic x3, T_ps 14 N m, shift at 275 rpm, +8 % inertia, mu +10 %, a 20 N m load
    step): the reference starts at the slip's rate, stays positive, and clutch 2 locks near the planned IP end."""
    from brdct_hil.scenario import run_scenario_offline

    path = tmp_path / "combo.yaml"
    path.write_text("name: combo\nsensor_set: realistic_x3\n"
                    "operating_point: {t_ps_nm: 14.0, trigger_clutch1_rpm: 275.0, initial_clutch1_rpm: 225.0, duration_s: 3.4}\n"
                    "mismatch: {inertia_scale: 1.08, mu_slip_gain_scale: 1.1}\n"
                    "load: {brake_profile: [[0.0, 60.0], [1.2, 60.0], [1.201, 80.0], [10.0, 80.0]]}\n", encoding="utf-8")  # fmt: skip
    trace, metrics = run_scenario_offline(path, "proposed")
    d = {k: np.asarray(v, dtype=float) for k, v in trace.data.items()}
    ip = np.flatnonzero(d["phase"] == 2)
    t = d["t_s"]
    assert t[ip[-1]] - t[ip[0]] == pytest.approx(0.8, abs=0.01)
    i = ip[0]
    v0 = (d["slip_ref_rad_s"][i + 1] - d["slip_ref_rad_s"][i]) / (t[i + 1] - t[i])
    true_rate = (d["slip_rad_s"][i] - d["slip_rad_s"][i - 20]) / (t[i] - t[i - 20])
    assert abs(v0 - true_rate) < 3.0, (v0, true_rate)
    assert np.nanmin(d["slip_ref_rad_s"][ip]) >= 0.0
    locked_in_ip = t[ip][d["locked2"][ip] > 0.5]
    assert locked_in_ip.size == 0 or locked_in_ip[0] >= t[ip[0]] + 0.7, locked_in_ip[:1]
    assert metrics["locked_up"] and not metrics["diverged"] and metrics["rms_drive_torque_error_nm"] <= 4.0, metrics


def test_a_clutch_that_locks_before_the_planned_ip_end_ends_the_ip(monkeypatch, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """The guard behind the fitted start slope: a reference that crosses zero (the former two-point slope's
    worst case, forced here on the interpreted kernel) locks clutch 2 early; the IP then ends within the
    guard's window instead of running closed loop on the locked clutch to its planned end."""
    from brdct_hil.scenario import apply_scenario, load_scenario
    from brdct_hil.simulate import run_offline

    path = tmp_path / "combo.yaml"
    path.write_text("name: combo\nsensor_set: realistic\n"
                    "operating_point: {t_ps_nm: 14.0, trigger_clutch1_rpm: 275.0, initial_clutch1_rpm: 225.0, duration_s: 3.4}\n",
                    encoding="utf-8")  # fmt: skip
    ctrl_cfg, plant_cfg = apply_scenario(load_scenario(path), load_controller(), load_plant())
    monkeypatch.setattr(core, "ip_start_slope", lambda p0, v0, duration_s: -3.0 * p0 / duration_s)

    def locked_rows_in_ip() -> int:
        d = {k: np.asarray(v, dtype=float) for k, v in run_offline(ctrl_cfg, plant_cfg, compiled=False).data.items()}
        ip = d["phase"] == 2
        assert np.nanmin(d["slip_ref_rad_s"][ip]) < 0.0  # the forced reference does cross zero
        return int(np.sum(ip & (d["locked2"] > 0.5)))

    guarded = locked_rows_in_ip()
    monkeypatch.setattr(core, "locked_early", lambda s, p: False)
    unguarded = locked_rows_in_ip()
    assert guarded <= core.SLIP_RATE_WINDOW + 15 and unguarded > 100, (guarded, unguarded)

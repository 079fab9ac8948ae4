"""The first-gear zero-point tare of clutch 2's load cell and ramp-angle encoder (brdct_hil.control.tare)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from brdct_hil.control.tare import SensorTare
from brdct_hil.errors import ConfigError
from brdct_hil.params import TareParams, from_mapping


def _offline(ctrl_cfg, plant, tare: bool):  # type: ignore[no-untyped-def]
    from brdct_hil.metrics import compute_metrics
    from brdct_hil.simulate import run_offline

    cfg = dataclasses.replace(ctrl_cfg, tare=TareParams(enabled=True) if tare else None)
    tr = run_offline(cfg, plant, law="proposed")
    return tr, compute_metrics(tr.data, cfg, "proposed", max_sensitivity_db=None)


def _with_bias(plant, force_n: float, angle_rad: float):  # type: ignore[no-untyped-def]
    s = plant.sensors
    r = dataclasses.replace(s.realistic, actuator_force=dataclasses.replace(s.realistic.actuator_force, bias=force_n),
                            actuator_angle=dataclasses.replace(s.realistic.actuator_angle, bias=angle_rad))  # fmt: skip
    return dataclasses.replace(plant, sensors=dataclasses.replace(s, realistic=r))


def test_the_tare_finds_the_realistic_sensors_zero_errors_and_d_hat_loses_them(ctrl_cfg, plant_cfg) -> None:  # type: ignore[no-untyped-def]
    """The realistic set's load cell reads +2 N and its angle encoder +1e-4 rad off (config/plant.yaml): the
    first-gear mean finds both, and the d estimate's mean error (-0.69 N without: the drifts, -0.56 N predicted)
    falls below 0.3 N. Its spread is the estimator's own and stays."""
    b_f, b_th = plant_cfg.sensors.realistic.actuator_force.bias, plant_cfg.sensors.realistic.actuator_angle.bias
    assert (b_f, b_th) == (2.0, 1e-4)  # (what the figures below are for)
    tr, m = _offline(ctrl_cfg, plant_cfg, tare=True)
    assert tr.tare is not None and tr.tare["applied"] and tr.tare["samples"] > 300
    assert tr.tare["force2_offset_n"] == pytest.approx(b_f, abs=0.1)
    assert tr.tare["theta2_offset_rad"] == pytest.approx(b_th, abs=1e-5)
    off_tr, off = _offline(ctrl_cfg, plant_cfg, tare=False)
    assert off_tr.tare is None
    assert off["d_error_mean_n"] < -0.5 and abs(m["d_error_mean_n"]) < 0.3, (off["d_error_mean_n"], m["d_error_mean_n"])
    assert m["d_error_pct_of_peak"] < off["d_error_pct_of_peak"]
    assert m["locked_up"] and not m["diverged"]


def test_a_zero_error_beyond_its_limit_is_not_applied_and_the_commands_are_the_untared_ones(ctrl_cfg, plant_cfg) -> None:  # type: ignore[no-untyped-def]
    """A load cell 50 N off with the actuator open is no temperature drift (a fault, or an actuator not at rest):
    the tare says so and removes nothing -- the run is the untared one, command for command."""
    plant = _with_bias(plant_cfg, 50.0, 1e-4)
    tr, _ = _offline(ctrl_cfg, plant, tare=True)
    assert tr.tare is not None and not tr.tare["applied"] and "beyond force_limit_n" in str(tr.tare["reason"])
    ref, _ = _offline(ctrl_cfg, plant, tare=False)
    for col in ("t_ps_cmd_nm", "force2_cmd_n", "d_hat_n"):
        np.testing.assert_array_equal(np.asarray(tr.data[col]), np.asarray(ref.data[col]))


def _feed(tare: SensorTare, n_first: int, force_n: float, theta_rad: float, dt: float = 1e-3) -> None:
    rng = np.random.default_rng(1)
    for k in range(n_first):
        tare.sample(k * dt, True, force_n + rng.normal(0.0, 0.5), theta_rad + rng.normal(0.0, 1e-5))
    tare.sample(n_first * dt, False, 100.0, 0.01)  # the TP: first gear over, the tare frozen
    tare.sample((n_first + 1) * dt, True, 1e3, 0.05)  # never counted after the freeze


def test_the_tare_unit_freezes_when_first_gear_ends_and_says_why_it_is_not_applied() -> None:
    p = TareParams(enabled=True, settle_s=0.05, min_samples=20)
    t = SensorTare(p, open_force_n=0.0)
    assert t.offsets == (0.0, 0.0) and t.result is None
    _feed(t, 400, 3.0, 2e-4)
    assert t.result is not None and t.result.applied and t.result.samples == 400 - 50  # the first 50 ms settle
    assert t.offsets[0] == pytest.approx(3.0, abs=0.1) and t.offsets[1] == pytest.approx(2e-4, abs=2e-6)
    # the reference is the commanded open force and the end stop's angle
    t = SensorTare(dataclasses.replace(p, open_angle_rad=1e-3), open_force_n=10.0)
    _feed(t, 400, 13.0, 1.2e-3)
    assert t.offsets[0] == pytest.approx(3.0, abs=0.1) and t.offsets[1] == pytest.approx(2e-4, abs=2e-6)
    short = SensorTare(p, 0.0)
    _feed(short, 60, 3.0, 2e-4)  # 10 samples after the settle time
    assert not short.result.applied and short.offsets == (0.0, 0.0) and "min_samples 20" in short.result.reason
    bad = SensorTare(p, 0.0)
    _feed(bad, 400, 0.0, 5e-3)
    assert not bad.result.applied and "beyond angle_limit_rad" in bad.result.reason
    nan = SensorTare(p, 0.0)
    for k in range(200):
        nan.sample(k * 1e-3, True, math.nan if k % 2 else 3.0, 2e-4)
    nan.sample(0.2, False, 0.0, 0.0)
    assert nan.result.applied and nan.result.samples == 75 and nan.offsets[0] == pytest.approx(3.0)  # a NaN is skipped


def test_the_window_does_not_depend_on_where_the_core_clock_started() -> None:
    """A realtime core's clock starts at its cycle count: 0.152 - 0.102 = 0.04999999999999999 < 0.05 dropped the first
    sample of the window (431 samples against lockstep's 432; the realtime shift ran 10-15 % off the lockstep one)."""
    p = TareParams(enabled=True, settle_s=0.05, min_samples=20)
    counts = set()
    for k0 in (0, 37, 100, 101, 102, 1234):
        t = SensorTare(p, open_force_n=0.0)
        for k in range(k0, k0 + 483):
            t.sample(k * 1e-3, k - k0 <= 481, 2.0, 1e-4)
        counts.add(t.result.samples)
    assert counts == {432}


def _feed_fn(tare: SensorTare, n_first: int, force_of_t, theta_of_t, dt: float = 1e-3) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(2)
    for k in range(n_first):
        t = k * dt
        tare.sample(t, True, force_of_t(t) + rng.normal(0.0, 0.5), theta_of_t(t) + rng.normal(0.0, 1e-5))
    tare.sample(n_first * dt, False, 100.0, 0.01)


def test_the_rest_check_refuses_readings_that_still_move_and_passes_the_noise() -> None:
    """The tare is a rest value: an actuator whose force still settles (a slow retraction, 10 N decaying with
    0.3 s) or a ramp that creeps (0.5 mrad/s) is not at rest, and its mean is no zero error. The realistic
    noise (0.5 N, 1e-5 rad; x3 it moves the fitted line by <= 0.45 N on the matrix) passes, a constant
    offset too -- which is the check's limit: a residual force that does not move is indistinguishable from a
    drift (README design decision 17)."""
    p = TareParams(enabled=True)
    settling = SensorTare(p, 0.0)
    _feed_fn(settling, 500, lambda t: 2.0 + 10.0 * math.exp(-t / 0.3), lambda t: 1e-4)
    assert not settling.result.applied and settling.offsets == (0.0, 0.0)
    assert "not at rest: the load cell moved" in settling.result.reason and "rest_force_n 2 N" in settling.result.reason
    creeping = SensorTare(p, 0.0)
    _feed_fn(creeping, 500, lambda t: 2.0, lambda t: 5e-4 * t)
    assert not creeping.result.applied and "ramp angle moved" in creeping.result.reason
    for noise_scale in (1.0, 3.0):
        still = SensorTare(p, 0.0)
        rng = np.random.default_rng(3)
        for k in range(450):
            still.sample(k * 1e-3, True, 2.0 + rng.normal(0.0, 0.5 * noise_scale), 1e-4 + rng.normal(0.0, 1e-5 * noise_scale))
        still.sample(0.45, False, 0.0, 0.0)
        assert still.result.applied, still.result
        assert still.offsets[0] == pytest.approx(2.0, abs=0.2)
    static = SensorTare(p, 0.0)
    _feed_fn(static, 500, lambda t: 4.5, lambda t: 0.0)  # a 4.5 N residual at rest: taken (within force_limit_n)
    assert static.result.applied and static.offsets[0] == pytest.approx(4.5, abs=0.1)


@pytest.mark.parametrize("bad, match", [({"force_limit_n": -1.0}, "force_limit_n: must be > 0"),
                                        ({"min_samples": 0}, "min_samples: must be > 0"),
                                        ({"enabled": "yes"}, "enabled: expected true/false"),
                                        ({"open_angle_rad": 1.0}, "open_angle_rad: must lie within"),
                                        ({"rest_force_n": 0.0}, "rest_force_n: must be > 0"),
                                        ({"rest_angle_rad": "x"}, "rest_angle_rad: expected a number"),
                                        ({"limit": 3.0}, "limit: unknown key")])  # fmt: skip
def test_bad_tare_config_is_a_config_error(bad: dict, match: str) -> None:  # type: ignore[type-arg]
    with pytest.raises(ConfigError, match=match):
        from_mapping(TareParams, {"enabled": True, **bad}, "controller.yaml: tare")


def test_the_shipped_config_tares_and_without_a_section_there_is_none(ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    """On by default (README design decision 17: the shift then no longer depends on the drifts' signs); a
    controller file without a ``tare:`` section has none, and ``enabled: false`` turns it off."""
    from brdct_hil.control.controller import ShiftController

    assert ctrl_cfg.tare is not None and ctrl_cfg.tare.enabled
    assert ShiftController(ctrl_cfg).tare is not None
    assert ShiftController(dataclasses.replace(ctrl_cfg, tare=None)).tare is None
    assert ShiftController(dataclasses.replace(ctrl_cfg, tare=dataclasses.replace(ctrl_cfg.tare, enabled=False))).tare is None


@pytest.mark.slow
def test_the_soft_hil_controller_tares_through_the_bus_and_reports_it(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """The same tare in the bus service (lockstep soft-HIL on the virtual bus): the offsets come in
    metrics.json ``sensor_tare``, found from the DBC-scaled frames (the load cell's 0.977 N resolution is the
    sensor's, the DBC's is finer)."""
    import yaml

    from brdct_hil.bus.interfaces import load_node_config
    from brdct_hil.params import CONFIG_DIR
    from brdct_hil.softhil import run_softhil

    doc = yaml.safe_load((CONFIG_DIR / "controller.yaml").read_text())
    doc["tare"]["enabled"] = True
    path = tmp_path / "controller.yaml"
    path.write_text(yaml.safe_dump(doc))
    node = dataclasses.replace(load_node_config(), controller=str(path))
    res = run_softhil(node, out_dir=tmp_path / "out", interface="virtual", mode="lockstep", plot=False)
    t = res.metrics["sensor_tare"]
    assert t["applied"] and t["samples"] > 300, t
    assert t["force2_offset_n"] == pytest.approx(2.0, abs=0.15) and t["theta2_offset_rad"] == pytest.approx(1e-4, abs=1.5e-5)
    assert res.metrics["locked_up"] and abs(res.metrics["d_error_mean_n"]) < 0.3, res.metrics["d_error_mean_n"]


def test_the_core_sees_the_tared_readings_and_the_caller_keeps_the_raw_ones(ctrl_cfg, plant_cfg) -> None:  # type: ignore[no-untyped-def]
    """After first gear the core's sample is the reading minus the frozen offsets, every other field as read,
    and the measurement handed in is not changed (the service logs it raw)."""
    from brdct_hil.control.controller import ShiftController
    from brdct_hil.model.signals import Measurement
    from sim_ecu.plant import BrdctPlant, PlantCommand
    from sim_ecu.sensors import BenchSensors

    ctrl = ShiftController(ctrl_cfg)
    ctrl.request_shift()
    seen: list[Measurement] = []
    inner = ctrl._step
    ctrl._step = lambda m: (seen.append(m), inner(m))[1]  # type: ignore[method-assign]
    plant, chain = BrdctPlant(plant_cfg), BenchSensors(plant_cfg)
    s = ctrl_cfg.shift
    plant.preload(PlantCommand(s.t_ps_nm, s.clamp_force_n, s.open_force_n))
    raw: list[Measurement] = []
    for _ in range(1200):  # first gear, the torque phase, into the inertia phase
        m = chain(plant.sensors())
        raw.append(dataclasses.replace(m))
        cmd = ctrl.step(m)
        assert m == raw[-1]  # not changed in place
        plant.set_command(PlantCommand(cmd.t_ps_nm, cmd.force1_n, cmd.force2_n))
        plant.advance(round(ctrl_cfg.sample_time_s / plant_cfg.integration_step_s))
    assert ctrl.fault is None and ctrl.phase >= 2
    assert ctrl.tare is not None and ctrl.tare.result is not None and ctrl.tare.result.applied
    f_off, th_off = ctrl.tare.offsets
    assert f_off == pytest.approx(2.0, abs=0.15) and th_off == pytest.approx(1e-4, abs=1.5e-5)
    first = next(k for k, m in enumerate(seen) if m is not raw[k] and m.force2_n != raw[k].force2_n)
    assert all(seen[k].force2_n == raw[k].force2_n for k in range(first))  # untouched until frozen
    for k in (first, len(seen) - 1):
        for name in (f.name for f in dataclasses.fields(Measurement)):
            want = getattr(raw[k], name) - {"force2_n": f_off, "theta2_rad": th_off}.get(name, 0.0)
            assert getattr(seen[k], name) == want, (k, name)


def _softhil_with_plant(tmp_path, **realistic_bias):  # type: ignore[no-untyped-def]
    """Lockstep soft-HIL on the virtual bus with the realistic sensors' biases changed (plant.yaml copy)."""
    import yaml

    from brdct_hil.bus.interfaces import load_node_config
    from brdct_hil.params import CONFIG_DIR
    from brdct_hil.softhil import run_softhil

    doc = yaml.safe_load((CONFIG_DIR / "plant.yaml").read_text())
    for sensor, bias in realistic_bias.items():
        doc["sensors"]["realistic"][sensor]["bias"] = bias
    path = tmp_path / "plant.yaml"
    path.write_text(yaml.safe_dump(doc))
    node = dataclasses.replace(load_node_config(), plant=str(path))
    return run_softhil(node, out_dir=tmp_path / "out", interface="virtual", mode="lockstep", plot=False)


@pytest.mark.slow
def test_on_the_bus_a_negative_angle_zero_error_is_found_too(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """At the end stop an encoder reading below 0 must reach the controller: the DBC's Act2Angle range starts at
    -0.01 rad (when it started at 0 the bench clipped a -1e-4 rad zero error to 0, the tare found 0 and the d
    error was 9 % instead of 3 %: a review)."""
    res = _softhil_with_plant(tmp_path, actuator_angle=-1e-4)
    t = res.metrics["sensor_tare"]
    assert t["applied"] and t["theta2_offset_rad"] == pytest.approx(-1e-4, abs=1.5e-5), t
    assert abs(res.metrics["d_error_mean_n"]) < 0.3 and res.metrics["d_error_pct_of_peak"] < 5.0, res.metrics


@pytest.mark.slow
def test_a_refused_tare_is_a_warning_of_the_service_and_the_shift_runs_untared(tmp_path, caplog) -> None:  # type: ignore[no-untyped-def]
    """A load cell 8 N off with the actuator open is beyond the drift class: not applied, said once as a warning
    by the service (not only in metrics.json), and the shift completes on the untared readings."""
    import logging

    with caplog.at_level(logging.WARNING, logger="brdct_hil.service"):
        res = _softhil_with_plant(tmp_path, actuator_force=8.0)
    t = res.metrics["sensor_tare"]
    assert not t["applied"] and "beyond force_limit_n" in t["reason"], t
    warned = [r.getMessage() for r in caplog.records if "sensor tare not applied" in r.getMessage()]
    assert len(warned) == 1 and "beyond force_limit_n 5 N" in warned[0], warned
    assert res.metrics["locked_up"] and not res.metrics["diverged"]

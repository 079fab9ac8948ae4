"""The bench's sensor models (sim_ecu/sensors.py): resolution, noise statistics, bias and latency
of each sensor class, the named sets, and the DBC scaling against the sensors' resolution."""

from __future__ import annotations

import dataclasses
import math
import random
import statistics

import cantools
import pytest

from brdct_hil.bus.codec import default_dbc_path
from brdct_hil.errors import ConfigError
from brdct_hil.model.sensors import SensorSet
from brdct_hil.params import from_mapping
from sim_ecu.plant_params import PlantConfig
from sim_ecu.sensors import SENSOR_SETS, BenchSensors, EncoderSpeed, IdealSensors, QuantisedSensor, sensor_model, with_sensor_set

DT = 1e-3
N = 20000


def _encoder_errors(p, w: float, n: int = N, seed: int = 3, noise_scale: float = 1.0) -> list[float]:
    enc = EncoderSpeed(p, random.Random(seed), noise_scale)
    return [enc(k * DT, w) - w for k in range(n)][10:]


def _period_sigma(p, w: float, noise_scale: float = 1.0) -> float:
    """Predicted 1 sigma of the M/T estimate: two independent edge errors and two clock floors per window."""
    q = 2 * math.pi / p.counts_per_rev
    edge = math.sqrt(2) * p.edge_error_counts * noise_scale * q / DT
    clock = math.sqrt(2 / 12) * w / (p.timer_clock_hz * DT)
    return math.hypot(edge, clock)


@pytest.mark.parametrize("name,w", [("ps_speed", 31.4), ("clutch_speed", 20.0), ("wheel_speed", 2.0)])
def test_encoder_period_method_noise_and_bias_match_the_configuration(plant_cfg, name, w):
    p = getattr(plant_cfg.sensors.realistic, name)
    err = _encoder_errors(p, w)
    sd = statistics.pstdev(err)
    assert sd == pytest.approx(_period_sigma(p, w), rel=0.12)
    # bias: the crystal's scale error; the window errors telescope, so the mean is sharp
    assert statistics.fmean(err) == pytest.approx(w * p.scale_error_ppm * 1e-6, abs=4 * sd / math.sqrt(len(err)) + 1e-6)


def test_encoder_noise_triples_in_the_x3_set(plant_cfg):
    p = dataclasses.replace(plant_cfg.sensors.realistic.wheel_speed, timer_clock_hz=1e9)  # edge error only
    sd1 = statistics.pstdev(_encoder_errors(p, 2.0))
    sd3 = statistics.pstdev(_encoder_errors(p, 2.0, noise_scale=3.0))
    assert sd3 / sd1 == pytest.approx(3.0, rel=0.05)


def test_encoder_count_difference_quantises_to_one_count_per_cycle(plant_cfg):
    p = dataclasses.replace(plant_cfg.sensors.realistic.ps_speed, method="count_difference", edge_error_counts=0.0, scale_error_ppm=0.0)
    q = 2 * math.pi / p.counts_per_rev
    w = 31.4
    err = _encoder_errors(p, w)
    steps = {round((e + w) / (q / DT), 9) for e in err}
    assert all(abs(s - round(s)) < 1e-6 for s in steps)  # every estimate is a whole number of counts per cycle
    assert len(steps) == 2  # w T / q = 81.88 counts: 81 or 82 per cycle
    f = (w * DT / q) % 1.0  # share of cycles with the extra count
    assert statistics.pstdev(err) == pytest.approx((q / DT) * math.sqrt(f * (1 - f)), rel=0.05)
    assert EncoderSpeed(p, random.Random(1)).resolution_rad_s(w, DT) == pytest.approx(q / DT)


def test_encoder_latency_in_samples(plant_cfg):
    base = dataclasses.replace(plant_cfg.sensors.realistic.ps_speed, edge_error_counts=0.0)
    outs = {}
    for lat in (0, 3):
        enc = EncoderSpeed(dataclasses.replace(base, latency_samples=lat), random.Random(2))
        outs[lat] = [enc(k * DT, 30.0 if k < 50 else 40.0) for k in range(80)]
    first = {lat: next(k for k, v in enumerate(o) if v > 35.0) for lat, o in outs.items()}
    assert first[3] - first[0] == 3


def test_encoder_without_edges_decays_to_the_one_count_bound(plant_cfg):
    p = plant_cfg.sensors.realistic.wheel_speed
    enc = EncoderSpeed(p, random.Random(2))
    for k in range(20):
        enc(k * DT, 2.0)
    outs = [enc((20 + k) * DT, 0.0) for k in range(200)]
    q = 2 * math.pi / p.counts_per_rev
    assert outs[-1] <= 1.01 * q / (200 * DT)  # a stopped shaft reads (nearly) zero


@pytest.mark.parametrize("name", ["ps_torque", "drive_torque", "actuator_force", "actuator_angle"])
def test_quantised_sensor_step_bias_noise(plant_cfg, name):
    p = getattr(plant_cfg.sensors.realistic, name)
    s = QuantisedSensor(p, random.Random(5))
    true = 0.37 * 200 * p.resolution
    y = [s(true) for _ in range(N)]
    assert all(abs(v / p.resolution - round(v / p.resolution)) < 1e-6 for v in y)  # on the converter grid
    expected_sd = math.sqrt(p.noise**2 + p.resolution**2 / 12)
    assert statistics.pstdev(y) == pytest.approx(expected_sd, rel=0.05)
    assert statistics.fmean(y) - true == pytest.approx(p.bias, abs=4 * expected_sd / math.sqrt(N) + 0.02 * p.resolution)
    s3 = QuantisedSensor(p, random.Random(5), noise_scale=3.0)
    assert statistics.pstdev([s3(true) for _ in range(N)]) == pytest.approx(math.sqrt(9 * p.noise**2 + p.resolution**2 / 12), rel=0.05)


@pytest.mark.parametrize("name", ["ps_torque", "drive_torque", "actuator_force", "actuator_angle"])
def test_quantised_sensor_latency_in_samples(plant_cfg, name):
    p = dataclasses.replace(getattr(plant_cfg.sensors.realistic, name), noise=0.0, bias=0.0)
    s = QuantisedSensor(p, random.Random(5))
    big = 1000 * p.resolution
    y = [s(0.0 if k < 10 else big) for k in range(20)]
    assert next(k for k, v in enumerate(y) if v > 0.5 * big) == 10 + p.latency_samples


def test_ideal_set_is_the_original_gaussian_sequence(plant_cfg):
    cfg = with_sensor_set(plant_cfg, "ideal")
    model = sensor_model(cfg)
    assert isinstance(model, IdealSensors)
    x = SensorSet(0.0, 30.0, 30.0, 20.0, 2.0, 0.01, 100.0, 0.02, 200.0, 17.0, 150.0)
    rng = random.Random(cfg.sensors.seed)
    s = cfg.sensors
    for _ in range(5):
        y = model(x)
        sp = [x.w_ps_rad_s + rng.gauss(0, s.speed_noise_rad_s) for _ in range(1)][0]
        assert y.w_ps_rad_s == sp  # bit for bit: same draws in the same order
        for _k in range(9):
            rng.gauss(0, 1)


def test_named_sets_and_selection(plant_cfg):
    assert SENSOR_SETS == ("realistic", "ideal", "realistic_x3")
    assert plant_cfg.sensors.set == "realistic"  # the default
    assert isinstance(sensor_model(plant_cfg), BenchSensors)
    x3 = sensor_model(with_sensor_set(plant_cfg, "realistic_x3"))
    assert x3.t_d.noise == pytest.approx(3 * plant_cfg.sensors.realistic.drive_torque.noise)
    assert x3.t_d.bias == plant_cfg.sensors.realistic.drive_torque.bias  # biases are not noise


def test_unknown_sensor_set_is_a_config_error():
    import yaml

    from brdct_hil.params import CONFIG_DIR

    data = yaml.safe_load((CONFIG_DIR / "plant.yaml").read_text())
    data["sensors"]["set"] = "perfect"
    with pytest.raises(ConfigError, match=r"sensors\.set.*realistic, ideal, realistic_x3"):
        from_mapping(PlantConfig, data, "plant.yaml")
    data["sensors"]["set"] = "realistic"
    data["sensors"]["realistic"]["ps_speed"]["method"] = "guess"
    with pytest.raises(ConfigError, match=r"ps_speed\.method"):
        from_mapping(PlantConfig, data, "plant.yaml")


#: DBC signal -> (sensor parameter set, operating speed for the period method [rad/s])
_DBC_SENSORS = {
    ("BENCH_SPEED", "PsSpeed"): ("ps_speed", 10.0),
    ("BENCH_SPEED", "Clutch2Speed"): ("clutch_speed", 10.0),
    ("BENCH_STATUS", "Clutch1Speed"): ("clutch_speed", 10.0),
    ("BENCH_SPEED", "WheelSpeed"): ("wheel_speed", 1.0),
    ("BENCH_TORQUE", "PsTorque"): ("ps_torque", None),
    ("BENCH_TORQUE", "DriveTorque"): ("drive_torque", None),
    ("BENCH_ACTUATOR", "Act1Force"): ("actuator_force", None),
    ("BENCH_ACTUATOR", "Act2Force"): ("actuator_force", None),
    ("BENCH_ACTUATOR", "Act1Angle"): ("actuator_angle", None),
    ("BENCH_ACTUATOR", "Act2Angle"): ("actuator_angle", None),
}


@pytest.mark.parametrize("frame,signal", list(_DBC_SENSORS))
def test_dbc_is_not_coarser_than_the_sensor(plant_cfg, frame, signal):
    """DBC scale <= the sensor's own step (speeds: from 10 rad/s on the shafts, 1 rad/s at the wheel)."""
    db = cantools.database.load_file(default_dbc_path())
    scale = db.get_message_by_name(frame).get_signal_by_name(signal).scale
    name, w = _DBC_SENSORS[(frame, signal)]
    p = getattr(plant_cfg.sensors.realistic, name)
    res = EncoderSpeed(p, random.Random(0)).resolution_rad_s(w, DT) if w is not None else p.resolution
    assert scale <= res * (1 + 1e-9), f"{frame}.{signal}: DBC step {scale} coarser than the sensor's {res:.4g}"

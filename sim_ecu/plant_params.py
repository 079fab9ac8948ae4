"""Plant-truth parameter set of the virtual bench (sim-only effects live here).

The truth differs from the controller's nominal model on purpose, so that the observer
has real mismatch to estimate: inertias off by up to 10 %, a friction coefficient that
changes with slip speed and temperature, actuator friction between the force sensor and the
ramp, force lag, command delay, sensor noise, a time-varying road load.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from brdct_hil.errors import ConfigError
from brdct_hil.params import (
    CONFIG_DIR,
    BallRampParams,
    PowertrainParams,
    load_yaml,
    spec,
)


@dataclass(frozen=True)
class FrictionTruth:
    """``mu(w, T) = (mu_base + mu_slip_gain tanh(|w| / w_ref)) (1 + temp_coeff (T - T_ref))``."""

    mu_base: float = spec("positive", within=(0.01, 1.0), why="a clutch friction coefficient")
    mu_slip_gain: float = spec(within=(-1.0, 1.0), why="change of the friction coefficient with slip")
    mu_slip_ref_rad_s: float = spec("positive", within=(1e-3, 1e4), why="a slip speed")
    static_ratio: float = spec("positive", within=(1.0, 3.0), why="static / kinetic friction")  # static / kinetic at zero slip (lock-up holding)
    temp_coeff_per_k: float = spec(within=(-0.1, 0.1), why="relative friction change per kelvin")
    temp_ref_c: float = spec(within=(-50.0, 400.0), why="a clutch temperature")

    def check(self) -> list[tuple[str, str]]:
        if self.static_ratio < 1.0:
            return [("static_ratio", "static friction must be >= kinetic (>= 1)")]
        return []


@dataclass(frozen=True)
class ThermalTruth:
    """Lumped clutch-pack temperature: ``C T' = |T_c slip| - (T - T_amb) / R_th``."""

    heat_capacity_j_k: float = spec("positive", within=(1.0, 1e8), why="a clutch-pack heat capacity")
    thermal_resistance_k_w: float = spec("positive", within=(1e-4, 1e4), why="a thermal resistance")
    initial_temp_c: float = spec(within=(-50.0, 400.0), why="a clutch temperature")
    ambient_c: float = spec(within=(-50.0, 400.0), why="an oil or ambient temperature")


@dataclass(frozen=True)
class ActuatorTruth:
    """Force-controlled actuator: lag, transport delay and the force-sensor error ``d``.

    The force reaching the ramp is the sensor force plus ``d``: friction between the parts
    between sensor and ramp (paper Sec. II-B), a Dahl hysteresis of height ``F_c + k |F|``
    that opposes the force's motion (see :func:`sim_ecu.plant_kernel.update_force`).
    """

    force_lag_s: float = spec("positive", within=(1e-5, 1.0), why="an actuator force-loop time constant")
    command_delay_s: float = spec("nonneg", within=(0.0, 1.0), why="a transport delay (a queue of delay/step samples)")
    sensor_friction_n: float = spec("nonneg", within=(0.0, 1e4), why="a friction force")
    sensor_friction_rel: float = spec("nonneg", within=(0.0, 1.0), why="friction as a fraction of the force")
    friction_presliding_ratio: float = spec("unit")

    def check(self) -> list[tuple[str, str]]:
        if not 0.0 < self.friction_presliding_ratio < 1.0:
            return [("friction_presliding_ratio", "must lie in (0, 1): a passive friction cannot absorb more than the force change")]
        return []


@dataclass(frozen=True)
class PmsmTruth:
    torque_lag_s: float = spec("positive", within=(1e-5, 1.0), why="a PMSM torque-loop time constant")
    command_delay_s: float = spec("nonneg", within=(0.0, 1.0), why="a transport delay (a queue of delay/step samples)")


@dataclass(frozen=True)
class RoadLoadTruth:
    """``T_v(t) = rolling + brake(t)`` with a piecewise-linear brake profile ``[[t_s, nm], ...]``."""

    rolling_nm: float = spec("nonneg", within=(0.0, 1e5), why="a road-load torque")
    aero_nm_s2_rad2: float = spec("nonneg", within=(0.0, 100.0), why="an aerodynamic load coefficient")
    brake_profile: list[list[float]] = spec()

    def check(self) -> list[tuple[str, str]]:
        pts = self.brake_profile
        if not pts or any(len(p) != 2 for p in pts):
            return [("brake_profile", "needs a list of [time_s, torque_nm] pairs")]
        if any(b[0] <= a[0] for a, b in zip(pts, pts[1:])):
            return [("brake_profile", "times must increase")]
        if any(not (0.0 <= t <= 3600.0 and abs(nm) <= 1e5) for t, nm in pts):
            return [("brake_profile", "times within [0, 3600] s and torques within +-1e5 N m (a load module)")]
        return []


@dataclass(frozen=True)
class EncoderParams:
    """Incremental encoder on a shaft and the bench ECU's speed computation (sim_ecu.sensors.EncoderSpeed)."""

    counts_per_rev: int = spec("positive", within=(1, 10_000_000), why="encoders have 1..10^7 edges per revolution")  # edges per revolution after quadrature / interpolation
    edge_error_counts: float = spec("nonneg", within=(0.0, 100.0), why="an edge error is a fraction of a count")  # 1 sigma position error of an edge (graduation + interpolation), in counts
    method: str = spec()  # period (M/T: counts over the time between edges) | count_difference (counts per cycle)
    timer_clock_hz: float = spec("positive", within=(1e3, 1e10), why="an ECU capture timer runs at kHz to GHz")  # capture clock of the edge time stamps (period method)
    scale_error_ppm: float = spec(within=(-1e4, 1e4), why="a crystal is off by tens of ppm, never 1 %")  # the ECU crystal's frequency error: a speed scale error (bias)
    latency_samples: int = spec("nonneg", within=(0, 100), why="a sensor publishes within 0.1 s")  # cycles between measurement and publication

    def check(self) -> list[tuple[str, str]]:
        if self.method not in ENCODER_METHODS:
            return [("method", f"must be one of {', '.join(ENCODER_METHODS)}")]
        return []


ENCODER_METHODS = ("period", "count_difference")


@dataclass(frozen=True)
class AnalogSensorParams:
    """Torque flange, load cell or angle encoder: ``quantise(value + bias + noise)`` then a latency."""

    resolution: float = spec("nonneg", within=(0.0, 1e3), why="a converter step in N m, N or rad")  # converter step (SI unit of the value); 0 = none
    noise: float = spec("nonneg", within=(0.0, 1e4), why="a sensor noise in N m, N or rad")  # 1 sigma
    bias: float = spec(within=(-1e4, 1e4), why="a zero-point error in N m, N or rad")  # offset (zero-point error)
    latency_samples: int = spec("nonneg", within=(0, 100), why="a sensor publishes within 0.1 s")  # cycles between measurement and publication

    def check(self) -> list[tuple[str, str]]:
        if 0.0 < self.resolution < 1e-12:
            return [("resolution", "must be 0 (none) or >= 1e-12 (a converter step)")]
        return []


@dataclass(frozen=True)
class BenchSensorParams:
    """The ``realistic`` set: one hardware class per sensor (values and sources in plant.yaml)."""

    ps_speed: EncoderParams = spec()
    clutch_speed: EncoderParams = spec()  # clutch 1 and clutch 2 shafts (same hardware)
    wheel_speed: EncoderParams = spec()
    ps_torque: AnalogSensorParams = spec()
    drive_torque: AnalogSensorParams = spec()
    actuator_force: AnalogSensorParams = spec()  # both actuators
    actuator_angle: AnalogSensorParams = spec()  # both ramps


@dataclass(frozen=True)
class SensorTruth:
    """The bench's sensors: the named set in use, the ``ideal`` Gaussian figures, the ``realistic`` chain.

    ``ideal``: Gaussian noise (1 sigma) on every value, nothing else. ``realistic``: see
    :mod:`sim_ecu.sensors`; ``realistic_x3`` is ``realistic`` with every noise figure tripled.
    """

    seed: int = spec("nonneg")
    speed_noise_rad_s: float = spec("nonneg", within=(0.0, 100.0), why="a sensor noise")
    torque_noise_nm: float = spec("nonneg", within=(0.0, 1e3), why="a sensor noise")
    angle_noise_rad: float = spec("nonneg", within=(0.0, 1.0), why="a sensor noise")
    force_noise_n: float = spec("nonneg", within=(0.0, 1e4), why="a sensor noise")  # the four noise figures: ideal set
    realistic: BenchSensorParams = spec()
    set: str = spec(default="realistic")  # realistic | ideal | realistic_x3

    def check(self) -> list[tuple[str, str]]:
        from sim_ecu.sensors import SENSOR_SETS

        if self.set not in SENSOR_SETS:
            return [("set", f"must be one of {', '.join(SENSOR_SETS)}")]
        return []


@dataclass(frozen=True)
class PlantConfig:
    """Everything the virtual bench integrates."""

    integration_step_s: float = spec("positive", within=(1e-6, 1e-3), why="1 ms or finer for the clutch stick-slip and force lag; below 1 us a run takes millions of steps")
    initial_clutch1_rpm: float = spec("positive", within=(1.0, 2e4), why="a clutch speed of a car drive")
    duration_s: float = spec("positive", within=(1e-3, 60.0), why="one shift scenario takes about 2.6 s; 60 s bounds a run")
    heartbeat_timeout_s: float = spec("positive", within=(1e-3, 10.0), why="a heartbeat watch of a few controller cycles")
    powertrain: PowertrainParams = spec()
    ballramp: BallRampParams = spec()
    friction: FrictionTruth = spec()
    thermal: ThermalTruth = spec()
    actuator: ActuatorTruth = spec()
    pmsm: PmsmTruth = spec()
    road: RoadLoadTruth = spec()
    sensors: SensorTruth = spec()

    def check(self) -> list[tuple[str, str]]:
        fr = self.friction
        mu_max = (fr.mu_base + abs(fr.mu_slip_gain)) * fr.static_ratio
        return [("ballramp." + k, m) for k, m in self.ballramp.check(mu_max)]


def substeps(period_s: float, step_s: float, what: str = "integration_step_s") -> int:
    """Plant steps of ``step_s`` per ``period_s`` (the controller's sample or the bench's cycle); ConfigError when
    ``step_s`` does not divide it (a review: --step 0.0004 ran at 0.5 ms, the same trace as 0.0005 and 0.0006)."""
    n = max(1, round(period_s / step_s))
    if abs(n * step_s - period_s) > 1e-6 * period_s:
        raise ConfigError(f"{what}: {step_s:g} s does not divide the {period_s:g} s period (nearest: "
                          f"{period_s / n:g} s = {n} steps per period)")  # fmt: skip
    return n


def load_plant(path: str | Path | None = None) -> PlantConfig:
    """Plant truth (default ``config/plant.yaml``)."""
    return load_yaml(PlantConfig, path or CONFIG_DIR / "plant.yaml")

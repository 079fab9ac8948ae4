"""Plant-truth parameter set of the virtual bench (sim-only effects live here).

The truth differs from the controller's nominal model on purpose, so that the observer
has real mismatch to estimate: inertias off by up to 10 %, a friction coefficient that
changes with slip speed and temperature, actuator friction between the force sensor and the
ramp, force lag, command delay, sensor noise, a time-varying road load.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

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

    mu_base: float = spec("positive")
    mu_slip_gain: float = spec()
    mu_slip_ref_rad_s: float = spec("positive")
    static_ratio: float = spec("positive")  # static / kinetic at zero slip (lock-up holding)
    temp_coeff_per_k: float = spec()
    temp_ref_c: float = spec()

    def check(self) -> list[tuple[str, str]]:
        if self.static_ratio < 1.0:
            return [("static_ratio", "static friction must be >= kinetic (>= 1)")]
        return []


@dataclass(frozen=True)
class ThermalTruth:
    """Lumped clutch-pack temperature: ``C T' = |T_c slip| - (T - T_amb) / R_th``."""

    heat_capacity_j_k: float = spec("positive")
    thermal_resistance_k_w: float = spec("positive")
    initial_temp_c: float = spec()
    ambient_c: float = spec()


@dataclass(frozen=True)
class ActuatorTruth:
    """Force-controlled actuator: lag, transport delay and the force-sensor error ``d``.

    The force reaching the ramp is the sensor force plus ``d``: friction between the parts
    between sensor and ramp (paper Sec. II-B), a Dahl hysteresis of height ``F_c + k |F|``
    that opposes the force's motion (see :func:`sim_ecu.plant_kernel.update_force`).
    """

    force_lag_s: float = spec("positive")
    command_delay_s: float = spec("nonneg")
    sensor_friction_n: float = spec("nonneg")
    sensor_friction_rel: float = spec("nonneg")
    friction_presliding_ratio: float = spec("unit")

    def check(self) -> list[tuple[str, str]]:
        if not 0.0 < self.friction_presliding_ratio < 1.0:
            return [("friction_presliding_ratio", "must lie in (0, 1): a passive friction cannot absorb more than the force change")]
        return []


@dataclass(frozen=True)
class PmsmTruth:
    torque_lag_s: float = spec("positive")
    command_delay_s: float = spec("nonneg")


@dataclass(frozen=True)
class RoadLoadTruth:
    """``T_v(t) = rolling + brake(t)`` with a piecewise-linear brake profile ``[[t_s, nm], ...]``."""

    rolling_nm: float = spec("nonneg")
    aero_nm_s2_rad2: float = spec("nonneg")
    brake_profile: list[list[float]] = spec()

    def check(self) -> list[tuple[str, str]]:
        pts = self.brake_profile
        if not pts or any(len(p) != 2 for p in pts):
            return [("brake_profile", "needs a list of [time_s, torque_nm] pairs")]
        if any(b[0] <= a[0] for a, b in zip(pts, pts[1:])):
            return [("brake_profile", "times must increase")]
        return []


@dataclass(frozen=True)
class SensorTruth:
    """Gaussian sensor noise (1 sigma) before the DBC quantisation."""

    seed: int = spec("nonneg")
    speed_noise_rad_s: float = spec("nonneg")
    torque_noise_nm: float = spec("nonneg")
    angle_noise_rad: float = spec("nonneg")
    force_noise_n: float = spec("nonneg")


@dataclass(frozen=True)
class PlantConfig:
    """Everything the virtual bench integrates."""

    integration_step_s: float = spec("positive")
    initial_clutch1_rpm: float = spec("positive")
    duration_s: float = spec("positive")
    heartbeat_timeout_s: float = spec("positive")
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


def load_plant(path: str | Path | None = None) -> PlantConfig:
    """Plant truth (default ``config/plant.yaml``)."""
    return load_yaml(PlantConfig, path or CONFIG_DIR / "plant.yaml")

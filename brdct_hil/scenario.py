"""Scenario files: one shift case as YAML, applied over the default configs.

``brdct-hil simulate --scenario FILE`` and ``brdct-hil softhil --scenario FILE`` read a
:class:`Scenario` (validated like every config: an unknown key, a wrong type or a value out
of range is one :class:`~brdct_hil.errors.ConfigError` naming the file and the key), apply it
to the controller config and the plant truth with :func:`apply_scenario`, and validate the
result again (a brake profile whose times do not increase, say, names the scenario file).

What a scenario may change (every other value stays as in the config files):

* ``operating_point``: the driver's source torque (controller ``shift.t_ps_nm``, the bench
  preloads to it), the shift point (``shift.trigger_clutch1_rpm``), the bench's initial
  clutch-1 speed and the run length (plant ``initial_clutch1_rpm``, ``duration_s``);
* ``load``: the road load of the plant truth (``road.rolling_nm``, ``aero_nm_s2_rad2``,
  ``brake_profile``);
* ``mismatch``: the plant truth against its own defaults: ``inertia_scale`` multiplies the
  three truth inertias ``J_ps``, ``J_eq2``, ``J_v``; ``mu_slip_gain_scale`` the rise of the
  truth friction coefficient with slip (``friction.mu_slip_gain``: 1.2 = a 20 % steeper mu
  curve);
* ``sensor_set``: a name of :data:`SENSOR_SETS` (absent: the plant config's own sensors);
* ``bounds``: changes to the ``--check`` bounds of ``config/metrics.yaml``
  (:class:`brdct_hil.metrics.CheckOverride`).

The controller's nominal model is never changed by a scenario: what differs is the bench.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from brdct_hil.errors import ConfigError
from brdct_hil.metrics import CheckOverride
from brdct_hil.params import ControllerConfig, from_mapping, load_yaml, spec
from sim_ecu.plant_params import PlantConfig
from sim_ecu.sensors import SENSOR_SETS as BENCH_SENSOR_SETS

LOG = logging.getLogger(__name__)

__all__ = ["SENSOR_SETS", "Scenario", "apply_scenario", "load_scenario", "run_scenario_offline", "sensor_set_name"]


def _keep(plant: dict[str, Any]) -> None:
    """The sensor set of the plant config as it is (config/plant.yaml ``sensors.set``)."""


def _select(name: str) -> Callable[[dict[str, Any]], None]:
    def edit(plant: dict[str, Any]) -> None:
        plant["sensors"]["set"] = name

    edit.__doc__ = f"Select the bench's {name!r} sensor set (sim_ecu.sensors)."
    return edit


#: Sensor sets a scenario may name -> an edit of the plant-truth mapping (``dataclasses.asdict``
#: of :class:`~sim_ecu.plant_params.PlantConfig`) that selects the set: the named bench sensor
#: models of :data:`sim_ecu.sensors.SENSOR_SETS`, and ``default`` (the plant config's own set).
SENSOR_SETS: dict[str, Callable[[dict[str, Any]], None]] = {"default": _keep, **{n: _select(n) for n in BENCH_SENSOR_SETS}}


NAME_MAX = 120  # characters of a scenario's name (a table row, a plot title, metrics.json's "scenario")
DESCRIPTION_MAX = 2000


@dataclass(frozen=True)
class OperatingPoint:
    """Where the shift happens; None keeps the config's value."""

    t_ps_nm: float | None = spec(default=None)  # driver-demanded source torque (controller shift.t_ps_nm)
    trigger_clutch1_rpm: float | None = spec("positive", default=None)  # shift point (controller shift)
    initial_clutch1_rpm: float | None = spec("positive", default=None)  # bench start speed (plant)
    duration_s: float | None = spec("positive", default=None)  # run length (plant)


@dataclass(frozen=True)
class LoadProfile:
    """Road load of the bench's load module; None keeps the plant config's value."""

    rolling_nm: float | None = spec("nonneg", default=None)
    aero_nm_s2_rad2: float | None = spec("nonneg", default=None)
    brake_profile: list[list[float]] | None = spec(default=None)  # [[time_s, torque_nm], ...], linear between


@dataclass(frozen=True)
class PlantMismatch:
    """The bench against its own defaults (factors on the plant truth)."""

    inertia_scale: float = spec("positive", default=1.0, within=(0.1, 10.0), why="a factor on the bench's inertias")  # J_ps, J_eq2, J_v of the truth
    mu_slip_gain_scale: float = spec("nonneg", default=1.0, within=(0.0, 5.0), why="a factor on the friction curve's slope")  # friction.mu_slip_gain of the truth


@dataclass(frozen=True)
class Scenario:
    """One scenario file."""

    name: str = spec()
    description: str = spec(default="")
    sensor_set: str | None = spec(default=None)  # None: the plant config's own sensor set
    operating_point: OperatingPoint = spec(default=OperatingPoint())
    load: LoadProfile = spec(default=LoadProfile())
    mismatch: PlantMismatch = spec(default=PlantMismatch())
    bounds: CheckOverride = spec(default=CheckOverride())

    def check(self) -> list[tuple[str, str]]:
        errors = []
        if not self.name.strip():
            errors.append(("name", "must not be empty"))
        # (a review: a 500 000-character name and terminal control codes went raw into the table and metrics.json)
        if len(self.name) > NAME_MAX or not self.name.isprintable():
            errors.append(("name", f"must be printable text of at most {NAME_MAX} characters"))
        if len(self.description) > DESCRIPTION_MAX or not all(c.isprintable() or c in "\n\t" for c in self.description):
            errors.append(("description", f"must be printable text of at most {DESCRIPTION_MAX} characters"))
        if self.sensor_set is not None and self.sensor_set not in SENSOR_SETS:
            errors.append(("sensor_set", f"unknown sensor set {self.sensor_set!r} (known: {', '.join(SENSOR_SETS)})"))
        return errors


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file (one ConfigError naming file and key)."""
    return load_yaml(Scenario, path)


def _set(where: dict[str, Any], key: str, value: Any) -> None:
    if value is not None:
        where[key] = value


def apply_scenario(sc: Scenario, ctrl_cfg: ControllerConfig, plant_cfg: PlantConfig, source: str = "<scenario>") -> tuple[ControllerConfig, PlantConfig]:
    """The controller config and plant truth of ``sc`` (both validated again)."""
    ctrl = dataclasses.asdict(ctrl_cfg)
    plant = dataclasses.asdict(plant_cfg)
    op, load, mm = sc.operating_point, sc.load, sc.mismatch
    _set(ctrl["shift"], "t_ps_nm", op.t_ps_nm)
    _set(ctrl["shift"], "trigger_clutch1_rpm", op.trigger_clutch1_rpm)
    _set(plant, "initial_clutch1_rpm", op.initial_clutch1_rpm)
    _set(plant, "duration_s", op.duration_s)
    for key in ("rolling_nm", "aero_nm_s2_rad2", "brake_profile"):
        _set(plant["road"], key, getattr(load, key))
    for key in ("j_ps_kg_m2", "j_eq2_kg_m2", "j_v_kg_m2"):
        plant["powertrain"][key] *= mm.inertia_scale
    plant["friction"]["mu_slip_gain"] *= mm.mu_slip_gain_scale
    if sc.sensor_set is not None:
        SENSOR_SETS[sc.sensor_set](plant)
    LOG.info("scenario %s (%s) applied", sc.name, source)
    out = []
    for cls, data, what in ((ControllerConfig, ctrl, "controller config"), (PlantConfig, plant, "plant truth")):
        try:
            out.append(from_mapping(cls, data, f"{source} (scenario {sc.name!r} applied to the {what})"))
        except ConfigError as exc:  # a derived key failed: say which of the scenario's own keys led there
            raise ConfigError(f"{exc} [the scenario sets {_set_keys(sc) or 'nothing'}]") from None
    return out[0], out[1]


def _set_keys(sc: Scenario) -> str:
    """The scenario's keys that change a config, ``section.key=value``, for an error on a derived key."""
    parts = []
    for section in ("operating_point", "load", "mismatch"):
        value, default = getattr(sc, section), type(getattr(sc, section))()
        for f in dataclasses.fields(value):
            v = getattr(value, f.name)
            if v is not None and v != getattr(default, f.name):
                parts.append(f"{section}.{f.name}={v!r}" if not isinstance(v, list) else f"{section}.{f.name}")
    if sc.sensor_set is not None:
        parts.append(f"sensor_set={sc.sensor_set}")
    return ", ".join(parts)


def sensor_set_name(plant_cfg: Any, scenario: Scenario | None = None) -> str:
    """The sensor set of a run: the scenario's, else the plant config's own name, else ``default``."""
    if scenario is not None and scenario.sensor_set is not None:
        return scenario.sensor_set
    for holder, attr in ((plant_cfg, "sensor_set"), (getattr(plant_cfg, "sensors", None), "name"), (getattr(plant_cfg, "sensors", None), "set")):
        name = getattr(holder, attr, None)
        if isinstance(name, str) and name:
            return name
    return "default"


def run_scenario_offline(path: str | Path, law: str, *, params: Any = None) -> tuple[Any, dict[str, Any]]:
    """``brdct-hil simulate --scenario PATH --law LAW`` as a function: ``(trace, metrics)``
    over the default controller and plant configs."""
    from brdct_hil.metrics import compute_metrics
    from brdct_hil.params import load_controller
    from brdct_hil.simulate import run_offline
    from sim_ecu.plant_params import load_plant

    sc = load_scenario(path)
    ctrl, plant = apply_scenario(sc, load_controller(), load_plant(), str(path))
    trace = run_offline(ctrl, plant, law=law)
    return trace, compute_metrics(trace.data, ctrl, law, params=params, scenario=sc.name, sensor_set=sensor_set_name(plant, sc),
                                  sensor_tare=trace.tare)  # fmt: skip

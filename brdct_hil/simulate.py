"""Offline closed loop (no bus): the shift controller against the virtual bench's plant truth.

The controller samples the (noisy) sensors every ``sample_time_s``; its commands reach the
plant through a zero-order hold and the plant's own transport delays; the plant integrates
at ``integration_step_s`` in between. The same :class:`~brdct_hil.control.controller.ShiftController`
runs on the bus in ``softhil``/``run``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from brdct_hil.control.controller import ShiftController
from brdct_hil.control.design import FeedbackDesign, cached_design_feedback
from brdct_hil.control.shift import Phase
from brdct_hil.model.ballramp import BallRamp
from brdct_hil.params import ControllerConfig, with_overrides
from sim_ecu.plant import BrdctPlant, PlantCommand, SensorModel, SensorSample, Truth
from sim_ecu.plant_params import PlantConfig, substeps

#: Columns of ``trace.csv`` (SI units; phase as its integer code).
TRACE_COLUMNS = (
    "t_s",
    "phase",
    "w_ps_rad_s",
    "w_c1_rad_s",
    "w_c2_rad_s",
    "w_v_rad_s",
    "slip_rad_s",
    "slip_ref_rad_s",
    "t_d_nm",
    "t_d_ref_nm",
    "t_ps_cmd_nm",
    "t_ps_nm",
    "force1_cmd_n",
    "force1_n",
    "force2_cmd_n",
    "force2_n",
    "theta1_rad",
    "theta2_rad",
    "t_c1_nm",
    "t_c2_nm",
    "t_c2_req_nm",
    "t_v_nm",
    "t_v_hat_nm",
    "d_n",
    "d_hat_n",
    "e_ps_hat_nm",
    "d_sensor_friction_n",
    "mu2",
    "mu_hat",
    "temp2_c",
    "locked2",
)


@dataclass
class Trace:
    """Column store of one run (lists of floats)."""

    columns: tuple[str, ...] = TRACE_COLUMNS
    data: dict[str, list[float]] = field(default_factory=dict)
    #: the controller's first-gear sensor tare (:meth:`brdct_hil.control.tare.SensorTare.report`); None when off
    tare: dict[str, object] | None = None
    #: the controller core's latched fault (``ShiftController.fault``: when, phase, why); None when healthy
    core_fault: str | None = None

    def __post_init__(self) -> None:
        for c in self.columns:
            self.data.setdefault(c, [])

    def append(self, row: dict[str, float]) -> None:
        for c in self.columns:
            self.data[c].append(row[c])

    def extend_rows(self, rows: list[tuple[float, ...]]) -> None:
        """Append rows given as tuples in :attr:`columns` order."""
        for c, values in zip(self.columns, zip(*rows)):
            self.data[c].extend(values)

    def __len__(self) -> int:
        return len(self.data[self.columns[0]])

    def __getitem__(self, name: str) -> list[float]:
        return self.data[name]


def effective_d(nominal: BallRamp, theta2_rad: float, force2_n: float, t_c2_nm: float) -> float:
    """The ``d`` of eq. 16 that the EH-DOB estimates: the force-equivalent gap between the
    true clutch torque and the nominal eq. 15 at the true angle and sensor force.

    It contains the sensor-to-ramp friction and the nominal-vs-truth kinematic mismatch.
    """
    return (nominal.f2(theta2_rad) - t_c2_nm) / nominal.f1(theta2_rad) - force2_n


def trace_values(
    nominal: BallRamp,
    true_s: SensorSample,
    truth: Truth,
    cmd_phase: int,
    cmd: object,
) -> tuple[float, ...]:
    """One trace row (in :data:`TRACE_COLUMNS` order) from the plant's truth and the controller's
    command/telemetry."""
    engaged = nominal.normal_force(true_s.theta2_rad) > 0.0 and not truth.locked2
    return (
        true_s.t_s,
        float(cmd_phase),
        true_s.w_ps_rad_s,
        true_s.w_c1_rad_s,
        true_s.w_c2_rad_s,
        true_s.w_v_rad_s,
        true_s.w_ps_rad_s - true_s.w_c2_rad_s,
        cmd.slip_ref_rad_s,  # type: ignore[attr-defined]
        true_s.t_d_nm,
        cmd.t_d_ref_nm,  # type: ignore[attr-defined]
        cmd.t_ps_nm,  # type: ignore[attr-defined]
        true_s.t_ps_nm,
        cmd.force1_n,  # type: ignore[attr-defined]
        true_s.force1_n,
        cmd.force2_n,  # type: ignore[attr-defined]
        true_s.force2_n,
        true_s.theta1_rad,
        true_s.theta2_rad,
        truth.t_c1_nm,
        truth.t_c2_nm,
        cmd.t_c2_req_nm,  # type: ignore[attr-defined]
        truth.t_v_nm,
        cmd.t_v_hat_nm,  # type: ignore[attr-defined]
        effective_d(nominal, true_s.theta2_rad, true_s.force2_n, truth.t_c2_nm) if engaged else float("nan"),
        cmd.d_hat_n,  # type: ignore[attr-defined]
        cmd.e_ps_hat_nm,  # type: ignore[attr-defined]
        truth.d2_n,
        truth.mu2,
        cmd.mu_hat,  # type: ignore[attr-defined]
        truth.temp2_c,
        1.0 if truth.locked2 else 0.0,
    )


def trace_row(
    nominal: BallRamp,
    true_s: SensorSample,
    truth: Truth,
    cmd_phase: int,
    cmd: object,
) -> dict[str, float]:
    """One trace row as a mapping column -> value (see :func:`trace_values`)."""
    return dict(zip(TRACE_COLUMNS, trace_values(nominal, true_s, truth, cmd_phase, cmd)))


def run_offline(
    ctrl_cfg: ControllerConfig,
    plant_cfg: PlantConfig,
    *,
    law: str | None = None,
    feedback: FeedbackDesign | None = None,
    duration_s: float | None = None,
    integration_step_s: float | None = None,
    progress: object = None,
    compiled: bool | None = None,
) -> Trace:
    """Run the default up-shift offline and return its trace (one row per controller sample).

    ``compiled``: the plant's integration, the bench sensor chain and the estimator's product
    compiled by numba (``None``: when installed; ``False``: the reference path of all three, see
    :class:`~sim_ecu.plant.BrdctPlant`, :class:`~sim_ecu.sensors.BenchSensors`,
    :class:`~brdct_hil.control.estimator.DisturbanceKalman`); the trace is the same either way.
    """
    if law is not None:
        ctrl_cfg = replace(ctrl_cfg, law=law)
    overrides = {"integration_step_s": integration_step_s, "duration_s": duration_s}
    if any(v is not None for v in overrides.values()):
        plant_cfg = with_overrides(plant_cfg, overrides, "run_offline override")
    ctrl = ShiftController(ctrl_cfg, feedback or cached_design_feedback(ctrl_cfg), compiled=compiled)
    plant = BrdctPlant(plant_cfg, compiled=compiled)
    sensors = SensorModel(plant_cfg, compiled=compiled)
    nominal = BallRamp(ctrl_cfg.ballramp)
    shift = ctrl_cfg.shift
    plant.preload(PlantCommand(shift.t_ps_nm, shift.clamp_force_n, shift.open_force_n))
    ctrl.request_shift()
    dt = ctrl_cfg.sample_time_s
    n_sub = substeps(dt, plant_cfg.integration_step_s, "integration_step_s" if integration_step_s is None else "step (--step)")
    plant.dt = dt / n_sub
    steps = int(round(plant_cfg.duration_s / dt))
    trace, rows = Trace(), []
    try:
        _loop(ctrl, plant, sensors, nominal, rows, steps, n_sub, progress)
    finally:
        trace.extend_rows(rows)
        if ctrl.tare is not None:
            trace.tare = ctrl.tare.report()
        trace.core_fault = ctrl.fault
    return trace


def _loop(ctrl: ShiftController, plant: BrdctPlant, sensors: SensorModel, nominal: BallRamp,
          rows: list[tuple[float, ...]], steps: int, n_sub: int, progress: object) -> None:  # fmt: skip
    """The closed loop: sample, control, record a row, hold the command over ``n_sub`` plant steps."""
    isfinite = math.isfinite
    for k in range(steps):
        true_s = plant.sensors()
        cmd = ctrl.step(sensors(true_s))
        rows.append(trace_values(nominal, true_s, plant.truth(), int(cmd.phase), cmd))
        if not (isfinite(cmd.t_ps_nm) and isfinite(cmd.force1_n) and isfinite(cmd.force2_n) and isfinite(true_s.w_ps_rad_s)):
            break
        plant.set_command(PlantCommand(cmd.t_ps_nm, cmd.force1_n, cmd.force2_n))
        plant.advance(n_sub)
        if progress is not None and k % 200 == 0:
            progress(k, steps)  # type: ignore[operator]


def phase_times(trace: Trace) -> dict[Phase, float]:
    """Start time of every phase that occurred."""
    out: dict[Phase, float] = {}
    for t, ph in zip(trace["t_s"], trace["phase"]):
        p = Phase(int(ph))
        out.setdefault(p, t)
    return out

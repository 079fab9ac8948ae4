"""Plant truth of the virtual bench: the full 1->2 BR-DCT powertrain.

Richer than the controller's model (paper eq. 1-3 plus what a bench has):

* power source (PMSM, torque lag) with inertia ``J_ps``;
* both clutches, each with its ball-ramp actuator (quasi-static ramp equilibrium, eq. 4-5
  without plate inertia; the actuator force reaching the ramp differs from the sensor's by
  the friction ``d``), stick/slip with lock-up detection and a static friction margin;
* a friction coefficient that changes with slip speed and clutch temperature;
* output shaft (``J_eq2``), compliant drive shaft (``k_d``, ``c_d``), vehicle ``J_v``;
* road load ``T_v(t)``: rolling + aero + a brake profile (the bench's load module).

Integration: fixed step (default 0.1 ms), Heun's method for the shaft/speeds with the clutch
torques and the lock state frozen over a step, the ramp angles solved each step. The step is
written once, in :mod:`sim_ecu.plant_kernel` (flat state); it runs as plain Python or, with the
extra ``[fast]``, compiled by numba from the same source (offline runs and campaigns).

Sign conventions: clutch ``k`` (ratio ``R_k``) couples ``w_ps`` with ``w_ck = R_k w_out``;
its torque ``T_k`` acts as ``-T_k`` on the source and ``+R_k T_k`` on the output shaft.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim_ecu import plant_kernel as K
from brdct_hil.model.ballramp import BallRamp
from brdct_hil.jit import kernel_for, warm_up
from brdct_hil.model.sensors import SensorSet
from sim_ecu.plant_params import PlantConfig
from sim_ecu.sensors import sensor_model

RPM = 2.0 * math.pi / 60.0


@dataclass(slots=True)
class PlantCommand:
    """What the bench actuators are asked to do (SI)."""

    t_ps_nm: float
    force1_n: float
    force2_n: float


#: What the bench sensors read (before the DBC quantisation): the shared sensor-set record.
SensorSample = SensorSet


@dataclass(slots=True)
class Truth:
    """Internal quantities a bench cannot measure directly (for metrics and plots)."""

    t_s: float
    t_v_nm: float
    t_c1_nm: float
    t_c2_nm: float
    d1_n: float
    d2_n: float
    mu2: float
    temp2_c: float
    locked1: bool
    locked2: bool


class ClutchTruth:
    """One clutch with its ball-ramp actuator: a view of its part of the plant state.

    The physics lives in :mod:`sim_ecu.plant_kernel` (ramp balance of eq. 4-5 without plate
    inertia, Dahl friction between force sensor and ramp, heating); this object reads it.
    """

    def __init__(self, plant: BrdctPlant, k: int) -> None:
        self._plant = plant
        self._b = K.C0 if k == 0 else K.C1
        self.ramp = plant.ramp

    def _get(self, i: int) -> float:
        return float(self._plant.x[self._b + i])

    @property
    def force_sensor_n(self) -> float:
        return self._get(K.FS)

    @property
    def theta(self) -> float:
        return self._get(K.TH)

    @property
    def theta_rate(self) -> float:
        return self._get(K.THR)

    @property
    def d_n(self) -> float:
        return self._get(K.DN)

    @property
    def temp_c(self) -> float:
        return self._get(K.TEMP)

    @property
    def locked(self) -> bool:
        return self._get(K.LOCK) != 0.0

    @property
    def torque_nm(self) -> float:
        return self._get(K.TQ)

    @property
    def ramp_force_n(self) -> float:
        return self.force_sensor_n + self.d_n

    def mu(self, slip_rad_s: float) -> float:
        return K.mu_of(self._plant._snapshot(), self._b, slip_rad_s, self._plant._params)

    def mu_static(self) -> float:
        return self.mu(0.0) * self._plant.cfg.friction.static_ratio


class BrdctPlant:
    """The bench powertrain; ``step()`` advances one integration step.

    ``compiled``: ``True`` runs the integration compiled by numba (the same source,
    :mod:`sim_ecu.plant_kernel`), ``None`` does so when numba is installed and ``BRDCT_HIL_JIT``
    is not 0, ``False`` (the default) runs the reference path. Both give the same trajectory.
    A compiled plant compiles (or loads numba's on-disk cache: ~0.4 s; cold ~4 s) in the
    constructor, so that the first step of a real-time run is not the one that pays for it.
    """

    def __init__(self, cfg: PlantConfig, *, compiled: bool | None = False) -> None:
        self.cfg = cfg
        pw, fr, act, th, road = cfg.powertrain, cfg.friction, cfg.actuator, cfg.thermal, cfg.road
        self.r = (pw.ratio1, pw.ratio2)
        self.k_d = pw.k_d_nm_rad
        params = {
            K.J_PS: pw.j_ps_kg_m2, K.J_OUT: pw.j_eq2_kg_m2, K.J_V: pw.j_v_kg_m2, K.R1: pw.ratio1, K.R2: pw.ratio2,
            K.K_D: pw.k_d_nm_rad, K.C_D: pw.c_d_nm_s_rad, K.PMSM_LAG: cfg.pmsm.torque_lag_s,
            K.FORCE_LAG: act.force_lag_s, K.SF_N: act.sensor_friction_n, K.SF_REL: act.sensor_friction_rel,
            K.PRESLIDE: act.friction_presliding_ratio, K.MU_BASE: fr.mu_base, K.MU_GAIN: fr.mu_slip_gain,
            K.MU_REF: fr.mu_slip_ref_rad_s, K.STATIC_RATIO: fr.static_ratio, K.TEMP_COEFF: fr.temp_coeff_per_k,
            K.TEMP_REF: fr.temp_ref_c, K.HEAT_CAP: th.heat_capacity_j_k, K.THERM_R: th.thermal_resistance_k_w,
            K.AMBIENT: th.ambient_c, K.ROLLING: road.rolling_nm, K.AERO: road.aero_nm_s2_rad2,
        }  # fmt: skip
        self.ramp = BallRamp(cfg.ballramp)
        x = [0.0] * K.N_STATE
        x[K.DT] = cfg.integration_step_s
        # first gear, clutch 1 locked, steady state at the initial speed
        w_ps = cfg.initial_clutch1_rpm * RPM
        x[K.WPS] = w_ps
        x[K.WOUT] = w_ps / self.r[0]
        x[K.WV] = x[K.WOUT]
        for b in (K.C0, K.C1):
            x[b + K.TEMP] = th.initial_temp_c
        x[K.C0 + K.LOCK] = 1.0
        dt = cfg.integration_step_s
        n_force = max(0, round(act.command_delay_s / dt))
        n_tps = max(0, round(cfg.pmsm.command_delay_s / dt))
        brake = [(float(a), float(b)) for a, b in road.brake_profile]
        self._params = [float(params[i]) for i in range(K.N_PARAM)]  # Python floats for the outputs
        self._brake_t, self._brake_nm = [a for a, _ in brake], [b for _, b in brake]
        state = (x, self._params, K.with_end_stops(self.ramp.c), [0.0] * n_tps, [0.0] * n_force, [0.0] * n_force,
                 list(self._brake_t), list(self._brake_nm))  # fmt: skip
        self._kernel = kernel_for("plant", K.compiled, compiled)
        if self._kernel is not None:  # compile (or load numba's cache) now, not in the first step of a run
            trial = [_array(v) for v in state]
            ok = warm_up("plant", self._kernel["advance"], *trial, 0, required=bool(compiled)) and warm_up(
                "plant", self._kernel["clutch_torques"], trial[0], 0.0, trial[1], trial[2], required=bool(compiled)
            )
            if not ok:
                self._kernel = None
        seq = _array if self._kernel is not None else list
        self.x, self.p, self.c, self._qt, self._qf1, self._qf2, self._bt, self._bb = (seq(v) for v in state)
        self._advance = self._kernel["advance"] if self._kernel is not None else K.advance
        self._torques = self._kernel["clutch_torques"] if self._kernel is not None else K.clutch_torques
        self.clutch = (ClutchTruth(self, 0), ClutchTruth(self, 1))
        self._snap: list[float] | None = None
        self.cmd = PlantCommand(0.0, 0.0, 0.0)

    @property
    def compiled(self) -> bool:
        return self._kernel is not None

    # -- state ----------------------------------------------------------------------------------
    def _get(self, i: int) -> float:
        return float(self.x[i])

    @property
    def dt(self) -> float:
        """Integration step [s]."""
        return self._get(K.DT)

    @dt.setter
    def dt(self, value: float) -> None:
        self.x[K.DT] = float(value)
        self._snap = None
    t = property(lambda self: self._get(K.T), doc="plant time [s]")
    t_ps = property(lambda self: self._get(K.TPS), doc="power-source torque [N m]")
    w_ps = property(lambda self: self._get(K.WPS), doc="power-source speed [rad/s]")
    w_out = property(lambda self: self._get(K.WOUT), doc="output-shaft speed [rad/s]")
    w_v = property(lambda self: self._get(K.WV), doc="vehicle (wheel) speed [rad/s]")
    twist = property(lambda self: self._get(K.TWIST), doc="drive-shaft twist [rad]")

    # -- inputs ---------------------------------------------------------------------------------
    def set_command(self, cmd: PlantCommand) -> None:
        """Latch new actuator commands (zero-order hold); delays are applied per step."""
        self.cmd = cmd
        self._snap = None
        x = self.x
        x[K.CMD_TPS], x[K.CMD_F1], x[K.CMD_F2] = cmd.t_ps_nm, cmd.force1_n, cmd.force2_n

    def preload(self, cmd: PlantCommand) -> None:
        """Start with the actuators settled at ``cmd`` (no lag transient at t = 0)."""
        self.set_command(cmd)
        x = self.x
        x[K.TPS] = cmd.t_ps_nm
        for i in range(len(self._qt)):
            self._qt[i] = cmd.t_ps_nm
        for i in range(len(self._qf1)):
            self._qf1[i], self._qf2[i] = cmd.force1_n, cmd.force2_n
        x[K.C0 + K.FS], x[K.C1 + K.FS] = cmd.force1_n, cmd.force2_n
        # settle the twist to carry the first-gear drive torque
        tv = self.road_load(0.0, self.w_v)
        td = self._steady_td(cmd.t_ps_nm, tv, self.r[0])
        x[K.TWIST] = td / self.k_d
        for _ in range(3):
            self._torques(x, tv, self.p, self.c)
        self._snap = None

    def _steady_td(self, t_ps: float, t_v: float, ratio: float) -> float:
        pw = self.cfg.powertrain
        j_tot = pw.j_v_kg_m2 + pw.j_eq2_kg_m2 + pw.j_ps_kg_m2 * ratio * ratio
        return t_v + pw.j_v_kg_m2 * (ratio * t_ps - t_v) / j_tot

    def road_load(self, t: float, w_v: float) -> float:
        """``T_v(t)`` [N m]: rolling resistance + aero + brake profile."""
        return K.road_load(t, w_v, self._brake_t, self._brake_nm, self._params)

    # -- dynamics -------------------------------------------------------------------------------
    def drive_torque(self, twist: float, w_out: float, w_v: float) -> float:
        return K.drive_torque(twist, w_out, w_v, self._params)

    def step(self) -> None:
        """Advance one integration step ``dt`` (the outputs follow when they are read)."""
        if self._kernel is None:
            K.step(self.x, self.p, self.c, self._qt, self._qf1, self._qf2, self._bt, self._bb)
            self._snap = None
        else:
            self.advance(1)

    def advance(self, n: int) -> None:
        """Advance ``n`` integration steps under the latched command (one call into the kernel)."""
        self._advance(self.x, self.p, self.c, self._qt, self._qf1, self._qf2, self._bt, self._bb, n)
        self._snap = self.x.tolist() if self._kernel is not None else self.x  # outputs are fresh

    # -- outputs --------------------------------------------------------------------------------
    def _snapshot(self) -> list[float]:
        """The state and its outputs as Python floats (one conversion per step, not per field)."""
        snap = self._snap
        if snap is None:
            K.outputs(self.x, self.p, self._bt, self._bb)
            snap = self._snap = self.x.tolist() if self._kernel is not None else self.x
        return snap

    def sensors(self) -> SensorSample:
        """Noise-free sensor readings (noise is added by the bench's sensor model)."""
        x = self._snapshot()
        r1, r2 = self.r
        w_out = x[K.WOUT]
        return SensorSample(  # positional, in the field order (t_s, w_ps, w_c1, w_c2, w_v, theta1, force1, theta2, force2, t_ps, t_d)
            x[K.T], x[K.WPS], r1 * w_out, r2 * w_out, x[K.WV], x[K.C0 + K.TH], x[K.C0 + K.FS],
            x[K.C1 + K.TH], x[K.C1 + K.FS], x[K.TPS], x[K.OUT_TD],
        )  # fmt: skip

    def truth(self) -> Truth:
        x = self._snapshot()
        return Truth(  # positional, in the field order (t_s, t_v, t_c1, t_c2, d1, d2, mu2, temp2, locked1, locked2)
            x[K.T], x[K.OUT_TV], x[K.C0 + K.TQ], x[K.C1 + K.TQ], x[K.C0 + K.DN], x[K.C1 + K.DN], x[K.OUT_MU2],
            x[K.C1 + K.TEMP], x[K.C0 + K.LOCK] != 0.0, x[K.C1 + K.LOCK] != 0.0,
        )  # fmt: skip


def _array(values: list[float]):  # type: ignore[no-untyped-def]
    import numpy as np

    return np.array(values, dtype=np.float64)


#: The bench's sensor chain for a plant config (its ``sensors.set``): see :mod:`sim_ecu.sensors`.
SensorModel = sensor_model

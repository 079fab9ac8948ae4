"""Frozen copy of the offline shift as it was before the compiled plant (benchmark baseline).

``benchmarks/campaign.py`` measures the speed-up of today's :func:`brdct_hil.simulate.run_offline`
against this copy in the same process and load: the plant truth stepped in Python
(``ClutchTruth``/``BrdctPlant`` with the ``BallRamp`` methods of that version), ten 0.1 ms plant
steps per 1 ms controller sample, one dict row per sample and the loop-shaping design synthesised
for every shift. Do not edit: it is the yardstick, not the model (``tests/test_plant_kernel.py``
checks that today's plant still reproduces its trajectory bit for bit). The sensor chain is
frozen beside it (``benchmarks/frozen_sensors.py``, since the sensor kernel); the controller is
today's on its reference path (``compiled=False``: plain Python, as every controller was when the
campaign issue was filed), so the yardstick does not move with the compiled controller sample
(``brdct_hil.control.core_kernel``); a faster reference controller still shortens it.
"""

# ruff: noqa
from __future__ import annotations

import math
from collections import deque
from dataclasses import replace

from brdct_hil.control.controller import ShiftController
from brdct_hil.control.design import FeedbackDesign
from brdct_hil.params import BallRampParams, ControllerConfig
from brdct_hil.simulate import Trace, effective_d
from sim_ecu.plant import PlantCommand, SensorSample, Truth
from sim_ecu.plant_params import PlantConfig

from frozen_sensors import sensor_model as SensorModel  # the sensor chain frozen with it (benchmarks/)

RPM = 2.0 * math.pi / 60.0


class BallRamp:
    """Kinematics of one clutch actuator (eq. 6-19) with precomputed constants."""

    __slots__ = (
        "p",
        "n",
        "r_c",
        "r_a",
        "r_s",
        "rbt",
        "mu_l",
        "a0",
        "a_slope",
        "b",
        "af",
        "bf",
        "fs0",
        "ks",
        "beta0",
        "kbeta",
        "theta_touch",
        "theta_max",
        "k1",
        "k2",
    )

    def __init__(self, p: BallRampParams) -> None:
        self.p = p
        self.n = float(p.surfaces)
        self.r_c = p.r_c_m
        self.r_a = p.r_a_m
        self.r_s = p.r_s_m
        self.rbt = p.r_b_m * math.tan(p.ramp_angle_rad)  # R_b tan(alpha) [m]
        self.mu_l = p.mu_lever
        self.a0 = p.lever_a_m
        self.a_slope = p.lever_a_slope_m_rad
        self.b = p.lever_b_m
        self.af = p.lever_af_m
        self.bf = p.lever_bf_m
        self.fs0 = p.spring_preload_n
        self.ks = p.spring_rate_n_rad
        self.beta0 = math.radians(p.spring_angle0_deg)
        self.kbeta = p.spring_angle_slope
        self.theta_touch = p.theta_touch_rad
        self.theta_max = p.theta_max_rad
        self.k1 = p.disk_k1_n_m
        self.k2 = p.disk_k2_n_m2

    # -- lever (eq. 10-11) ----------------------------------------------------------------
    def lever_arm_a(self, theta: float) -> float:
        """Moment arm ``a`` of the release-bearing force; the lever turns with the ramp."""
        return self.a0 + self.a_slope * theta

    def lever_ratio(self, theta: float) -> float:
        """``L(theta)``: actuator rotational force per actuator force, eq. 11."""
        a, mu = self.lever_arm_a(theta), self.mu_l
        return (mu * mu * self.af + a + mu * (self.b - self.bf)) / (
            mu * mu * self.bf + self.b + mu * (self.af - a)
        )

    def release_bearing_ratio(self, theta: float) -> float:
        """``T_r^a(theta) = F_a / F_r``, eq. 10."""
        a, mu = self.lever_arm_a(theta), self.mu_l
        return 1.0 + mu * (mu * self.bf - a) / (mu * self.af + self.b)

    # -- return spring and disk compression (pre-defined kinematics) ---------------------
    def spring_force(self, theta: float) -> float:
        """Return spring force ``F_s(theta)`` [N]."""
        return self.fs0 + self.ks * theta

    def spring_angle(self, theta: float) -> float:
        """Return spring angle ``beta(theta)`` [rad]."""
        return self.beta0 + self.kbeta * theta

    def plate_travel(self, theta: float) -> float:
        """Pressure plate displacement ``x_p = R_b theta tan(alpha)``, eq. 8 [m]."""
        return self.rbt * theta

    def normal_force(self, theta: float) -> float:
        """Disk normal force ``N(theta)`` [N]: 0 before the touch point."""
        delta = self.rbt * (theta - self.theta_touch)
        if delta <= 0.0:
            return 0.0
        return delta * (self.k1 + self.k2 * delta)

    def normal_force_slope(self, theta: float) -> float:
        """``dN/dtheta`` [N/rad]."""
        delta = self.rbt * (theta - self.theta_touch)
        if delta <= 0.0:
            return 0.0
        return self.rbt * (self.k1 + 2.0 * self.k2 * delta)

    def angle_for_normal_force(self, normal_n: float) -> float:
        """Inverse of :meth:`normal_force` for ``N > 0`` (touch point for ``N <= 0``)."""
        if normal_n <= 0.0:
            return self.theta_touch
        if self.k2 > 0.0:
            delta = (-self.k1 + math.sqrt(self.k1 * self.k1 + 4.0 * self.k2 * normal_n)) / (
                2.0 * self.k2
            )
        else:
            delta = normal_n / self.k1
        return self.theta_touch + delta / self.rbt

    # -- torque relations (eq. 15, 18, 19) -------------------------------------------------
    def g_force(self, theta: float) -> float:
        """``L R_a + R_b tan(alpha)`` [m]: the actuator-force lever of eq. 15."""
        return self.lever_ratio(theta) * self.r_a + self.rbt

    def g_spring(self, theta: float) -> float:
        """``R_s sin(beta) + R_b cos(beta) tan(alpha)`` [m]: the spring lever of eq. 15."""
        beta = self.spring_angle(theta)
        return self.r_s * math.sin(beta) + self.rbt * math.cos(beta)

    def f1(self, theta: float) -> float:
        """``f1(theta)`` of eq. 18 [m] (generalised to ``surfaces`` interfaces)."""
        return self.n * self.g_force(theta)

    def f2(self, theta: float) -> float:
        """``f2(theta)`` of eq. 19 [N m]."""
        return self.n * (
            self.spring_force(theta) * self.g_spring(theta) + self.rbt * self.normal_force(theta)
        )

    def clutch_torque(self, theta: float, force_n: float) -> float:
        """Clutch torque from angle and actuator force, eq. 15/18-19: ``f2 - f1 F_a``."""
        return self.f2(theta) - self.f1(theta) * force_n

    def friction_coefficient(self, theta: float, force_n: float) -> float | None:
        """Friction coefficient from the measured angle and force, eq. 14.

        ``mu = T_c / (surfaces R_c N)`` with ``T_c`` from eq. 15; ``None`` where the clutch
        is open (``N = 0``) and the relation says nothing.
        """
        normal = self.normal_force(theta)
        if normal <= 1.0:
            return None
        return self.clutch_torque(theta, force_n) / (self.n * self.r_c * normal)

    def equilibrium_force(self, theta: float, mu: float) -> float:
        """Actuator force that holds the ramp at ``theta`` while slipping with ``mu``, eq. 13.

        ``F_a (L R_a + R_b tan a) = N (R_b tan a - mu R_c) + F_s (R_s sin b + R_b cos b tan a)``.
        """
        return (
            self.normal_force(theta) * (self.rbt - mu * self.r_c)
            + self.spring_force(theta) * self.g_spring(theta)
        ) / self.g_force(theta)

    def force_for_torque(self, torque_nm: float, mu: float) -> float:
        """Actuator force whose equilibrium gives clutch torque ``torque_nm`` (eq. 7, 13, 15).

        The target angle ``theta*`` follows from ``T = surfaces mu R_c N(theta*)`` (eq. 7) and
        the force from eq. 15 evaluated there: ``F_a = (f2(theta*) - T) / f1(theta*)``. At a
        fixed *measured* angle eq. 15 has the opposite slope (``dT/dF_a = -f1``): inverting it
        there makes the quasi-static ramp run away, so the law inverts at the target angle.
        """
        if torque_nm <= 0.0:
            torque_nm = 0.0
        theta = self.angle_for_normal_force(torque_nm / (self.n * mu * self.r_c))
        return (self.f2(theta) - torque_nm) / self.f1(theta)

    def torque_capacity(self, theta: float, mu: float) -> float:
        """Slipping clutch torque ``surfaces mu R_c N(theta)`` (eq. 7) [N m]."""
        return self.n * mu * self.r_c * self.normal_force(theta)

    def self_energising_margin(self, mu: float) -> float:
        """``R_b tan(a) - mu R_c`` [m]; must stay > 0 or the ramp self-locks."""
        return self.rbt - mu * self.r_c


class ClutchTruth:
    """One clutch with its ball-ramp actuator (truth kinematics)."""

    def __init__(self, ramp: BallRamp, cfg: PlantConfig) -> None:
        self.ramp = ramp
        self.fr = cfg.friction
        self.act = cfg.actuator
        self.th = cfg.thermal
        self.force_sensor_n = 0.0
        self.theta = 0.0
        self.theta_rate = 0.0
        self.d_n = 0.0
        self.temp_c = cfg.thermal.initial_temp_c
        self.locked = False
        self.torque_nm = 0.0

    def mu(self, slip_rad_s: float) -> float:
        fr = self.fr
        base = fr.mu_base + fr.mu_slip_gain * math.tanh(abs(slip_rad_s) / fr.mu_slip_ref_rad_s)
        return base * (1.0 + fr.temp_coeff_per_k * (self.temp_c - fr.temp_ref_c))

    def mu_static(self) -> float:
        return self.mu(0.0) * self.fr.static_ratio

    def update_force(self, command_n: float, dt: float) -> None:
        """Force loop lag and the sensor-to-ramp friction ``d`` (Dahl hysteresis).

        The parts between sensor and ramp slide when the applied force changes (the
        quasi-static plate follows the force). Their friction ``d`` follows a Dahl model in
        the force domain: with sliding level ``F_c = F_c0 + k |F|`` and presliding ratio
        ``kappa`` (0 < kappa < 1), ``dd/dF = -kappa (1 + d sgn(F') / F_c) / 2 * 2 sgn(F')``, i.e. right
        after a reversal a force change ``dF`` moves ``d`` by ``-kappa dF`` and the friction
        then saturates exponentially at ``-F_c sgn(F')``. ``kappa < 1`` keeps it passive: the
        force reaching the ramp never falls while the applied force rises (``kappa = 1`` is
        pure stick). Using the force state (not the angle, which itself depends on ``d``)
        avoids an algebraic loop.
        """
        a = self.act
        step = (command_n - self.force_sensor_n) * (1.0 - math.exp(-dt / a.force_lag_s))
        self.force_sensor_n += step
        f_c = a.sensor_friction_n + a.sensor_friction_rel * abs(self.force_sensor_n)
        if step != 0.0 and f_c > 0.0:
            target = -f_c if step > 0.0 else f_c
            frac = 1.0 - math.exp(-abs(step) * a.friction_presliding_ratio / (2.0 * f_c))
            self.d_n += (target - self.d_n) * frac

    @property
    def ramp_force_n(self) -> float:
        return self.force_sensor_n + self.d_n

    def _residual(self, theta: float, force: float, torque_per_surface: float | None, s_mu: float) -> float:
        """Static balance of eq. 4-5 (inertia dropped), per interface.

        ``F (L R_a + R_b tan a) - F_s g_s - N R_b tan a + T/n``, where ``T/n = s mu R_c N`` when
        slipping (``s`` the slip sign) or the transmitted torque when locked.
        """
        r = self.ramp
        n = r.normal_force(theta)
        t = s_mu * r.r_c * n if torque_per_surface is None else torque_per_surface
        return force * r.g_force(theta) - r.spring_force(theta) * r.g_spring(theta) - n * r.rbt + t

    def solve_angle(self, force: float, torque_per_surface: float | None, s_mu: float) -> float:
        """Ramp angle of the static balance: safeguarded Newton from the previous angle."""
        r = self.ramp
        lo, hi = 0.0, r.theta_max
        f_lo = self._residual(lo, force, torque_per_surface, s_mu)
        if f_lo <= 0.0:
            return 0.0  # actuator cannot overcome the return spring preload: end stop
        if self._residual(hi, force, torque_per_surface, s_mu) >= 0.0:
            return hi  # against the end stop (a commanded force the disk cannot take)
        x = min(max(self.theta, lo), hi)
        h = 1e-7
        for _ in range(60):
            fx = self._residual(x, force, torque_per_surface, s_mu)
            if abs(fx) < 1e-9:
                return x
            if fx > 0.0:
                lo = x
            else:
                hi = x
            dfx = (self._residual(x + h, force, torque_per_surface, s_mu) - fx) / h
            xn = x - fx / dfx if dfx < 0.0 else 0.5 * (lo + hi)
            if not lo < xn < hi:
                xn = 0.5 * (lo + hi)
            if hi - lo < 1e-12:
                return xn
            x = xn
        return x

    def set_angle(self, theta: float, dt: float) -> None:
        self.theta_rate = (theta - self.theta) / dt
        self.theta = theta

    def slipping_torque(self, slip_rad_s: float, dt: float) -> float:
        """Solve the ramp and return the kinetic friction torque (sign of the slip)."""
        s = 1.0 if slip_rad_s >= 0.0 else -1.0
        mu = self.mu(slip_rad_s)
        theta = self.solve_angle(self.ramp_force_n, None, s * mu)
        self.set_angle(theta, dt)
        return s * self.ramp.torque_capacity(theta, mu)

    def locked_angle(self, torque_nm: float, dt: float) -> float:
        """Ramp angle while locked and transmitting ``torque_nm``; returns the static capacity."""
        theta = self.solve_angle(self.ramp_force_n, torque_nm / self.ramp.n, 0.0)
        self.set_angle(theta, dt)
        return self.ramp.torque_capacity(theta, self.mu_static())

    def heat(self, slip_rad_s: float, dt: float) -> None:
        th = self.th
        power = abs(self.torque_nm * slip_rad_s)
        self.temp_c += dt * (power - (self.temp_c - th.ambient_c) / th.thermal_resistance_k_w) / th.heat_capacity_j_k


class BrdctPlant:
    """The bench powertrain; ``step()`` advances one integration step."""

    def __init__(self, cfg: PlantConfig) -> None:
        self.cfg = cfg
        p = cfg.powertrain
        self.dt = cfg.integration_step_s
        self.j_ps, self.j_out, self.j_v = p.j_ps_kg_m2, p.j_eq2_kg_m2, p.j_v_kg_m2
        self.r = (p.ratio1, p.ratio2)
        self.k_d, self.c_d = p.k_d_nm_rad, p.c_d_nm_s_rad
        self.clutch = (ClutchTruth(BallRamp(cfg.ballramp), cfg), ClutchTruth(BallRamp(cfg.ballramp), cfg))
        self.t = 0.0
        self.t_ps = 0.0
        self.cmd = PlantCommand(0.0, 0.0, 0.0)
        n_force = max(0, round(cfg.actuator.command_delay_s / self.dt))
        n_tps = max(0, round(cfg.pmsm.command_delay_s / self.dt))
        self._force_queue: deque[tuple[float, float]] = deque([(0.0, 0.0)] * n_force)
        self._tps_queue: deque[float] = deque([0.0] * n_tps)
        self._brake = [(float(a), float(b)) for a, b in cfg.road.brake_profile]
        # first gear, clutch 1 locked, steady state at the initial speed
        w_ps = cfg.initial_clutch1_rpm * RPM
        self.w_ps = w_ps
        self.w_out = w_ps / self.r[0]
        self.w_v = self.w_out
        self.twist = 0.0
        self.clutch[0].locked = True
        self._last_tc = [0.0, 0.0]

    # -- inputs ---------------------------------------------------------------------------------
    def set_command(self, cmd: PlantCommand) -> None:
        """Latch new actuator commands (zero-order hold); delays are applied per step."""
        self.cmd = cmd

    def preload(self, cmd: PlantCommand) -> None:
        """Start with the actuators settled at ``cmd`` (no lag transient at t = 0)."""
        self.cmd = cmd
        self.t_ps = cmd.t_ps_nm
        self._tps_queue = deque([cmd.t_ps_nm] * len(self._tps_queue))
        self._force_queue = deque([(cmd.force1_n, cmd.force2_n)] * len(self._force_queue))
        for c, f in zip(self.clutch, (cmd.force1_n, cmd.force2_n)):
            c.force_sensor_n = f
        # settle the twist to carry the first-gear drive torque
        tv = self.road_load(0.0, self.w_v)
        td = self._steady_td(cmd.t_ps_nm, tv, self.r[0])
        self.twist = td / self.k_d
        for _ in range(3):
            self._clutch_torques(tv)

    def _steady_td(self, t_ps: float, t_v: float, ratio: float) -> float:
        j_tot = self.j_v + self.j_out + self.j_ps * ratio * ratio
        return t_v + self.j_v * (ratio * t_ps - t_v) / j_tot

    def road_load(self, t: float, w_v: float) -> float:
        """``T_v(t)`` [N m]: rolling resistance + aero + brake profile."""
        pts = self._brake
        if t <= pts[0][0]:
            brake = pts[0][1]
        elif t >= pts[-1][0]:
            brake = pts[-1][1]
        else:
            brake = pts[-1][1]
            for (t0, b0), (t1, b1) in zip(pts, pts[1:]):
                if t0 <= t <= t1:
                    brake = b0 + (b1 - b0) * (t - t0) / (t1 - t0)
                    break
        sign = 1.0 if w_v > 0.0 else 0.0
        road = self.cfg.road
        return sign * (road.rolling_nm + brake + road.aero_nm_s2_rad2 * w_v * w_v)

    # -- dynamics -------------------------------------------------------------------------------
    def drive_torque(self, twist: float, w_out: float, w_v: float) -> float:
        return self.k_d * twist + self.c_d * (w_out - w_v)

    def _accel(self, w_ps: float, w_out: float, w_v: float, twist: float, tc: list[float], t_v: float, locked: int) -> tuple[float, float, float, float, float]:
        """Derivatives ``(w_ps', w_out', w_v', twist')`` and the locked clutch's torque."""
        t_d = self.drive_torque(twist, w_out, w_v)
        r1, r2 = self.r
        t_lock = 0.0
        if locked < 0:
            dw_ps = (self.t_ps - tc[0] - tc[1]) / self.j_ps
            dw_out = (r1 * tc[0] + r2 * tc[1] - t_d) / self.j_out
        else:
            rk = self.r[locked]
            j = 1 - locked
            rj, tj = self.r[j], tc[j]
            dw_out = (rk * self.t_ps - rk * tj + rj * tj - t_d) / (self.j_ps * rk * rk + self.j_out)
            dw_ps = rk * dw_out
            t_lock = self.t_ps - tj - self.j_ps * dw_ps
        dw_v = (t_d - t_v) / self.j_v
        return dw_ps, dw_out, dw_v, w_out - w_v, t_lock

    def _locked_index(self) -> int:
        for k in (0, 1):
            if self.clutch[k].locked:
                return k
        return -1

    def _clutch_torques(self, t_v: float) -> tuple[list[float], int]:
        """Clutch torques for this step: slipping ones from the ramp, a locked one from dynamics."""
        dt = self.dt
        tc = [0.0, 0.0]
        locked = self._locked_index()
        for k in (0, 1):
            c = self.clutch[k]
            if not c.locked:
                slip = self.w_ps - self.r[k] * self.w_out
                tc[k] = c.slipping_torque(slip, dt)
        if locked >= 0:
            c = self.clutch[locked]
            *_, t_lock = self._accel(self.w_ps, self.w_out, self.w_v, self.twist, tc, t_v, locked)
            cap = c.locked_angle(t_lock, dt)
            if abs(t_lock) > cap:
                c.locked = False  # break-away: slips from the next step on
                slip = self.w_ps - self.r[locked] * self.w_out
                tc[locked] = math.copysign(c.ramp.torque_capacity(c.theta, c.mu(0.0)), t_lock if slip == 0.0 else slip)
                locked = -1
            else:
                tc[locked] = t_lock
        for k in (0, 1):
            self.clutch[k].torque_nm = tc[k]
        return tc, locked

    def step(self) -> None:
        """Advance one integration step ``dt``."""
        dt = self.dt
        cmd = self.cmd
        tps_cmd = _delayed(self._tps_queue, cmd.t_ps_nm)
        f_cmd = _delayed(self._force_queue, (cmd.force1_n, cmd.force2_n))
        lag = self.cfg.pmsm.torque_lag_s
        self.t_ps += (tps_cmd - self.t_ps) * (1.0 - math.exp(-dt / lag))
        for c, f in zip(self.clutch, f_cmd):
            c.update_force(f, dt)
        t_v = self.road_load(self.t, self.w_v)
        tc, locked = self._clutch_torques(t_v)
        s0 = (self.w_ps, self.w_out, self.w_v, self.twist)
        k1 = self._accel(*s0, tc, t_v, locked)
        s1 = tuple(v + dt * d for v, d in zip(s0, k1[:4]))
        k2 = self._accel(*s1, tc, t_v, locked)
        new = [v + 0.5 * dt * (a + b) for v, a, b in zip(s0, k1[:4], k2[:4])]
        if locked >= 0:
            new[0] = self.r[locked] * new[1]
        slips_before = [s0[0] - self.r[k] * s0[1] for k in (0, 1)]
        self.w_ps, self.w_out, self.w_v, self.twist = new
        for k in (0, 1):
            c = self.clutch[k]
            c.heat(slips_before[k], dt)
            if c.locked or locked >= 0:
                continue
            slip_after = self.w_ps - self.r[k] * self.w_out
            if slips_before[k] == 0.0 or slip_after * slips_before[k] <= 0.0:
                self._try_lock(k, t_v)
        self.t += dt

    def _try_lock(self, k: int, t_v: float) -> None:
        """Slip crossed zero: lock if the static capacity holds the torque lock-up needs."""
        rk = self.r[k]
        # momentum-conserving merge of the source and output inertias
        h = self.j_ps * self.w_ps * rk + self.j_out * self.w_out
        w_out = h / (self.j_ps * rk * rk + self.j_out)
        tc = [self.clutch[0].torque_nm, self.clutch[1].torque_nm]
        tc[k] = 0.0
        *_, t_lock = self._accel(rk * w_out, w_out, self.w_v, self.twist, tc, t_v, k)
        c = self.clutch[k]
        cap = c.ramp.torque_capacity(c.theta, c.mu_static())
        if abs(t_lock) <= cap:
            c.locked = True
            self.w_out = w_out
            self.w_ps = rk * w_out

    # -- outputs --------------------------------------------------------------------------------
    def sensors(self) -> SensorSample:
        """Noise-free sensor readings (noise is added by the bench's sensor model)."""
        r1, r2 = self.r
        c1, c2 = self.clutch
        return SensorSample(
            t_s=self.t,
            w_ps_rad_s=self.w_ps,
            w_c1_rad_s=r1 * self.w_out,
            w_c2_rad_s=r2 * self.w_out,
            w_v_rad_s=self.w_v,
            theta1_rad=c1.theta,
            force1_n=c1.force_sensor_n,
            theta2_rad=c2.theta,
            force2_n=c2.force_sensor_n,
            t_ps_nm=self.t_ps,
            t_d_nm=self.drive_torque(self.twist, self.w_out, self.w_v),
        )

    def truth(self) -> Truth:
        c1, c2 = self.clutch
        slip2 = self.w_ps - self.r[1] * self.w_out
        return Truth(
            t_s=self.t,
            t_v_nm=self.road_load(self.t, self.w_v),
            t_c1_nm=c1.torque_nm,
            t_c2_nm=c2.torque_nm,
            d1_n=c1.d_n,
            d2_n=c2.d_n,
            mu2=c2.mu(slip2),
            temp2_c=c2.temp_c,
            locked1=c1.locked,
            locked2=c2.locked,
        )


def _delayed(queue: deque, value):  # type: ignore[no-untyped-def]
    """Transport delay of ``len(queue)`` steps (none for an empty queue)."""
    if not queue:
        return value
    queue.append(value)
    return queue.popleft()


def trace_row(
    nominal: BallRamp,
    true_s: SensorSample,
    truth: Truth,
    cmd_phase: int,
    cmd: object,
) -> dict[str, float]:
    """One trace row from the plant's truth and the controller's command/telemetry."""
    engaged = nominal.normal_force(true_s.theta2_rad) > 0.0 and not truth.locked2
    return {
        "t_s": true_s.t_s,
        "phase": float(cmd_phase),
        "w_ps_rad_s": true_s.w_ps_rad_s,
        "w_c1_rad_s": true_s.w_c1_rad_s,
        "w_c2_rad_s": true_s.w_c2_rad_s,
        "w_v_rad_s": true_s.w_v_rad_s,
        "slip_rad_s": true_s.w_ps_rad_s - true_s.w_c2_rad_s,
        "slip_ref_rad_s": cmd.slip_ref_rad_s,  # type: ignore[attr-defined]
        "t_d_nm": true_s.t_d_nm,
        "t_d_ref_nm": cmd.t_d_ref_nm,  # type: ignore[attr-defined]
        "t_ps_cmd_nm": cmd.t_ps_nm,  # type: ignore[attr-defined]
        "t_ps_nm": true_s.t_ps_nm,
        "force1_cmd_n": cmd.force1_n,  # type: ignore[attr-defined]
        "force1_n": true_s.force1_n,
        "force2_cmd_n": cmd.force2_n,  # type: ignore[attr-defined]
        "force2_n": true_s.force2_n,
        "theta1_rad": true_s.theta1_rad,
        "theta2_rad": true_s.theta2_rad,
        "t_c1_nm": truth.t_c1_nm,
        "t_c2_nm": truth.t_c2_nm,
        "t_c2_req_nm": cmd.t_c2_req_nm,  # type: ignore[attr-defined]
        "t_v_nm": truth.t_v_nm,
        "t_v_hat_nm": cmd.t_v_hat_nm,  # type: ignore[attr-defined]
        "d_n": effective_d(nominal, true_s.theta2_rad, true_s.force2_n, truth.t_c2_nm) if engaged else float("nan"),
        "d_hat_n": cmd.d_hat_n,  # type: ignore[attr-defined]
        "e_ps_hat_nm": cmd.e_ps_hat_nm,  # type: ignore[attr-defined]  # (added: today's Trace has the controller's column)
        "d_sensor_friction_n": truth.d2_n,
        "mu2": truth.mu2,
        "mu_hat": cmd.mu_hat,  # type: ignore[attr-defined]
        "temp2_c": truth.temp2_c,
        "locked2": 1.0 if truth.locked2 else 0.0,
    }


def run_offline_frozen(
    ctrl_cfg: ControllerConfig,
    plant_cfg: PlantConfig,
    *,
    law: str | None = None,
    feedback: FeedbackDesign | None = None,
    duration_s: float | None = None,
    integration_step_s: float | None = None,
    progress: object = None,
) -> Trace:
    """Run the default up-shift offline and return its trace (one row per controller sample)."""
    if law is not None:
        ctrl_cfg = replace(ctrl_cfg, law=law)
    if integration_step_s is not None:
        plant_cfg = replace(plant_cfg, integration_step_s=integration_step_s)
    ctrl = ShiftController(ctrl_cfg, feedback, compiled=False)  # the controller's reference path (plain Python)
    plant = BrdctPlant(plant_cfg)
    sensors = SensorModel(plant_cfg)
    nominal = BallRamp(ctrl_cfg.ballramp)
    shift = ctrl_cfg.shift
    plant.preload(PlantCommand(shift.t_ps_nm, shift.clamp_force_n, shift.open_force_n))
    ctrl.request_shift()
    dt = ctrl_cfg.sample_time_s
    n_sub = max(1, round(dt / plant_cfg.integration_step_s))
    plant.dt = dt / n_sub
    steps = int(round((duration_s or plant_cfg.duration_s) / dt))
    trace = Trace()
    for k in range(steps):
        true_s = plant.sensors()
        cmd = ctrl.step(sensors(true_s))
        trace.append(trace_row(nominal, true_s, plant.truth(), int(cmd.phase), cmd))
        if not all(math.isfinite(v) for v in (cmd.t_ps_nm, cmd.force1_n, cmd.force2_n, true_s.w_ps_rad_s)):
            break
        plant.set_command(PlantCommand(cmd.t_ps_nm, cmd.force1_n, cmd.force2_n))
        for _ in range(n_sub):
            plant.step()
        if progress is not None and k % 200 == 0:
            progress(k, steps)  # type: ignore[operator]
    return trace



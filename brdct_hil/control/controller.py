"""The shift controller: one call per sample takes measurements and returns commands.

Pure core (no I/O): the bus service, the offline simulation and the log replay all drive
this same object. Per sample (``dt``):

1. states from the sensors: ``x = [w_ps - w_c2, w_c2/(r2 rf2) - w_v, T_d]`` (eq. 17a);
2. EH-DOB update (eq. 51-52) -> ``D_hat = [T_v_hat, d_hat]``;
3. phase machine (first gear, TP, IP, lock-up, second gear);
4. in the IP the composite law ``u = alpha(x) + beta(x) D_hat`` (eq. 22, 32), with ``alpha`` the
   reference feed-forward plus the Glover-McFarlane loop-shaping controller (eq. 44-46);
5. clutch torque -> actuator force through the ball-ramp kinematics (eq. 7, 13-15).

:meth:`ShiftController.step` never raises. A state the law is not defined for (a measurement
outside the core's envelope, an EH-DOB that never ran before the torque phase, a non-finite
estimate or command) is a *core fault*: the shift is aborted, :attr:`ShiftController.fault`
holds the reason (the first one, latched) and every later step returns the aborted command.
The caller (the service's safety layer, the replay) reports it; a fresh core clears it.

The per-sample work is :mod:`brdct_hil.control.core_kernel` (plain functions over this object's
flat state; with the Kalman filter and numba installed the whole sample is one compiled call,
the same source, bit for bit). A law reads only the estimates :data:`~brdct_hil.params.LAW_ESTIMATES` gives it (``none``:
none at all, ``matched``: ``d`` only); the others are computed for the telemetry alone. The
IP's drive-torque reference ends at the second-gear steady torque of the *current* load
estimate (laws that read ``T_v``), so that lock-up meets the torque the shaft will carry; a
law without a load estimate holds the drive torque measured at IP entry.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from brdct_hil.control import core_kernel as core
from brdct_hil.control.composite import CompensationGain, reference_feedforward
from brdct_hil.control.design import FeedbackDesign, design_feedback
from brdct_hil.control.disturbance import DisturbanceEstimator
from brdct_hil.control.estimator import DisturbanceKalman
from brdct_hil.control.observer import EHDOB
from brdct_hil.control.shift import ShiftSequencer, shift_constants
from brdct_hil.control.tare import SensorTare
from brdct_hil.jit import kernel_for, warm_up
from brdct_hil.model.ballramp import BallRamp
from brdct_hil.model.powertrain import LinearPowertrain
from brdct_hil.model.signals import Command, Measurement, Phase
from brdct_hil.params import LAW_ESTIMATES, ControllerConfig

_BREAKAWAY_ROLLBACK_S = 0.02  # a break-away is seen ~10-20 ms late: restore the estimate from before
_LOCKED_SLIP_RAD_S = core.LOCKED_SLIP_RAD_S  # clutch 1 counts as locked below this mean slip over LOCK_WINDOW samples
# (w_ps - (R1/R2) w_c2 from the two 1 ms speeds; w_c1 comes every 10 ms and is carried forward with w_c2 on
# the bus): a bench's encoder speeds put ~0.1 rad/s of per-sample noise on it; its 10-sample mean (the speeds
# over a 10 ms window) stays well below 0.1 rad/s while clutch 1 holds

# The core's envelope: beyond these a value is no measurement of this bench at all (the DBC
# ranges end at 655 rad/s, +-1600 N m, +-2048 N, 0.164 rad; the safety layer's ranges are
# tighter still). Inside it the law's arithmetic stays finite; outside it is a core fault.
_MAX_SPEED_RAD_S = core.MAX_SPEED_RAD_S
_MAX_TORQUE_NM = core.MAX_TORQUE_NM
_MAX_FORCE_N = core.MAX_FORCE_N
_ANGLE_MARGIN = 1.0  # angles within [-m, 1 + m] * theta_max
_PHASES = tuple(Phase)


class _CoreFault(Exception):
    """Raised inside :meth:`ShiftController.step` only; its message is the fault reason."""


class ShiftController:
    """EH-DOB + composite law + shift logic for the 1->2 up-shift of a BR-DCT."""

    def __init__(
        self, cfg: ControllerConfig, feedback: FeedbackDesign | None = None, *, compiled: bool | None = None
    ) -> None:
        """``compiled``: with the Kalman filter, the whole sample compiled by numba
        (:func:`brdct_hil.control.core_kernel.step_kalman`; ``None``: when installed, ``True`` requires
        it, ``False`` the reference path); the commands are the same bit for bit either way."""
        self.cfg = cfg
        self.dt = cfg.sample_time_s
        self.model = LinearPowertrain.from_params(cfg.powertrain)
        self.ramp = BallRamp(cfg.ballramp)
        # mode 0: eq. 16 (inertia phase, clutch 1 open); mode 1: clutch 1 locked (TP; first gear too unless the
        # Kalman filter has its e_ps state: then mode 2, the locked model with d held, DisturbanceKalman.first_gear_mode)
        # EH-DOB (eq. 48-55, x = eq. 17a) or the Kalman filter with disturbance states (x + w_v)
        self._kalman = cfg.observer.kind == "kalman"
        kp = cfg.observer.kalman
        self._late_inputs = self._kalman and kp is not None and kp.input_latency_samples == 1
        models = [self.model, LinearPowertrain.clutch1_locked(cfg.powertrain)]
        history = max(1, round(_BREAKAWAY_ROLLBACK_S / self.dt))
        self._rollback = round(_BREAKAWAY_ROLLBACK_S / self.dt)
        self.observer: DisturbanceEstimator = (
            DisturbanceKalman(models, self.ramp, cfg.observer, self.dt, history_samples=history, compiled=compiled)
            if self._kalman
            else EHDOB(models, self.ramp, cfg.observer, self.dt, history_samples=history)
        )
        self.beta = CompensationGain(self.model, cfg.law)
        tare = cfg.tare
        #: the first-gear zero-point tare of clutch 2's load cell and angle encoder (None: off; control/tare.py)
        self.tare = SensorTare(tare, cfg.shift.open_force_n) if tare is not None and tare.enabled else None
        self.design = feedback or design_feedback(cfg)
        self.fb = self.design.runtime()
        if self.fb.n_inputs != 2 or self.fb.n_outputs != 2:
            raise ValueError(f"the loop-shaping controller must map 2 errors to 2 inputs, not {self.fb.n_inputs} to {self.fb.n_outputs}")
        consts = self._constants()
        nfb = self.fb.n_states
        size = core.state_length(nfb)
        kernel = kernel_for("controller core", core.compiled, compiled) if self._kalman else None
        self._fused: Any = None
        if kernel is not None:
            assert isinstance(self.observer, DisturbanceKalman)
            obs = self.observer
            e_len = core.kalman_length(obs.n, obs.history_samples)
            consts[core.E_O] = size
            consts.extend([float(obs.n), float(obs.history_samples), self.dt, obs._j_v])
            for rows in obs._steps:
                consts.extend(v for row in rows for v in row)
            p = np.array(consts, dtype=np.float64)
            s = np.zeros(size + e_len)
            core.reset_state(s[:size], p)
            trial = (s.copy(), p, 0.0, *(0.0,) * 10)
            if warm_up("controller core", kernel["step_kalman"], *trial, required=bool(compiled)):
                self._fused = kernel["step_kalman"]
                obs.bind(s[size:])
        if self._fused is None:
            p, s = consts, [0.0] * size  # the reference path: plain floats
            core.reset_state(s, p)
        self._s, self._p = s, p
        self.seq = ShiftSequencer(cfg.shift, s, p)
        self.fault: str | None = None  # reason of the core fault (latched), None while healthy
        self.samples = 0  # samples taken (step calls)

    def _constants(self) -> list[float]:
        """The core's constants (:mod:`~brdct_hil.control.core_kernel`'s ``p``) from the configuration."""
        cfg, pt = self.cfg, self.cfg.powertrain
        c = [0.0] * core.P_HEAD
        c[: len(self.ramp.c)] = self.ramp.c  # the nominal ball-ramp relations read p as their c
        c[core.DT], c[core.RATIO2], c[core.RATIO12] = self.dt, pt.ratio2, pt.ratio1 / pt.ratio2
        c[core.J_PS], c[core.MU_NOM] = pt.j_ps_kg_m2, cfg.mu_nominal
        c[core.MU_ALPHA] = min(1.0, self.dt / cfg.shift.mu_estimate_tau_s)
        lim = cfg.limits
        c[core.TPS_LO], c[core.TPS_HI], c[core.F_LO], c[core.F_HI] = lim.t_ps_min_nm, lim.t_ps_max_nm, lim.force_min_n, lim.force_max_n
        c[core.D_LIM] = lim.d_hat_limit_n
        th_max = cfg.ballramp.theta_max_rad
        c[core.TH_LO], c[core.TH_HI] = -_ANGLE_MARGIN * th_max, (1.0 + _ANGLE_MARGIN) * th_max
        shift_constants(cfg.shift, c)
        uses = LAW_ESTIMATES[cfg.law]
        # e_ps (and with it the flange gap) only where the filter estimates it: density 0 is the former filter
        has_eps = self.observer.estimates_ps_error
        c[core.USE_TV], c[core.USE_D] = float("t_v" in uses), float("d" in uses)
        c[core.USE_EPS] = float("e_ps" in uses and has_eps)
        tau = cfg.shift.ps_flange_gap_tau_s
        c[core.GAP_ALPHA] = min(1.0, self.dt / tau) if tau > 0.0 and has_eps else 0.0
        c[core.LATE], c[core.ROLLBACK] = float(self._late_inputs), float(self._rollback)
        c[core.FG_MODE] = float(self.observer.first_gear_mode)
        ((c[core.CI00], c[core.CI01]), (c[core.CI10], c[core.CI11])), c[core.A13], c[core.A33] = reference_feedforward(self.model)
        (c[core.BU00], c[core.BU01]), (c[core.BU10], c[core.BU11]) = self.beta(1.0)
        r = pt.ratio2
        c[core.SD_JV] = pt.j_v_kg_m2
        c[core.SD_JTOT] = pt.j_v_kg_m2 + pt.j_eq2_kg_m2 + pt.j_ps_kg_m2 * r * r  # LinearPowertrain.steady_drive_torque
        fb = self.fb
        n = fb.n_states
        c[core.FB_N], c[core.FB_DIAG], c[core.FB_O] = float(n), float(fb._diag is not None), float(core.P_HEAD)
        ab, cd = fb._ab, fb._cd  # rows of [A B] and [C D]
        c.extend(v for row in ab for v in row[:n])
        c.extend(v for row in ab for v in row[n:])
        c.extend(v for row in cd for v in row[:n])
        c.extend(v for row in cd for v in row[n:])
        return c

    # -- public ------------------------------------------------------------------------------
    def request_shift(self) -> None:
        self.seq.request()

    @property
    def phase(self) -> Phase:
        return self.seq.phase

    @property
    def mu_hat(self) -> float:
        """The eq. 14 estimate of clutch 2's friction coefficient (low-passed)."""
        return float(self._s[core.MU_HAT])

    @property
    def compiled(self) -> bool:
        """The sample runs compiled (:func:`~brdct_hil.control.core_kernel.step_kalman`)."""
        return self._fused is not None

    def abort(self, t_s: float) -> None:
        """Abort the shift (safety layer); the caller then commands the safe state."""
        self.seq.abort(t_s)

    def state_vector(self, m: Measurement) -> tuple[float, float, float]:
        """``x`` of eq. 17a from the sensors."""
        return (m.w_ps_rad_s - m.w_c2_rad_s, m.w_c2_rad_s / self.cfg.powertrain.ratio2 - m.w_v_rad_s, m.t_d_nm)

    def observer_state(self, m: Measurement, x: tuple[float, ...] | None = None) -> tuple[float, ...]:
        """What the estimator measures: ``x`` of eq. 17a, plus the wheel speed for the Kalman filter."""
        x = self.state_vector(m) if x is None else x
        return (*x, m.w_v_rad_s) if self._kalman else x

    def step(self, m: Measurement) -> Command:
        """One controller sample; never raises (an impossible state is a core fault, see the module)."""
        self.samples += 1
        if self.fault is None:
            tare = self.tare
            if tare is not None:
                tare.sample(m.t_s, self.seq.phase is Phase.FIRST_GEAR, m.force2_n, m.theta2_rad)
                if tare.result is not None and tare.result.applied:
                    f_off, th_off = tare.offsets
                    m = Measurement(m.t_s, m.w_ps_rad_s, m.w_c1_rad_s, m.w_c2_rad_s, m.w_v_rad_s, m.theta1_rad, m.force1_n,
                                    m.theta2_rad - th_off, m.force2_n - f_off, m.t_ps_nm, m.t_d_nm)  # (a copy: the caller's stays raw)
            try:
                return self._step(m)
            except _CoreFault as exc:
                reason = str(exc)
            except (ArithmeticError, ValueError) as exc:  # the checks below are meant to leave none
                reason = f"numerical error: {type(exc).__name__}: {exc}"
            self.fault = f"t = {m.t_s:.6g} s, phase {self.seq.phase.name.lower()}: {reason}"
            self.seq.abort(m.t_s)
        return self._aborted_command()

    def _step(self, m: Measurement) -> Command:
        s, p = self._s, self._p
        if self._fused is not None:
            code = self._fused(s, p, m.t_s, m.w_ps_rad_s, m.w_c1_rad_s, m.w_c2_rad_s, m.w_v_rad_s, m.theta1_rad,
                               m.theta2_rad, m.force1_n, m.force2_n, m.t_ps_nm, m.t_d_nm)  # fmt: skip
            if code:
                raise _CoreFault(self._reason(code, m))
            o = s[core.O_TPS : core.O_TPS + core.N_OUT].tolist()
        else:
            core.set_measurement(s, m.t_s, m.w_ps_rad_s, m.w_c1_rad_s, m.w_c2_rad_s, m.w_v_rad_s, m.theta1_rad,
                                 m.theta2_rad, m.force1_n, m.force2_n, m.t_ps_nm, m.t_d_nm)  # fmt: skip
            code = core.pre(s, p)
            if code:
                raise _CoreFault(self._reason(code, m))
            tv_est, d_est = self._observe(m)
            obs = self.observer
            s[core.EPS_IN] = obs.e_ps_hat
            try:
                code = core.post(s, p, tv_est, d_est, float(obs.mode), obs.held, obs.started)
            finally:
                if s[core.RESET_CH]:
                    obs.reset_channel(1)  # clutch 2 starts to engage: d becomes observable
            if code:
                raise _CoreFault(self._reason(code, m))
            o = s[core.O_TPS : core.O_TPS + core.N_OUT]
        return Command(o[0], o[1], o[2], _PHASES[int(o[3])], o[4], o[5], o[6], o[7], o[8], o[9], o[10])

    def _reason(self, code: int, m: Measurement) -> str:
        """The fault message of a core kernel's fault code."""
        s = self._s
        if code == core.FAULT_TIME:
            return f"sample time {m.t_s!r} s is not finite or before the previous one ({float(s[core.T_LAST]):.6g} s)"
        if code == core.FAULT_ENVELOPE:
            return self._envelope_violation(m)
        if code == core.FAULT_F1:
            return f"ball-ramp f1({m.theta2_rad:.6g} rad) = {float(s[core.F1V]):.6g} m: eq. 18 is not invertible there"
        if code == core.FAULT_ESTIMATE:
            tv_est, d_est, eps = float(s[core.FE0]), float(s[core.FE1]), float(s[core.EPS_IN])
            return f"disturbance estimate not finite: T_v_hat {tv_est!r} N m, d_hat {d_est!r} N, e_ps_hat {eps!r} N m"
        if code == core.FAULT_NO_ESTIMATOR:
            return (
                f"shift point reached but the disturbance estimator never ran: clutch 1 was not seen locked in first gear "
                f"(|w_ps - w_c1| = {float(s[core.FA]):.3g} rad/s, locked below {_LOCKED_SLIP_RAD_S:g})"
            )
        t_ps, f1, f2 = (float(s[i]) for i in (core.O_TPS, core.O_F1, core.O_F2))
        return f"command not finite: T_ps {t_ps!r} N m, F1 {f1!r} N, F2 {f2!r} N"

    def _envelope_violation(self, m: Measurement) -> str:
        th_max = self.cfg.ballramp.theta_max_rad
        lo, hi = -_ANGLE_MARGIN * th_max, (1.0 + _ANGLE_MARGIN) * th_max
        w, f, t = _MAX_SPEED_RAD_S, _MAX_FORCE_N, _MAX_TORQUE_NM
        for name, value, low, high, unit in (
            ("w_ps", m.w_ps_rad_s, -w, w, "rad/s"), ("w_c1", m.w_c1_rad_s, -w, w, "rad/s"),
            ("w_c2", m.w_c2_rad_s, -w, w, "rad/s"), ("w_v", m.w_v_rad_s, -w, w, "rad/s"),
            ("theta1", m.theta1_rad, lo, hi, "rad"), ("theta2", m.theta2_rad, lo, hi, "rad"),
            ("force1", m.force1_n, -f, f, "N"), ("force2", m.force2_n, -f, f, "N"),
            ("t_ps", m.t_ps_nm, -t, t, "N m"), ("t_d", m.t_d_nm, -t, t, "N m"),
        ):  # fmt: skip
            if not low <= value <= high:
                return f"{name} = {value!r} {unit} outside the core's range [{low:g}, {high:g}]"
        return "measurement outside the core's range"  # pragma: no cover - the caller found one

    def _observe(self, m: Measurement) -> tuple[float, float]:
        """Estimator sample (EH-DOB eq. 51-52, or the Kalman filter) with the model that fits the clutch states.

        The model (``pre``'s ``OBS_MODE``): 1 = clutch 1 locked (first gear, TP), 0 = eq. 16 (IP),
        -1 = hold. While clutch 1 breaks away in the TP neither model fits; the estimate is held
        (latched, restored to before the break-away) until clutch 1 is open in the inertia phase,
        then resumes bumplessly with eq. 16 (which has ``T_c1 = 0``). After the IP clutch 2 is
        closed, ``d`` is unobservable and the estimate stays held.

        Inputs of the model (eq. 49a): ``T_ps`` measured and ``T_c2`` by eq. 15 from the measured
        angle and force, held over a sample. With ``input_latency_samples = 1`` (torque flange and
        load cell publish 1 ms late) the values that arrive at sample ``k`` are those that acted
        over the elapsed sample ``k-1 -> k``: they are given to the filter before its update
        (with the angle of ``k-1``); otherwise after it, for the coming sample. (The compiled
        sample, :func:`~brdct_hil.control.core_kernel.step_kalman`, drives the filter the same way.)
        """
        obs, s = self.observer, self._s
        mode = s[core.OBS_MODE]
        x = (s[core.X0], s[core.X1], s[core.X2])
        xo = (*x, m.w_v_rad_s) if self._kalman else x
        if mode < 0.0:
            if obs.started and not obs.held:
                obs.hold(rollback_samples=self._rollback)
            if obs.started:
                obs.coast(xo)  # the Kalman filter carries w_v on eq. 3
            d = obs.d_hat
            return d[0], d[1]
        imode, f1, t_c2 = int(mode), s[core.F1V], s[core.TC2_IN]
        if not obs.started:
            obs.reset(xo, f1, mode=imode)
        else:
            if self._late_inputs:
                obs.set_inputs(m.t_ps_nm, t_c2, 0.0)
            obs.update(xo, f1, imode)
        if not self._late_inputs:  # mode 0 runs with clutch 1 open; mode 1 has T_c1 internal
            obs.set_inputs(m.t_ps_nm, t_c2, 0.0)
        d = obs.d_hat
        return d[0], d[1]

    def hold_command(self) -> Command:
        """The first-gear command (``phase_command``: ``t_ps_nm``, clutch 1 clamped, clutch 2 open, within the law's
        limits) without taking a sample: for an armed cycle the core must not run on (the bench still holds its INIT
        point, :meth:`brdct_hil.service.ControllerService.core`). The core's state is untouched."""
        shift, lim = self.cfg.shift, self.cfg.limits
        return Command(core.clamp(shift.t_ps_nm, lim.t_ps_min_nm, lim.t_ps_max_nm),
                       core.clamp(shift.clamp_force_n, lim.force_min_n, lim.force_max_n),
                       core.clamp(shift.open_force_n, lim.force_min_n, lim.force_max_n), Phase.FIRST_GEAR)

    def _aborted_command(self) -> Command:
        """ABORTED: the safety layer owns the ramp-down; the core asks for torque off, clutches open."""
        shift, lim = self.cfg.shift, self.cfg.limits
        t_ps = core.clamp(0.0, lim.t_ps_min_nm, lim.t_ps_max_nm)
        f_open = core.clamp(shift.open_force_n, lim.force_min_n, lim.force_max_n)
        return Command(t_ps, f_open, f_open, Phase.ABORTED)

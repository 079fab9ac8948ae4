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

A law reads only the estimates :data:`~brdct_hil.params.LAW_ESTIMATES` gives it (``none``:
none at all, ``matched``: ``d`` only); the others are computed for the telemetry alone. The
IP's drive-torque reference ends at the second-gear steady torque of the *current* load
estimate (laws that read ``T_v``), so that lock-up meets the torque the shaft will carry; a
law without a load estimate holds the drive torque measured at IP entry.
"""

from __future__ import annotations

import math
from collections import deque

from brdct_hil.control.composite import CompensationGain, reference_feedforward
from brdct_hil.control.design import FeedbackDesign, design_feedback
from brdct_hil.control.disturbance import DisturbanceEstimator
from brdct_hil.control.estimator import DisturbanceKalman
from brdct_hil.control.reference import QuinticTransition, TorqueCrossing, quintic_blend
from brdct_hil.control.shift import ShiftSequencer
from brdct_hil.model.ballramp import BallRamp
from brdct_hil.model.powertrain import LinearPowertrain
from brdct_hil.model.signals import Command, Measurement, Phase
from brdct_hil.control.observer import EHDOB
from brdct_hil.params import LAW_ESTIMATES, ControllerConfig


_MU_MIN_NORMAL_N = 150.0  # eq. 14 is ill-conditioned near the touch point
_MU_MIN_SLIP_RAD_S = 1.0  # and says nothing about kinetic friction near lock-up
_LOCKED_SLIP_RAD_S = 0.1  # clutch 1 counts as locked below this mean slip over _LOCK_WINDOW samples
_LOCK_WINDOW = 10  # clutch-1 slip w_ps - (R1/R2) w_c2 from the two 1 ms speeds (w_c1 comes every 10 ms and
# is carried forward with w_c2 on the bus): a bench's encoder speeds put ~0.1 rad/s of per-sample noise on
# it; its 10-sample mean (the speeds over a 10 ms window) stays well below 0.1 rad/s while clutch 1 holds
_BREAKAWAY_ROLLBACK_S = 0.02  # a break-away is seen ~10-20 ms late: restore the estimate from before
_SLIP_RATE_WINDOW = 10  # samples for the slip rate at the start of the inertia phase

# The core's envelope: beyond these a value is no measurement of this bench at all (the DBC
# ranges end at 655 rad/s, +-1600 N m, +-2048 N, 0.164 rad; the safety layer's ranges are
# tighter still). Inside it the law's arithmetic stays finite; outside it is a core fault.
_MAX_SPEED_RAD_S = 1.0e4
_MAX_TORQUE_NM = 1.0e5
_MAX_FORCE_N = 1.0e5
_ANGLE_MARGIN = 1.0  # angles within [-m, 1 + m] * theta_max


class _CoreFault(Exception):
    """Raised inside :meth:`ShiftController.step` only; its message is the fault reason."""


def _clamp(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


class ShiftController:
    """EH-DOB + composite law + shift logic for the 1->2 up-shift of a BR-DCT."""

    def __init__(
        self, cfg: ControllerConfig, feedback: FeedbackDesign | None = None, *, compiled: bool | None = None
    ) -> None:
        """``compiled``: the Kalman filter's one-step product compiled by numba (``None``: when
        installed; :class:`~brdct_hil.control.estimator.DisturbanceKalman`); same values either way."""
        self.cfg = cfg
        self.dt = cfg.sample_time_s
        self.model = LinearPowertrain.from_params(cfg.powertrain)
        self.ramp = BallRamp(cfg.ballramp)
        # mode 0: eq. 16 (inertia phase, clutch 1 open); mode 1: clutch 1 locked (first gear, TP)
        # EH-DOB (eq. 48-55, x = eq. 17a) or the Kalman filter with disturbance states (x + w_v)
        self._kalman = cfg.observer.kind == "kalman"
        kp = cfg.observer.kalman
        self._late_inputs = self._kalman and kp is not None and kp.input_latency_samples == 1
        self._theta2_prev = 0.0
        models = [self.model, LinearPowertrain.clutch1_locked(cfg.powertrain)]
        history = max(1, round(_BREAKAWAY_ROLLBACK_S / self.dt))
        self.observer: DisturbanceEstimator = (
            DisturbanceKalman(models, self.ramp, cfg.observer, self.dt, history_samples=history, compiled=compiled)
            if self._kalman
            else EHDOB(models, self.ramp, cfg.observer, self.dt, history_samples=history)
        )
        self.beta = CompensationGain(self.model, cfg.law)
        self.design = feedback or design_feedback(cfg)
        self.fb = self.design.runtime()
        self._cbinv, self._a13, self._a33 = reference_feedforward(self.model)
        self._ratio2 = cfg.powertrain.ratio2
        self._ratio12 = cfg.powertrain.ratio1 / cfg.powertrain.ratio2
        self.seq = ShiftSequencer(cfg.shift)
        self.mu_hat = cfg.mu_nominal
        self._mu_alpha = min(1.0, self.dt / cfg.shift.mu_estimate_tau_s)
        self._crossing: TorqueCrossing | None = None
        self._slip_ref: QuinticTransition | None = None
        self._slip_hist: deque[float] = deque(maxlen=_SLIP_RATE_WINDOW + 1)
        self._wps_hist: deque[float] = deque(maxlen=_SLIP_RATE_WINDOW + 1)
        self._slip1_hist: deque[float] = deque(maxlen=_LOCK_WINDOW)
        self._td_ref: tuple[float, float] | None = None  # (t0, T_d at IP entry)
        uses = LAW_ESTIMATES[cfg.law]
        self._use_tv, self._use_d = "t_v" in uses, "d" in uses
        self._lock_from: tuple[float, float] | None = None
        self._c1_released = False
        self._last: Command | None = None
        self._t_last_s = -math.inf
        th_max = cfg.ballramp.theta_max_rad
        self._theta_range = (-_ANGLE_MARGIN * th_max, (1.0 + _ANGLE_MARGIN) * th_max)
        self.fault: str | None = None  # reason of the core fault (latched), None while healthy

    # -- public ------------------------------------------------------------------------------
    def request_shift(self) -> None:
        self.seq.request()

    @property
    def phase(self) -> Phase:
        return self.seq.phase

    def abort(self, t_s: float) -> None:
        """Abort the shift (safety layer); the caller then commands the safe state."""
        self.seq.abort(t_s)

    def state_vector(self, m: Measurement) -> tuple[float, float, float]:
        """``x`` of eq. 17a from the sensors."""
        return (m.w_ps_rad_s - m.w_c2_rad_s, m.w_c2_rad_s / self._ratio2 - m.w_v_rad_s, m.t_d_nm)

    def observer_state(self, m: Measurement, x: tuple[float, ...] | None = None) -> tuple[float, ...]:
        """What the estimator measures: ``x`` of eq. 17a, plus the wheel speed for the Kalman filter."""
        x = self.state_vector(m) if x is None else x
        return (*x, m.w_v_rad_s) if self._kalman else x

    def step(self, m: Measurement) -> Command:
        """One controller sample; never raises (an impossible state is a core fault, see the module)."""
        if self.fault is None:
            try:
                return self._step(m)
            except _CoreFault as exc:
                reason = str(exc)
            except (ArithmeticError, ValueError) as exc:  # the checks below are meant to leave none
                reason = f"numerical error: {type(exc).__name__}: {exc}"
            self.fault = f"t = {m.t_s:.6g} s, phase {self.seq.phase.name.lower()}: {reason}"
            self.seq.abort(m.t_s)
        return self._limited(self._aborted_command())

    def _step(self, m: Measurement) -> Command:
        cfg, ramp = self.cfg, self.ramp
        self._check_measurement(m)
        x = self.state_vector(m)
        f1 = ramp.f1(m.theta2_rad)
        if not (0.0 < f1 < math.inf):
            raise _CoreFault(f"ball-ramp f1({m.theta2_rad:.6g} rad) = {f1:.6g} m: eq. 18 is not invertible there")
        tv_est, d_est = self._observe(m, x, f1)
        # what the law may read (LAW_ESTIMATES); the rest is telemetry only
        tv_hat = tv_est if self._use_tv else 0.0
        d_hat = d_est if self._use_d else 0.0
        if not (math.isfinite(tv_hat) and math.isfinite(d_hat)):  # an estimate the law reads is not finite
            raise _CoreFault(f"disturbance estimate not finite: T_v_hat {tv_est!r} N m, d_hat {d_est!r} N")
        lim_d = cfg.limits.d_hat_limit_n
        d_hat = _clamp(d_hat, -lim_d, lim_d)  # a diverging estimate must not drive the actuator
        if math.isfinite(d_est):
            d_est = _clamp(d_est, -lim_d, lim_d)
        # eq. 14: friction coefficient of clutch 2 from its angle and (corrected) force
        if (
            self.seq.phase == Phase.INERTIA_PHASE
            and self.observer.mode == 0
            and not self.observer.held
            and ramp.normal_force(m.theta2_rad) > _MU_MIN_NORMAL_N
            and abs(x[0]) > _MU_MIN_SLIP_RAD_S
        ):
            mu_meas = ramp.friction_coefficient(m.theta2_rad, m.force2_n + d_hat)
            if mu_meas is not None and 0.05 < mu_meas < 0.9:
                self.mu_hat += self._mu_alpha * (mu_meas - self.mu_hat)

        self._slip_hist.append(x[0])
        self._wps_hist.append(m.w_ps_rad_s)
        prev = self.seq.phase
        phase = self.seq.advance(m.t_s, m.w_c1_rad_s, x[0])
        if phase != prev:
            self._enter(phase, m, x)
        cmd = self._limited(self._phase_command(phase, m, x, f1, tv_hat, d_hat))
        if not (math.isfinite(cmd.t_ps_nm) and math.isfinite(cmd.force1_n) and math.isfinite(cmd.force2_n)):
            raise _CoreFault(f"command not finite: T_ps {cmd.t_ps_nm!r} N m, F1 {cmd.force1_n!r} N, F2 {cmd.force2_n!r} N")
        cmd.t_v_hat_nm, cmd.d_hat_n, cmd.mu_hat = tv_est, d_est, self.mu_hat
        self._last = cmd
        return cmd

    def _limited(self, cmd: Command) -> Command:
        """The law's own command limits (the safety gate has its own)."""
        lim = self.cfg.limits
        cmd.t_ps_nm = _clamp(cmd.t_ps_nm, lim.t_ps_min_nm, lim.t_ps_max_nm)
        cmd.force1_n = _clamp(cmd.force1_n, lim.force_min_n, lim.force_max_n)
        cmd.force2_n = _clamp(cmd.force2_n, lim.force_min_n, lim.force_max_n)
        return cmd

    def _check_measurement(self, m: Measurement) -> None:
        """The core's envelope (see ``_MAX_SPEED_RAD_S``) and time that does not run backwards."""
        if not (self._t_last_s <= m.t_s < math.inf):
            raise _CoreFault(f"sample time {m.t_s!r} s is not finite or before the previous one ({self._t_last_s:.6g} s)")
        self._t_last_s = m.t_s
        w, f, t = _MAX_SPEED_RAD_S, _MAX_FORCE_N, _MAX_TORQUE_NM
        lo, hi = self._theta_range
        if not (  # one chained test per sample (NaN fails every comparison); the reason only on failure
            -w <= m.w_ps_rad_s <= w and -w <= m.w_c1_rad_s <= w and -w <= m.w_c2_rad_s <= w and -w <= m.w_v_rad_s <= w
            and lo <= m.theta1_rad <= hi and lo <= m.theta2_rad <= hi and -f <= m.force1_n <= f and -f <= m.force2_n <= f
            and -t <= m.t_ps_nm <= t and -t <= m.t_d_nm <= t
        ):
            raise _CoreFault(self._envelope_violation(m))

    def _envelope_violation(self, m: Measurement) -> str:
        lo, hi = self._theta_range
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

    def _observer_mode(self, m: Measurement) -> int | None:
        """Model for this sample: 1 = clutch 1 locked (first gear, TP), 0 = eq. 16 (IP), None = hold.

        While clutch 1 breaks away in the TP neither model fits; the estimate is held (latched)
        until clutch 1 is open in the inertia phase, then resumes bumplessly with eq. 16
        (which has ``T_c1 = 0``). After the IP clutch 2 is closed, ``d`` is unobservable and
        the estimate stays held.
        """
        phase = self.seq.phase
        if phase == Phase.INERTIA_PHASE:
            # eq. 16 assumes T_c1 = 0: wait until clutch 1 is open (plate off its touch point)
            return 0 if self.ramp.normal_force(m.theta1_rad) <= 0.0 else None
        if phase in (Phase.FIRST_GEAR, Phase.TORQUE_PHASE):
            hist = self._slip1_hist
            hist.append(m.w_ps_rad_s - self._ratio12 * m.w_c2_rad_s)
            if self._c1_released or abs(sum(hist) / len(hist)) >= _LOCKED_SLIP_RAD_S:
                self._c1_released = phase == Phase.TORQUE_PHASE
                return None
            return 1
        return None

    def _observe(self, m: Measurement, x: tuple[float, float, float], f1: float) -> tuple[float, float]:
        """Estimator sample (EH-DOB eq. 51-52, or the Kalman filter) with the model that fits the clutch states.

        Inputs of the model (eq. 49a): ``T_ps`` measured and ``T_c2`` by eq. 15 from the measured
        angle and force, held over a sample. With ``input_latency_samples = 1`` (torque flange and
        load cell publish 1 ms late) the values that arrive at sample ``k`` are those that acted
        over the elapsed sample ``k-1 -> k``: they are given to the filter before its update
        (with the angle of ``k-1``); otherwise after it, for the coming sample.
        """
        obs = self.observer
        mode = self._observer_mode(m)
        theta_prev, self._theta2_prev = self._theta2_prev, m.theta2_rad
        if mode is None:
            if obs.started and not obs.held:
                obs.hold(rollback_samples=round(_BREAKAWAY_ROLLBACK_S / self.dt))
            if obs.started:
                obs.coast(self.observer_state(m, x))  # the Kalman filter carries w_v on eq. 3
            return obs.d_hat[0], obs.d_hat[1]
        xo = self.observer_state(m, x)
        if not obs.started:
            obs.reset(xo, f1, mode=mode)
        else:
            if self._late_inputs:
                obs.set_inputs(m.t_ps_nm, self._clutch2_torque_model(theta_prev, m.force2_n), 0.0)
            obs.update(xo, f1, mode)
        if not self._late_inputs:  # mode 0 runs with clutch 1 open; mode 1 has T_c1 internal
            obs.set_inputs(m.t_ps_nm, self._clutch2_torque_model(m.theta2_rad, m.force2_n), 0.0)
        return obs.d_hat[0], obs.d_hat[1]

    def _clutch2_torque_model(self, theta_rad: float, force_n: float) -> float:
        """``T_c2`` of eq. 15 at the measured angle and force (0 below the touch point)."""
        ramp = self.ramp
        return ramp.clutch_torque(theta_rad, force_n) if ramp.normal_force(theta_rad) > 0 else 0.0

    # -- phases ------------------------------------------------------------------------------
    def _enter(self, phase: Phase, m: Measurement, x: tuple[float, float, float]) -> None:
        shift = self.cfg.shift
        if phase == Phase.TORQUE_PHASE:
            if not self.observer.started:  # T_v_hat (the IP's end torque, eq. 32) would start at the IP from 0
                slip1 = m.w_ps_rad_s - m.w_c1_rad_s
                raise _CoreFault(
                    f"shift point reached but the disturbance estimator never ran: clutch 1 was not seen locked in first gear "
                    f"(|w_ps - w_c1| = {abs(slip1):.3g} rad/s, locked below {_LOCKED_SLIP_RAD_S:g})"
                )
            # torque the locked clutch 1 carries now: engine-side balance of eq. 1 with T_c2 = 0,
            # T_c1 = T_ps - J_ps w_ps' (eq. 15 at the clamped clutch is too sensitive to the
            # kinematic tables to size the hand-over)
            hist = self._wps_hist
            acc = (hist[-1] - hist[0]) / ((len(hist) - 1) * self.dt) if len(hist) > 1 else 0.0
            t_c1 = m.t_ps_nm - self.cfg.powertrain.j_ps_kg_m2 * acc
            if not 0.0 < t_c1 < 3.0 * abs(shift.t_ps_nm) + 1.0:
                t_c1 = shift.t_ps_nm  # implausible: fall back to the source torque
            self._crossing = TorqueCrossing(m.t_s, shift.tp_duration_s, t_c1, shift.tp_capacity_margin)
            self.observer.reset_channel(1)  # clutch 2 starts to engage: d becomes observable
        elif phase == Phase.INERTIA_PHASE:
            hist = self._slip_hist
            rate = (hist[-1] - hist[0]) / ((len(hist) - 1) * self.dt) if len(hist) > 1 else 0.0
            self._slip_ref = QuinticTransition(m.t_s, shift.ip_duration_s, x[0], rate, 0.0)
            self._td_ref = (m.t_s, x[2])
            self.fb.reset()
        elif phase == Phase.LOCKUP:
            last = self._last
            self._lock_from = (last.t_ps_nm, last.force2_n) if last else (shift.t_ps_nm, shift.clamp_force_n)

    def _phase_command(
        self,
        phase: Phase,
        m: Measurement,
        x: tuple[float, float, float],
        f1: float,
        tv_hat: float,
        d_hat: float,
    ) -> Command:
        shift, ramp = self.cfg.shift, self.ramp
        if phase == Phase.FIRST_GEAR:
            return Command(shift.t_ps_nm, shift.clamp_force_n, shift.open_force_n, phase)
        if phase == Phase.TORQUE_PHASE:
            assert self._crossing is not None
            cap1, t_c2 = self._crossing(m.t_s)
            force2 = ramp.force_for_torque(t_c2, self.cfg.mu_nominal)
            if shift.tp_force_compensation:
                force2 += self.beta(f1)[1][1] * d_hat  # matched part of eq. 32: the actuator error
            return Command(
                shift.t_ps_nm,
                ramp.force_for_torque(cap1, self.cfg.mu_nominal) if cap1 > 0 else shift.open_force_n,
                force2,
                phase,
                t_c2_req_nm=t_c2,
            )
        if phase == Phase.INERTIA_PHASE:
            return self._inertia_phase(m, x, f1, tv_hat, d_hat)
        if phase == Phase.LOCKUP:
            assert self._lock_from is not None
            frac = min(1.0, self.seq.elapsed(m.t_s) / shift.lockup_ramp_s)
            t0, f0 = self._lock_from
            return Command(
                t0 + (shift.t_ps_nm - t0) * frac,
                shift.open_force_n,
                f0 + (shift.clamp_force_n - f0) * frac,
                phase,
            )
        if phase == Phase.SECOND_GEAR:
            return Command(shift.t_ps_nm, shift.open_force_n, shift.clamp_force_n, phase)
        return self._aborted_command()

    def _aborted_command(self) -> Command:
        """ABORTED: the safety layer owns the ramp-down; the core asks for torque off, clutches open."""
        shift = self.cfg.shift
        return Command(0.0, shift.open_force_n, shift.open_force_n, Phase.ABORTED)

    def _drive_torque_reference(self, t_s: float, tv_hat: float) -> float:
        """IP drive-torque reference: from the torque at IP entry to the second-gear steady torque.

        ``T_d,ref = T_d0 + (T_d,end - T_d0) h(tau)`` (quintic blend), ``T_d,end`` re-evaluated every
        sample from the current load estimate (the rigid-shaft steady torque in second gear), so
        the reference meets the torque the shaft carries after lock-up even when the load moves
        during the IP. Without a load estimate (``none``, ``matched``) ``T_d,end = T_d0``.
        """
        assert self._td_ref is not None
        t0, td0 = self._td_ref
        if not self._use_tv:
            return td0
        shift = self.cfg.shift
        h, _, _ = quintic_blend((t_s - t0) / shift.ip_duration_s)
        td_end = self.model.steady_drive_torque(shift.t_ps_nm, tv_hat, self._ratio2)
        return td0 + (td_end - td0) * h

    def _inertia_phase(
        self, m: Measurement, x: tuple[float, float, float], f1: float, tv_hat: float, d_hat: float
    ) -> Command:
        assert self._slip_ref is not None and self._td_ref is not None
        s_ref, s_ref_dot = self._slip_ref(m.t_s)
        td_ref = self._drive_torque_reference(m.t_s, tv_hat)
        # alpha(x): nominal inverse along the reference + loop-shaping feedback on y_ref - y
        v0 = s_ref_dot - self._a13 * td_ref
        v1 = -self._a33 * td_ref
        ci = self._cbinv
        t_ps_ff = ci[0][0] * v0 + ci[0][1] * v1
        t_c2_ff = ci[1][0] * v0 + ci[1][1] * v1
        # beta(x) D_hat, eq. 22/32. Column T_v of the F_a row acts at the present angle with the
        # fixed-angle slope dT_c2/dF_a = -f1 (eq. 15): realise it as that torque, then convert.
        b = self.beta(f1)
        u_fb = self.fb.step((s_ref - x[0], td_ref - x[2]))
        t_ps_alpha = t_ps_ff + u_fb[0]
        t_c2_alpha = t_c2_ff + u_fb[1]
        # the d column of beta(x) D_hat blended in over ip_compensation_ramp_s: across the clutch-1
        # release the estimate was held and d re-converges (a few time constants of its channel);
        # the load T_v, a steady operating-point term, is compensated from the first sample
        ramp_s = self.cfg.shift.ip_compensation_ramp_s
        g = 1.0 if ramp_s <= 0.0 else _clamp((m.t_s - self._td_ref[0]) / ramp_s, 0.0, 1.0)
        t_ps = t_ps_alpha + b[0][0] * tv_hat + g * b[0][1] * d_hat
        t_c2_req = t_c2_alpha - f1 * b[1][0] * tv_hat
        force2 = self.ramp.force_for_torque(t_c2_req, self.mu_hat) + g * b[1][1] * d_hat
        return Command(
            t_ps,
            self.cfg.shift.open_force_n,
            force2,
            Phase.INERTIA_PHASE,
            slip_ref_rad_s=s_ref,
            t_d_ref_nm=td_ref,
            t_c2_req_nm=t_c2_req,
        )

"""Typed parameter sets and their YAML loading with validation.

Every parameter set is a frozen dataclass whose fields carry their unit in the name
(``_kg_m2``, ``_m``, ``_n``, ``_nm``, ``_rad``, ``_s``...). :func:`load_yaml` maps a YAML
mapping onto such a dataclass and raises one :class:`~brdct_hil.errors.ConfigError` per
bad input, naming the file, the dotted key and the rule:

* unknown key, missing key, wrong type;
* a value outside its physical range (``_RULES`` below, e.g. inertia > 0);
* a cross-field rule (e.g. the ball ramp must be self-energising but not self-locking,
  ``R_b tan(alpha) > mu R_c``, see :meth:`BallRampParams.check`).

Nothing is half-applied: a file either loads whole or raises.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from brdct_hil.errors import SHOWN_MAX_CHARS, ConfigError, shown
from brdct_hil.resources import config_dir
from brdct_hil.safe_yaml import MAX_CONFIG_BYTES, load_text

T = TypeVar("T")

#: Default config folder: the checkout's ``config/`` or the wheel's copy (``brdct_hil.resources``).
CONFIG_DIR = config_dir()


def _positive(value: float) -> bool:
    return value > 0.0


def _nonneg(value: float) -> bool:
    return value >= 0.0


def spec(rule: str = "", *, default: Any = dataclasses.MISSING, within: tuple[float, float] | None = None, why: str = "") -> Any:
    """Field with a range rule: ``"positive"``, ``"nonneg"``, ``"unit"`` (0..1) or ``""``.

    ``within=(lo, hi)`` adds a sane physical range (inclusive; every item of a list), ``why``
    the reason, which the error message repeats. A range keeps extreme but finite values
    (``1e-300``, ``1e300``) from reaching the numerics, where they would overflow, divide by
    zero or run for ever.
    """
    meta = {"rule": rule, "within": within, "why": why}
    if default is dataclasses.MISSING:
        return field(metadata=meta)
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda: type(default)(default), metadata=meta)
    return field(default=default, metadata=meta)


_RULES = {
    "": (lambda v: True, ""),
    "positive": (_positive, "must be > 0"),
    "nonneg": (_nonneg, "must be >= 0"),
    "unit": (lambda v: 0.0 <= v <= 1.0, "must be within [0, 1]"),
}


# ---------------------------------------------------------------------------------------
# Parameter sets
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PowertrainParams:
    """Lumped BR-DCT powertrain, paper eq. 1-3 and Table III."""

    j_ps_kg_m2: float = spec("positive", within=(1e-3, 100.0), why="PMSM rotor + flywheel of a car drive: 0.01..10 kg m^2")  # power source (PMSM + flywheel) inertia
    j_eq2_kg_m2: float = spec("positive", within=(1e-2, 1e4), why="output-side inertia of a car transmission")  # output-side equivalent inertia, eq. 2
    j_v_kg_m2: float = spec("positive", within=(1.0, 1e6), why="vehicle inertia at the wheel: a 40 t truck on 0.5 m wheels is 1e4 kg m^2")  # vehicle inertia at the wheel
    r1: float = spec("positive", within=(0.1, 50.0), why="gear ratio of a car transmission")  # first gear ratio
    r2: float = spec("positive", within=(0.1, 50.0), why="gear ratio of a car transmission")  # second gear ratio
    rf1: float = spec("positive", within=(0.1, 50.0), why="final drive ratio of a car")  # first final drive ratio
    rf2: float = spec("positive", within=(0.1, 50.0), why="final drive ratio of a car")  # second final drive ratio
    k_d_nm_rad: float = spec("positive", within=(10.0, 1e7), why="drive-shaft stiffness: shuffle modes of 1..20 Hz")  # drive shaft stiffness
    c_d_nm_s_rad: float = spec("positive", within=(1.0, 1e5), why="drive-shaft damping; the composite law inverts C b_u, whose T_d row scales with c_d (eq. 32)")  # drive shaft damping

    @property
    def ratio1(self) -> float:
        """Overall first-gear ratio ``r1 rf1`` (clutch-1 speed / output speed)."""
        return self.r1 * self.rf1

    @property
    def ratio2(self) -> float:
        """Overall second-gear ratio ``r2 rf2`` (clutch-2 speed / output speed)."""
        return self.r2 * self.rf2

    def check(self) -> list[tuple[str, str]]:
        if self.ratio2 >= self.ratio1:
            return [("r2", "an up-shift needs r2*rf2 < r1*rf1")]
        return []


@dataclass(frozen=True)
class BallRampParams:
    """Ball-ramp actuator and clutch pack of one clutch, paper eq. 4-19 and Table II.

    Pre-defined kinematics (the paper takes them from tables): lever arms vary linearly
    with the ramp angle, the return spring is linear in angle, and the disk compression is
    ``N(delta) = k1 delta + k2 delta^2`` for the plate travel ``delta = x_p - x_touch``
    beyond the touch point (0 below it), with ``x_p = R_b theta tan(alpha)`` (eq. 8).
    """

    r_c_m: float = spec("positive", within=(1e-3, 1.0), why="a clutch disk radius")  # clutch disk effective radius
    surfaces: int = spec("positive", within=(1, 16), why="friction surfaces of a clutch pack")  # friction surfaces (paper eq. 18-19: 2)
    r_b_m: float = spec("positive", within=(1e-3, 1.0), why="a ball-ramp radius")  # ball actuation radius
    ramp_angle_deg: float = spec("positive")  # ramp angle alpha
    r_a_m: float = spec("positive", within=(1e-3, 1.0), why="a lever radius")  # lever actuation radius
    r_s_m: float = spec("positive", within=(1e-3, 1.0), why="a return-spring radius")  # return spring actuation radius
    lever_a_m: float = spec("positive", within=(1e-4, 1.0), why="a lever arm of an actuator")  # moment arm of F_r
    lever_b_m: float = spec("positive", within=(1e-4, 1.0), why="a lever arm of an actuator")  # moment arm of N_L
    lever_af_m: float = spec("nonneg", within=(0.0, 1.0), why="a lever arm of an actuator")  # moment arm of N_Lf
    lever_bf_m: float = spec("nonneg", within=(0.0, 1.0), why="a lever arm of an actuator")  # moment arm of F_rf
    lever_a_slope_m_rad: float = spec(within=(-10.0, 10.0), why="arm change per rad of ramp travel")  # d a / d theta: lever geometry changes with angle
    mu_lever: float = spec("unit")  # lever / vehicle-side-plate friction coefficient
    spring_preload_n: float = spec("nonneg", within=(0.0, 1e5), why="a return-spring force")  # return spring force at theta = 0
    spring_rate_n_rad: float = spec("nonneg", within=(0.0, 1e7), why="a return-spring rate")  # return spring force per rad
    spring_angle0_deg: float = spec(within=(-180.0, 180.0), why="an angle")  # return spring angle beta at theta = 0
    spring_angle_slope: float = spec(within=(-10.0, 10.0), why="spring angle change per rad of ramp travel")  # d beta / d theta (rad/rad)
    touch_travel_m: float = spec("positive", within=(1e-6, 0.05), why="a clutch air gap")  # plate travel to the touch point
    disk_k1_n_m: float = spec("positive", within=(1.0, 1e10), why="disk-pack stiffness")  # linear disk compression stiffness
    disk_k2_n_m2: float = spec("nonneg", within=(0.0, 1e15), why="disk-pack progressive stiffness")  # quadratic disk compression stiffness
    theta_max_rad: float = spec("positive", within=(1e-3, 6.3), why="a ramp stroke below one turn")  # end stop of the ramp

    @property
    def ramp_angle_rad(self) -> float:
        return math.radians(self.ramp_angle_deg)

    @property
    def theta_touch_rad(self) -> float:
        """Ramp angle at the touch point, from eq. 8."""
        return self.touch_travel_m / (self.r_b_m * math.tan(self.ramp_angle_rad))

    def check(self, mu_max: float) -> list[tuple[str, str]]:
        errors = []
        if not 0.0 < self.ramp_angle_deg < 90.0:
            return [("ramp_angle_deg", f"must lie in (0, 90) deg, got {shown(self.ramp_angle_deg)}")]
        rbt = self.r_b_m * math.tan(self.ramp_angle_rad)
        if not rbt > 0.0:
            return [("r_b_m", "R_b tan(alpha) underflows to 0: no ramp")]
        if rbt <= mu_max * self.r_c_m:
            errors.append(
                (
                    "r_b_m",
                    f"self-locking ramp: R_b tan(alpha) = {rbt:.4g} m must exceed "
                    f"mu R_c = {mu_max:.3g} * {self.r_c_m:.4g} m = {mu_max * self.r_c_m:.4g} m",
                )
            )
        if self.theta_touch_rad >= self.theta_max_rad:
            errors.append(("touch_travel_m", "touch point lies beyond the ramp end stop"))
        den = self.mu_lever**2 * self.lever_bf_m + self.lever_b_m + self.mu_lever * (
            self.lever_af_m - self.lever_a_m
        )
        if den <= 0.0:
            errors.append(("lever_b_m", "lever ratio L of eq. 11 has a non-positive denominator"))
        return errors


#: Disturbance models of the Kalman filter's d channel (:mod:`brdct_hil.control.estimator`).
D_MODELS = ("random_walk", "integrated")


@dataclass(frozen=True)
class KalmanParams:
    """Steady-state Kalman filter with disturbance states (:mod:`brdct_hil.control.estimator`).

    Its bandwidths follow from these densities (the DARE), not from a chosen pole: the
    measurement noise of the bench's sensors and how fast the disturbances can change.
    """

    speed_noise_rad_s: list[float] = spec(within=(1e-9, 100.0), why="a speed-estimate noise")  # [w_ps, w_c2, w_v]: 1 sigma per sample of the bench's speed estimates
    t_d_noise_nm: float = spec("positive", within=(1e-9, 1e3), why="a torque-flange noise")  # 1 sigma per sample of the drive-torque flange
    t_v_jerk_psd: float = spec("positive", within=(1e-9, 1e12), why="a jerk density the Riccati design can take")  # white jerk density of the road load, (N m)^2/s^3
    t_c2_jerk_psd: float = spec("positive", within=(1e-9, 1e12), why="a jerk density the Riccati design can take")  # same for the clutch-2 torque error f1 d (d_model integrated)
    t_c2_rate_psd: float = spec("positive", within=(1e-9, 1e12), why="a rate density the Riccati design can take")  # white rate density of f1 d, (N m)^2/s (d_model random_walk)
    model_psd: list[float] = spec(within=(0.0, 1e9), why="a model-error density the Riccati design can take")  # [slip, twist, T_d, w_v] white model-error densities (unit^2/s)
    t_d_latency_samples: int = spec("nonneg", default=0)  # the drive-torque flange publishes this late
    input_latency_samples: int = spec("nonneg", default=0)  # T_ps flange and load cell: 0 or 1 sample late
    d_model: str = spec(default="random_walk")  # f1 d as a random walk (t_c2_rate_psd) or an integrated one (t_c2_jerk_psd)
    t_ps_error_rate_psd: float = spec("nonneg", default=0.0, within=(0.0, 1e12), why="a rate density the Riccati design can take")  # random walk of a torque error on the PMSM shaft e_ps, (N m)^2/s; 0: no such state

    def check(self) -> list[tuple[str, str]]:
        errors = []
        if self.d_model not in D_MODELS:
            errors.append(("d_model", f"must be one of {', '.join(D_MODELS)}"))
        if self.input_latency_samples > 1:
            errors.append(("input_latency_samples", "must be 0 or 1"))
        if self.t_d_latency_samples > 5:
            errors.append(("t_d_latency_samples", "must be <= 5"))
        if len(self.speed_noise_rad_s) != 3 or any(v <= 0 for v in self.speed_noise_rad_s):
            errors.append(("speed_noise_rad_s", "needs 3 positive values [w_ps, w_c2, w_v]"))
        if len(self.model_psd) != 4 or any(v < 0 for v in self.model_psd):
            errors.append(("model_psd", "needs 4 non-negative values [slip, twist, T_d, w_v]"))
        return errors


#: Disturbance estimators: the paper's EH-DOB (eq. 48-55) and the Kalman filter with disturbance states.
OBSERVER_KINDS = ("ehdob", "kalman")


@dataclass(frozen=True)
class ObserverParams:
    """Disturbance estimator: ``kind`` selects the EH-DOB (paper eq. 48-55; Table IV is not in the
    text: chosen poles) or the Kalman filter with disturbance states (``kalman`` block)."""

    order_q: int = spec("nonneg")  # polynomial order of the disturbance model, eq. 50
    poles_rad_s: list[float] = spec(within=(0.01, 1000.0), why="EH-DOB error poles must stay below the 1 kHz loop rate (the discrete gains use e^(-w dt))")  # one real pole per channel [T_v, d], eq. 55 (all at -w)
    kind: str = spec(default="ehdob")  # one of OBSERVER_KINDS
    kalman: KalmanParams | None = spec(default=None)

    def check(self) -> list[tuple[str, str]]:
        if self.kind not in OBSERVER_KINDS:
            return [("kind", f"must be one of {', '.join(OBSERVER_KINDS)}")]
        if self.kind == "kalman" and self.kalman is None:
            return [("kalman", "kind kalman needs the kalman block")]
        return []


@dataclass(frozen=True)
class LoopShapingParams:
    """Glover-McFarlane design of the feedback law alpha(x), paper eq. 44-46."""

    w1_gain: list[float] = spec(within=(1e-3, 1e3), why="pre-compensator gains beyond this make the design's Riccati equations ill-conditioned")  # pre-compensator gains k_i, W1 = diag(k_i (s+z_i)/s)
    w1_zero_rad_s: list[float] = spec(within=(1e-3, 1e4), why="pre-compensator zeros within the loop's frequency range")  # pre-compensator zeros z_i
    output_scale: list[float] = spec(within=(1e-6, 1e6), why="output scaling; beyond it the design is ill-conditioned")  # y_scaled = diag(output_scale) y
    input_scale: list[float] = spec(within=(1e-6, 1e6), why="input scaling; beyond it the design is ill-conditioned")  # u = diag(input_scale) u_scaled
    gamma_factor: float = spec("positive", within=(1.0, 10.0), why="gamma = 1.1..2 gamma_min is usual; far above it the robustness is lost")  # gamma = factor * gamma_min (> 1)

    def check(self) -> list[tuple[str, str]]:
        errors = []
        for key in ("w1_gain", "w1_zero_rad_s", "output_scale", "input_scale"):
            values = getattr(self, key)
            if len(values) != 2:
                errors.append((key, f"needs 2 values (one per channel), got {len(values)}"))
            elif any(v <= 0 for v in values):
                errors.append((key, "values must be > 0"))
        if self.gamma_factor <= 1.0:
            errors.append(("gamma_factor", "must be > 1 (gamma_min is not achievable exactly)"))
        return errors


@dataclass(frozen=True)
class LimitParams:
    """Command limits the law itself respects (the safety gate has its own)."""

    t_ps_min_nm: float = spec(within=(-1e4, 1e4), why="a PMSM torque")
    t_ps_max_nm: float = spec(within=(-1e4, 1e4), why="a PMSM torque")
    force_min_n: float = spec(within=(-1e5, 1e5), why="an actuator force")
    force_max_n: float = spec("positive", within=(-1e5, 1e5), why="an actuator force")
    d_hat_limit_n: float = spec("positive", within=(0.0, 1e5), why="an actuator force")  # |d_hat| used by the law is clamped to this

    def check(self) -> list[tuple[str, str]]:
        errors = []
        if self.t_ps_min_nm >= self.t_ps_max_nm:
            errors.append(("t_ps_min_nm", "must be below t_ps_max_nm"))
        if self.force_min_n >= self.force_max_n:
            errors.append(("force_min_n", "must be below force_max_n"))
        return errors


@dataclass(frozen=True)
class ShiftParams:
    """1->2 power-on up-shift scenario and phase machine, paper Sec. V."""

    t_ps_nm: float = spec(within=(-1e4, 1e4), why="a PMSM torque")  # driver-demanded power source torque
    trigger_clutch1_rpm: float = spec("positive", within=(1.0, 2e4), why="a clutch speed of a car drive")  # shift request at this clutch-1 speed
    tp_duration_s: float = spec("positive", within=(1e-3, 10.0), why="a torque phase lasts 0.1..1 s")  # torque phase (open loop crossing)
    ip_duration_s: float = spec("positive", within=(1e-3, 10.0), why="an inertia phase lasts 0.2..2 s")  # inertia phase (closed loop)
    tp_capacity_margin: float = spec("nonneg", within=(0.0, 10.0), why="a fraction of the clutch capacity")  # off-going capacity margin during the TP
    lockup_slip_rad_s: float = spec("positive", within=(1e-4, 100.0), why="a slip speed")  # |slip| below which lock-up starts
    lockup_ramp_s: float = spec("positive", within=(1e-3, 10.0), why="a clamp ramp")  # clamp ramp of the on-coming clutch
    lockup_timeout_s: float = spec("positive", within=(1e-3, 10.0), why="a lock-up wait")  # extra time after the IP before forcing lock-up
    clamp_force_n: float = spec("positive", within=(0.0, 1e5), why="an actuator force")  # force holding a closed clutch
    open_force_n: float = spec(within=(-1e5, 1e5), why="an actuator force")  # force of an open clutch (retracted)
    mu_estimate_tau_s: float = spec("positive", within=(1e-4, 10.0), why="a low-pass time constant")  # low-pass of the eq. 14 friction estimate
    tp_force_compensation: bool = spec()  # correct the on-coming actuator by d_hat in the TP
    ip_compensation_ramp_s: float = spec("nonneg", default=0.0, within=(0.0, 10.0), why="a blend-in time within the inertia phase")  # beta's d column blended in over this time at IP start
    ps_flange_gap_tau_s: float = spec("nonneg", default=0.0, within=(0.0, 10.0), why="a low-pass time constant")  # the e_ps compensation relative to the T_ps command: low-pass of (flange - command); 0 = relative to the flange


@dataclass(frozen=True)
class TareParams:
    """First-gear zero-point tare of clutch 2's load cell and ramp-angle encoder (:mod:`brdct_hil.control.tare`).

    In first gear clutch 2 is open: its actuator is commanded ``shift.open_force_n`` and rests on its end
    stop (``open_angle_rad``). The mean reading there, minus those references, is each sensor's zero-point
    error since its last calibration (temperature drift); it is removed from every later reading."""

    enabled: bool = spec(default=True)  # a ``tare:`` section tares unless it says ``enabled: false``
    settle_s: float = spec("nonneg", default=0.05, within=(0.0, 10.0), why="a wait for the actuator force to settle")  # first-gear time before the mean starts
    min_samples: int = spec("positive", default=20, within=(1, 10**6), why="a count of controller samples")  # fewer in first gear: no tare
    force_limit_n: float = spec("positive", default=5.0, within=(1e-6, 1e4), why="a load-cell zero error")  # larger: not applied (a sensor fault, not a drift)
    angle_limit_rad: float = spec("positive", default=5e-4, within=(1e-9, 0.1), why="an encoder zero error")  # larger: not applied
    open_angle_rad: float = spec(default=0.0, within=(-0.1, 0.1), why="the ramp angle of an open clutch")  # the end stop's angle
    rest_force_n: float = spec("positive", default=2.0, within=(1e-6, 1e4), why="a load-cell change")  # the readings' trend over the window: beyond, not at rest
    rest_angle_rad: float = spec("positive", default=1e-4, within=(1e-9, 0.1), why="a ramp-angle change")  # beyond: not at rest, not applied


@dataclass(frozen=True)
class ControllerConfig:
    """Everything the controller needs: nominal model, observer, law, limits, shift."""

    sample_time_s: float = spec("positive", within=(1e-4, 0.1), why="the DBC cycles are 1-10 ms; the design discretises at this period")
    mu_nominal: float = spec("positive", within=(0.01, 1.0), why="wet and dry clutch friction coefficients lie within 0.05..0.6")
    law: str = spec()  # one of LAWS: proposed | matched | conventional | none
    powertrain: PowertrainParams = spec()
    ballramp: BallRampParams = spec()
    observer: ObserverParams = spec()
    loopshaping: LoopShapingParams = spec()
    limits: LimitParams = spec()
    shift: ShiftParams = spec()
    tare: TareParams | None = spec(default=None)  # None: no tare (as ``enabled: false``)

    def check(self) -> list[tuple[str, str]]:
        errors = []
        if self.law not in LAWS:
            errors.append(("law", f"must be one of {', '.join(LAWS)}"))
        errors += [("ballramp." + k, m) for k, m in self.ballramp.check(self.mu_nominal)]
        if len(self.observer.poles_rad_s) != 2 or any(p <= 0 for p in self.observer.poles_rad_s):
            errors.append(("observer.poles_rad_s", "needs 2 positive pole magnitudes [T_v, d]"))
        if self.observer.order_q > 8:
            errors.append(("observer.order_q", "must be <= 8"))
        lim = self.limits
        if not lim.t_ps_min_nm <= self.shift.t_ps_nm <= lim.t_ps_max_nm:  # (a review: 9999 N m ran, the core faulted at t = 0)
            errors.append(("shift.t_ps_nm", f"{self.shift.t_ps_nm:g} N m is outside the law's own limits "
                                            f"[{lim.t_ps_min_nm:g}, {lim.t_ps_max_nm:g}] N m (limits.t_ps_*_nm)"))
        return errors


#: The composite laws and the disturbance estimates each one reads (the one table of law names).
#: ``proposed`` eq. 32; ``matched`` [28] read as a matched-disturbance law (compensates ``d`` only);
#: ``conventional`` eq. 24-25 with the pseudo-inverse of ``b_u``; ``none`` feedback only, no estimate.
#: ``e_ps``: the Kalman filter's PMSM-shaft torque error, compensated through ``T_ps`` (0 with the EH-DOB).
LAW_ESTIMATES: dict[str, tuple[str, ...]] = {
    "proposed": ("t_v", "d", "e_ps"),
    "matched": ("d",),
    "conventional": ("t_v", "d", "e_ps"),
    "none": (),
}
LAWS = tuple(LAW_ESTIMATES)


# ---------------------------------------------------------------------------------------
# Generic loader
# ---------------------------------------------------------------------------------------


def _key_text(key: Any) -> str:
    """A key as it appears in a message: verbatim, or quoted (and cut) when it holds control
    characters or is longer than a key name can sensibly be."""
    text = str(key)
    return text if text.isprintable() and len(text) <= SHOWN_MAX_CHARS else shown(text)


def _looks_numeric(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _convert(value: Any, tp: Any, where: str, errors: list[str]) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, Mapping):
            errors.append(f"{where}: expected a mapping for {_type_name(tp)}, got {type(value).__name__}")
            return None
        return _build(tp, value, f"{where}." if where else "", errors)
    if origin in (list, tuple):
        (item,) = typing.get_args(tp)[:1]
        if not isinstance(value, list):
            errors.append(f"{where}: expected a list, got {type(value).__name__}")
            return None
        return [_convert(v, item, f"{where}[{i}]", errors) for i, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, Mapping):
            errors.append(f"{where}: expected a mapping, got {type(value).__name__}")
            return None
        key_tp, val_tp = typing.get_args(tp)
        return {str(k): _convert(v, val_tp, f"{where}.{_key_text(k)}", errors) for k, v in value.items()}
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _convert(value, inner[0], where, errors)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            hint = ""
            if isinstance(value, str) and _looks_numeric(value):
                hint = " (YAML reads 2.0e5 as text: write 2.0e+5)"
            errors.append(f"{where}: expected a number, got {type(value).__name__} {shown(value)}{hint}")
            return None
        try:
            as_float = float(value)
        except OverflowError:
            errors.append(f"{where}: number out of range, got an integer of {len(str(abs(value)))} digits")
            return None
        if not math.isfinite(as_float):
            errors.append(f"{where}: must be finite, got {shown(value)}")
            return None
        return as_float
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            errors.append(f"{where}: expected an integer, got {type(value).__name__} {shown(value)}")
            return None
        return value
    if tp is bool:
        if not isinstance(value, bool):
            errors.append(f"{where}: expected true/false, got {type(value).__name__} {shown(value)}")
            return None
        return value
    if tp is str:
        if not isinstance(value, str):
            errors.append(f"{where}: expected a string, got {type(value).__name__} {shown(value)}")
            return None
        return value
    errors.append(f"{where}: unsupported field type {tp!r}")  # pragma: no cover
    return None


def _build(cls: type[T], data: Mapping[str, Any], prefix: str, errors: list[str]) -> T | None:
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    start = len(errors)
    for key in data:
        if key not in fields:
            near = [n for n in fields if n.split("_")[0] == str(key).split("_")[0]]
            hint = f" (did you mean {', '.join(near)}?)" if near else ""
            errors.append(f"{prefix}{_key_text(key)}: unknown key{hint}")
    values: dict[str, Any] = {}
    for name, fld in fields.items():
        where = f"{prefix}{name}"
        if name not in data:
            if fld.default is dataclasses.MISSING and fld.default_factory is dataclasses.MISSING:
                errors.append(f"{where}: missing key")
            continue
        value = _convert(data[name], hints[name], where, errors)  # a nested dataclass, also an optional one, gets "where."
        if value is None:
            continue
        rule = fld.metadata.get("rule", "")
        ok, msg = _RULES[rule]
        items = value if isinstance(value, list) else [value]
        if rule and any(isinstance(v, (int, float)) and not ok(v) for v in items):
            errors.append(f"{where}: {msg}, got {shown(value)}")
            continue
        within = fld.metadata.get("within")
        if within is not None and any(isinstance(v, (int, float)) and not within[0] <= v <= within[1] for v in items):
            why = fld.metadata.get("why", "")
            errors.append(f"{where}: must lie within [{within[0]:g}, {within[1]:g}]{f' ({why})' if why else ''}, got {shown(value)}")
            continue
        values[name] = value
    if len(errors) > start:
        return None
    obj = cls(**values)
    check = getattr(obj, "check", None)
    if check is not None and cls is not ControllerConfig and cls is not BallRampParams:
        for key, msg in check():  # (a key path may hold a mapping's keys: quoted when not printable, one line)
            errors.append(f"{prefix}{_key_text(key)}: {msg}")
    if cls is ControllerConfig:
        for key, msg in obj.check():  # type: ignore[attr-defined]
            errors.append(f"{prefix}{_key_text(key)}: {msg}")
    return obj if len(errors) == start else None


def from_mapping(cls: type[T], data: Any, source: str = "<mapping>") -> T:
    """Build ``cls`` from a plain mapping; raise one ConfigError listing every problem."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{source}: top level must be a mapping, got {type(data).__name__}")
    errors: list[str] = []
    obj = _build(cls, data, "", errors)
    if errors or obj is None:
        raise ConfigError(f"{source}: {join_errors(errors)}")
    return obj


#: Problems one config error lists before it only counts the rest (keeps the line readable).
MAX_LISTED_ERRORS = 10


def join_errors(errors: list[str]) -> str:
    """``"a; b; c"`` for a config error, the first :data:`MAX_LISTED_ERRORS` and a count of the rest."""
    listed = "; ".join(errors[:MAX_LISTED_ERRORS])
    more = len(errors) - MAX_LISTED_ERRORS
    return listed + (f"; and {more} more problems" if more > 0 else "")


def with_overrides(obj: T, changes: Mapping[str, Any], source: str) -> T:
    """``obj`` with top-level fields replaced (``None`` = keep), validated by exactly the rules of a file.

    A command-line override (``simulate --step``) goes through here, so it meets the same type,
    finiteness, range and cross-field rules as the YAML key it replaces; ``source`` names it.
    """
    data = dataclasses.asdict(obj)  # type: ignore[call-overload]
    data.update({k: v for k, v in changes.items() if v is not None})
    return from_mapping(type(obj), data, source)


def read_yaml(path: str | Path) -> Any:
    """Parse a YAML config file through the project's one safe loader (:mod:`brdct_hil.safe_yaml`).

    Errors name the file and line; a file above :data:`~brdct_hil.safe_yaml.MAX_CONFIG_BYTES` is refused
    unread.
    """
    p = Path(path)
    try:
        with p.open("rb") as f:
            raw = f.read(MAX_CONFIG_BYTES + 1)
    except FileNotFoundError:
        raise ConfigError(f"{p}: file not found") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read: {exc.strerror or exc}") from None
    if len(raw) > MAX_CONFIG_BYTES:
        raise ConfigError(f"{p}: larger than {MAX_CONFIG_BYTES // 1024} KiB, the limit for a config file")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    return load_text(text, str(p))


def load_yaml(cls: type[T], path: str | Path, section: str | None = None) -> T:
    """Load ``cls`` from a YAML file (optionally from one top-level ``section``)."""
    data = read_yaml(path)
    if section is not None:
        if not isinstance(data, Mapping) or section not in data:
            raise ConfigError(f"{path}: {section}: missing key")
        data = data[section]
        return from_mapping(cls, data, f"{path}: {section}")
    return from_mapping(cls, data, str(path))


def load_controller(path: str | Path | None = None) -> ControllerConfig:
    """Controller nominal set (default ``config/controller.yaml``)."""
    return load_yaml(ControllerConfig, path or CONFIG_DIR / "controller.yaml")

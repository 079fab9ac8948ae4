"""First-gear zero-point tare of clutch 2's load cell and ramp-angle encoder.

``d_hat`` is the clutch-2 torque error of eq. 15 evaluated at the *measured* ramp angle and
actuator force, so it carries those sensors' zero-point errors: a load-cell zero error ``b`` moves
it by about ``-b`` (``T_c2 = f2 - f1 (F_a + d)`` only sees ``F_a + d``), an angle zero error by the
slope of the nominal ramp model (``benchmarks/sensor_offsets.py``). The law compensates what
``d_hat`` holds, so near the datasheet drifts (+-2 N) the shift notices little, but ``d_hat`` is then
not the physical actuator error, and larger drifts cost slip and T_d (+10 N: slip 0.081 -> 0.141
rad/s untared; README design decision 17).

On by default (``tare.enabled``; README design decision 17): untared the shift depends on the
drifts' signs, tared it does not (+-2 N x +-1e-4 rad: T_d 2.02-2.43 N m against 1.77-2.88). Its own
limit: an open actuator that rests at a force other than the open force (a residual force against the
end stop that does not move) reads exactly as a drift and is subtracted for the whole shift; only
``force_limit_n`` bounds it. A bench whose actuator force loop is closed on the load cell has nothing
to tare: set ``enabled: false`` there.

In first gear clutch 2 is open: its actuator is commanded ``shift.open_force_n`` and its ramp rests
on the end stop (``tare.open_angle_rad``, 0). A bench tares there as it would before a run: the mean
of each reading over first gear (after ``tare.settle_s``, at least ``tare.min_samples``) minus its
reference is the sensor's zero error since its calibration (the temperature drift of a strain-gauge
zero; an encoder's homing error). It is frozen when first gear ends and removed from every later
reading. Not applied, with :attr:`TareResult.reason`: readings not at rest (their least-squares line
moves more than ``rest_force_n`` / ``rest_angle_rad`` over the window: an actuator still settling, a
creeping ramp), or a mean beyond ``force_limit_n`` / ``angle_limit_rad`` (no drift: a sensor fault, or
an actuator not where it was commanded).

Pure and small: the controller (:meth:`brdct_hil.control.controller.ShiftController.step`) feeds it
each sample's readings and uses the corrected ones.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

from brdct_hil.params import TareParams

__all__ = ["REST_SIGMAS", "SensorTare", "TareResult", "describe_tare"]

#: The rest check's significance: a trend counts only beyond this many standard errors of the fitted line.
REST_SIGMAS = 4.0


@dataclass(frozen=True)
class TareResult:
    """The frozen tare: the offsets removed (0 when not applied), the samples averaged, why not applied."""

    force2_offset_n: float
    theta2_offset_rad: float
    samples: int
    applied: bool
    reason: str | None = None  # why not applied (None when applied)

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


def describe_tare(report: Mapping[str, Any]) -> str:
    """One line for a tare report (:meth:`SensorTare.report`, ``metrics.json`` ``sensor_tare``): the offsets
    removed, or why none were."""
    if report.get("applied"):
        return (f"load cell {report['force2_offset_n']:+.3g} N, ramp angle {report['theta2_offset_rad']:+.3g} rad removed "
                f"({report['samples']} first-gear samples)")  # fmt: skip
    return f"not applied: {report.get('reason')}"


class SensorTare:
    """Accumulate clutch 2's load cell and angle readings in first gear; remove their mean error after.

    Parameters
    ----------
    params : TareParams
        Settle time, minimum sample count, plausibility limits, the open ramp angle.
    open_force_n : float
        The actuator force commanded while clutch 2 is open (``shift.open_force_n``) [N].
    """

    def __init__(self, params: TareParams, open_force_n: float) -> None:
        self.params = params
        self.open_force_n = open_force_n
        self._t0: float | None = None  # the first sample's time [s]
        self._tw: float | None = None  # the first averaged sample's time [s]: the window's origin
        self._n = 0
        # sums over the window of the deviations from the references (small numbers: no cancellation)
        # and of their products with the time in the window, for the least-squares trend (the rest check)
        self._sum_f = self._sum_th = self._sum_t = self._sum_tt = self._sum_tf = self._sum_tth = 0.0
        self._sum_ff = self._sum_thth = 0.0  # for the residual spread about the line (the trend's standard error)
        self._t_last = 0.0  # the last averaged sample's time in the window [s]
        self.result: TareResult | None = None  # None until first gear ended

    @property
    def offsets(self) -> tuple[float, float]:
        """``(force2 [N], theta2 [rad])`` to subtract from the readings; (0, 0) until frozen and applied."""
        r = self.result
        return (r.force2_offset_n, r.theta2_offset_rad) if r is not None and r.applied else (0.0, 0.0)

    def report(self) -> dict[str, object]:
        """What ``metrics.json`` ``sensor_tare`` and the service result show: :attr:`result`, or why there is none yet."""
        return self.result.as_dict() if self.result is not None else {"applied": False, "reason": "first gear did not end"}

    def sample(self, t_s: float, first_gear: bool, force2_n: float, theta2_rad: float) -> None:
        """One controller sample's raw readings; ``first_gear``: clutch 2 open, its actuator commanded open."""
        if self.result is not None:
            return
        if self._t0 is None:
            self._t0 = t_s
        if not first_gear:
            self.result = self._freeze()
            return
        # (1e-9 s as the phase timers: a sample time's rounding never moves the window -- a realtime core's clock starts
        # at its cycle count, 0.152 - 0.102 < 0.05, and one sample fewer put the realtime shift 10-15 % off the lockstep one)
        if t_s - self._t0 >= self.params.settle_s - 1e-9 and math.isfinite(force2_n) and math.isfinite(theta2_rad):
            if self._tw is None:
                self._tw = t_s
            t = self._t_last = t_s - self._tw
            f, th = force2_n - self.open_force_n, theta2_rad - self.params.open_angle_rad
            self._n += 1
            self._sum_f += f
            self._sum_th += th
            self._sum_t += t
            self._sum_tt += t * t
            self._sum_tf += t * f
            self._sum_tth += t * th
            self._sum_ff += f * f
            self._sum_thth += th * th

    def _moved(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """How far the force and angle readings moved over the window by their least-squares line (slope x
        window length) [N], [rad], each with its standard error from the scatter about the line; zeros for a
        window without length."""
        n, st = self._n, self._sum_t
        den = n * self._sum_tt - st * st
        if n < 3 or not den > 1e-12 * max(n * self._sum_tt, 1e-300):
            return (0.0, 0.0), (0.0, 0.0)
        span = self._t_last
        out = []
        for sy, syy, sty in ((self._sum_f, self._sum_ff, self._sum_tf), (self._sum_th, self._sum_thth, self._sum_tth)):
            slope = (n * sty - st * sy) / den
            # residual sum of squares of y about its line: Syy - slope^2 Stt (centred sums), >= 0 up to rounding
            s_yy = syy - sy * sy / n
            rss = max(s_yy - slope * slope * den / n, 0.0)
            se_slope = math.sqrt(rss / (n - 2) * n / den)
            out.append((slope * span, se_slope * span))
        return out[0], out[1]

    def _freeze(self) -> TareResult:
        p, n = self.params, self._n
        if n < p.min_samples:
            return TareResult(0.0, 0.0, n, False, f"{n} first-gear samples after settle_s {p.settle_s:g} s < min_samples {p.min_samples}")
        f_off = self._sum_f / n
        th_off = self._sum_th / n
        (moved_f, se_f), (moved_th, se_th) = self._moved()
        window = f"over the {self._t_last:.3g} s window"
        # not at rest: moved beyond the limit, and by more than the noise can move a fitted line (a short
        # window of a noisy sensor: 4 standard errors; realistic x3 at 20 samples moved 2 N in ~7 % of windows)
        if abs(moved_f) > p.rest_force_n and abs(moved_f) > REST_SIGMAS * se_f:
            return TareResult(0.0, 0.0, n, False, f"actuator not at rest: the load cell moved {moved_f:+.3g} N {window}, "
                                                  f"beyond rest_force_n {p.rest_force_n:g} N")  # fmt: skip
        if abs(moved_th) > p.rest_angle_rad and abs(moved_th) > REST_SIGMAS * se_th:
            return TareResult(0.0, 0.0, n, False, f"actuator not at rest: the ramp angle moved {moved_th:+.3g} rad {window}, "
                                                  f"beyond rest_angle_rad {p.rest_angle_rad:g} rad")  # fmt: skip
        if abs(f_off) > p.force_limit_n:
            return TareResult(0.0, 0.0, n, False, f"load-cell zero error {f_off:+.3g} N beyond force_limit_n {p.force_limit_n:g} N")
        if abs(th_off) > p.angle_limit_rad:
            return TareResult(0.0, 0.0, n, False, f"ramp-angle zero error {th_off:+.3g} rad beyond angle_limit_rad {p.angle_limit_rad:g} rad")
        return TareResult(f_off, th_off, n, True)

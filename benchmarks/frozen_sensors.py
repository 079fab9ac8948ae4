"""Frozen copy of sim_ecu/sensors.py before its compiled kernel (benchmark baseline, do not edit).

``benchmarks/frozen_shift.py`` steps this copy so that the yardstick of ``benchmarks/campaign.py``
keeps the per-shift cost of the sensor chain as it was (one Python object per sensor, one call
each per cycle); ``tests/test_sensor_kernel.py`` checks that today's chain reproduces its output
bit for bit. The original module docstring follows.
"""

# ruff: noqa

from __future__ import annotations

import dataclasses
import math
import random
from collections import deque
from collections.abc import Callable

import numpy as np

from brdct_hil.model.sensors import SensorSet

TWO_PI = 2.0 * math.pi


class IdealSensors:
    """Gaussian noise (1 sigma from ``sensors.*_noise_*``) on every value, nothing else."""

    def __init__(self, cfg) -> None:  # type: ignore[no-untyped-def]
        self.s = cfg.sensors
        self.rng = random.Random(cfg.sensors.seed)

    def __call__(self, x: SensorSet) -> SensorSet:
        g, s = self.rng.gauss, self.s
        sp, tq, an, fo = s.speed_noise_rad_s, s.torque_noise_nm, s.angle_noise_rad, s.force_noise_n
        return SensorSet(
            t_s=x.t_s,
            w_ps_rad_s=x.w_ps_rad_s + g(0.0, sp),
            w_c1_rad_s=x.w_c1_rad_s + g(0.0, sp),
            w_c2_rad_s=x.w_c2_rad_s + g(0.0, sp),
            w_v_rad_s=x.w_v_rad_s + g(0.0, sp),
            theta1_rad=x.theta1_rad + g(0.0, an),
            force1_n=x.force1_n + g(0.0, fo),
            theta2_rad=x.theta2_rad + g(0.0, an),
            force2_n=x.force2_n + g(0.0, fo),
            t_ps_nm=x.t_ps_nm + g(0.0, tq),
            t_d_nm=x.t_d_nm + g(0.0, tq),
        )


class _Delay:
    """A latency of ``n`` cycles (``n = 0``: none); filled with the first value."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.q: deque[float] = deque()

    def __call__(self, v: float) -> float:
        if self.n == 0:
            return v
        if not self.q:
            self.q.extend([v] * self.n)
        self.q.append(v)
        return self.q.popleft()


class QuantisedSensor:
    """``quantise(value + bias + noise)`` delayed by ``latency_samples`` cycles.

    Parameters come from :class:`sim_ecu.plant_params.AnalogSensorParams`: ``resolution``
    (converter step in SI; 0 = none), ``noise`` (1 sigma), ``bias``, ``latency_samples``.
    """

    def __init__(self, p, rng: random.Random, noise_scale: float = 1.0) -> None:  # type: ignore[no-untyped-def]
        self.res = p.resolution
        self.noise = p.noise * noise_scale
        self.bias = p.bias
        self.rng = rng
        self.delay = _Delay(p.latency_samples)

    def __call__(self, v: float) -> float:
        y = v + self.bias + (self.rng.gauss(0.0, self.noise) if self.noise > 0.0 else 0.0)
        if self.res > 0.0:
            y = round(y / self.res) * self.res
        return self.delay(y)


class EncoderSpeed:
    """Speed of one shaft from an incremental encoder, computed by the ECU once per cycle.

    The shaft angle is integrated from the true speed (trapezoidal rule over the cycle). Edge
    ``n`` of the disk sits at ``(n + e_n)`` counts, ``e_n`` a fixed Gaussian graduation error
    per line (``edge_error_counts``, 1 sigma). Methods:

    * ``period`` (M/T): ``speed = (n_e,k - n_e,k-1) q / (t_e,k - t_e,k-1)``, the edges counted
      between the last edge seen in two cycles over the time between those edges, time stamps
      floored to the capture clock. Without a new edge the estimate decays to the bound
      ``q / (t - t_e)`` (the shaft cannot be faster than one count in the elapsed time).
      Resolution ``w / (f_clk T)`` at speed ``w`` (one clock tick in a window of ``T``).
    * ``count_difference`` (M method): ``speed = (n_k - n_k-1) q / T``; resolution ``q / T``.

    ``q = 2 pi / counts_per_rev``. Then the ECU crystal's scale error and the latency.
    """

    def __init__(self, p, rng: random.Random, noise_scale: float = 1.0) -> None:  # type: ignore[no-untyped-def]
        self.n_rev = int(p.counts_per_rev)
        self.q = TWO_PI / self.n_rev
        sigma = p.edge_error_counts * noise_scale
        table = np.random.default_rng(rng.getrandbits(64)).standard_normal(self.n_rev) * sigma  # one error per line
        self.edge_err = table.tolist()
        self.phase = rng.random()  # where the disk's first line sits at t = 0 (counts)
        self.period = p.method == "period"
        self.clk = p.timer_clock_hz
        self.scale = 1.0 + p.scale_error_ppm * 1e-6
        self.delay = _Delay(p.latency_samples)
        self._t: float | None = None
        self._w = 0.0
        self._c = self.phase  # continuous count position
        self._n = 0  # counts seen
        self._edge: tuple[int, float] | None = None  # (count, time) of the last edge
        self._est = 0.0

    def _counted(self, c: float) -> int:
        """Edges passed at position ``c``: the largest ``n`` with ``n + e_n <= c``."""
        n = math.floor(c)
        e = self.edge_err
        nr = self.n_rev
        while n + e[n % nr] > c:
            n -= 1
        while n + 1 + e[(n + 1) % nr] <= c:
            n += 1
        return n

    def __call__(self, t_s: float, w_rad_s: float) -> float:
        if self._t is None:  # first cycle: the shaft has been turning at w for a while
            self._t, self._w = t_s, w_rad_s
            self._n = self._counted(self._c)
            if w_rad_s != 0.0:
                self._edge = (self._n, self._edge_time(self._n, self._c, t_s, w_rad_s))
            self._est = w_rad_s
            return self.delay(w_rad_s * self.scale)
        dt = t_s - self._t
        c = self._c + 0.5 * (self._w + w_rad_s) * dt / self.q
        n = self._counted(c)
        if self.period:
            est = self._period_estimate(n, c, t_s, w_rad_s)
        else:
            est = (n - self._n) * self.q / dt if dt > 0.0 else self._est
        self._t, self._w, self._c, self._n, self._est = t_s, w_rad_s, c, n, est
        return self.delay(est * self.scale)

    def _edge_time(self, n: int, c: float, t_s: float, w_rad_s: float) -> float:
        """Time stamp of the last edge passed (count ``n``, position ``c`` at ``t_s``), floored to the clock."""
        nr, e = self.n_rev, self.edge_err
        pos = n + e[n % nr] if w_rad_s >= 0.0 else n + 1 + e[(n + 1) % nr]
        back = (c - pos) * self.q / w_rad_s if w_rad_s != 0.0 else 0.0
        t = t_s - max(0.0, back)
        return math.floor(t * self.clk) / self.clk

    def _period_estimate(self, n: int, c: float, t_s: float, w_rad_s: float) -> float:
        if n == self._n or w_rad_s == 0.0:
            if self._edge is None:
                return 0.0
            bound = self.q / max(t_s - self._edge[1], 1e-9)
            return math.copysign(min(abs(self._est), bound), self._est)
        t_e = self._edge_time(n, c, t_s, w_rad_s)
        prev = self._edge
        self._edge = (n, t_e)
        if prev is None or t_e <= prev[1]:
            return self._est
        return (n - prev[0]) * self.q / (t_e - prev[1])

    def resolution_rad_s(self, w_rad_s: float, cycle_s: float) -> float:
        """Step of the estimate at speed ``w`` for the ECU cycle ``cycle_s``."""
        if self.period:
            return abs(w_rad_s) / (self.clk * cycle_s)
        return self.q / cycle_s


#: Names of the sensor sets (one table; CLI choices and config validation use it).
SENSOR_SETS = ("realistic", "ideal", "realistic_x3")

#: Noise multiplier of each bench set.
_NOISE_SCALE = {"realistic": 1.0, "realistic_x3": 3.0}


class BenchSensors:
    """The ``realistic`` sensor chain (or ``realistic_x3``): see the module doc."""

    def __init__(self, cfg, noise_scale: float = 1.0) -> None:  # type: ignore[no-untyped-def]
        p = cfg.sensors.realistic
        base = random.Random(cfg.sensors.seed)
        seeds = [base.getrandbits(32) for _ in range(10)]
        rngs = [random.Random(s) for s in seeds]
        k = noise_scale
        self.w_ps = EncoderSpeed(p.ps_speed, rngs[0], k)
        self.w_c1 = EncoderSpeed(p.clutch_speed, rngs[1], k)
        self.w_c2 = EncoderSpeed(p.clutch_speed, rngs[2], k)
        self.w_v = EncoderSpeed(p.wheel_speed, rngs[3], k)
        self.theta1 = QuantisedSensor(p.actuator_angle, rngs[4], k)
        self.theta2 = QuantisedSensor(p.actuator_angle, rngs[5], k)
        self.force1 = QuantisedSensor(p.actuator_force, rngs[6], k)
        self.force2 = QuantisedSensor(p.actuator_force, rngs[7], k)
        self.t_ps = QuantisedSensor(p.ps_torque, rngs[8], k)
        self.t_d = QuantisedSensor(p.drive_torque, rngs[9], k)

    def __call__(self, x: SensorSet) -> SensorSet:
        t = x.t_s
        return SensorSet(
            t_s=t,
            w_ps_rad_s=self.w_ps(t, x.w_ps_rad_s),
            w_c1_rad_s=self.w_c1(t, x.w_c1_rad_s),
            w_c2_rad_s=self.w_c2(t, x.w_c2_rad_s),
            w_v_rad_s=self.w_v(t, x.w_v_rad_s),
            theta1_rad=self.theta1(x.theta1_rad),
            force1_n=self.force1(x.force1_n),
            theta2_rad=self.theta2(x.theta2_rad),
            force2_n=self.force2(x.force2_n),
            t_ps_nm=self.t_ps(x.t_ps_nm),
            t_d_nm=self.t_d(x.t_d_nm),
        )


def sensor_model(cfg, sensor_set: str | None = None) -> Callable[[SensorSet], SensorSet]:  # type: ignore[no-untyped-def]
    """The sensor chain of the plant config ``cfg`` (its ``sensors.set`` unless ``sensor_set`` is given)."""
    name = sensor_set or cfg.sensors.set
    if name == "ideal":
        return IdealSensors(cfg)
    if name in _NOISE_SCALE:
        return BenchSensors(cfg, _NOISE_SCALE[name])
    raise ValueError(f"unknown sensor set {name!r} (one of {', '.join(SENSOR_SETS)})")


def with_sensor_set(cfg, sensor_set: str):  # type: ignore[no-untyped-def]
    """``cfg`` (a plant config) with ``sensors.set`` replaced."""
    return dataclasses.replace(cfg, sensors=dataclasses.replace(cfg.sensors, set=sensor_set))

"""The bench's sensors (plant-truth side): what a bench ECU reads and computes at its cycle.

Three named sets (``sensors.set`` in the plant config):

* ``ideal``: Gaussian noise on every value (the figures of ``sensors.*_noise_*``), no
  resolution, bias or latency: the set the project started with (:class:`IdealSensors`).
* ``realistic``: each sensor from a stated hardware class (``sensors.realistic`` in
  ``config/plant.yaml`` gives every value with its source), :class:`BenchSensors`:

  - shaft speeds from incremental encoders as the bench ECU computes them at its cycle
    (:class:`EncoderSpeed`): counts per revolution, an edge position error (graduation and
    interpolation error of the disk, 1 sigma in counts), and either the period (M/T) method
    -- counts between the last edges of two cycles over the time between those edges, time
    stamped by a capture timer of ``timer_clock_hz`` -- or the count difference per cycle;
    a scale error from the ECU's crystal, and a latency in cycles;
  - torque flanges, actuator load cells and actuator angle encoders
    (:class:`QuantisedSensor`): bias, Gaussian noise, quantisation to the converter's
    resolution, latency in cycles;
* ``realistic_x3``: ``realistic`` with every noise figure (edge errors, noise sigmas)
  tripled; resolutions, biases and latencies unchanged.

A model is called once per bench cycle with the noise-free :class:`SensorSet` of the plant
and returns what the ECU publishes (before the DBC scaling). Deterministic: every random
sequence comes from ``sensors.seed``.
"""

from __future__ import annotations

import dataclasses
import math
import random
from collections.abc import Callable

import numpy as np

from brdct_hil.model.sensors import SensorSet
from brdct_hil.jit import kernel_for, warm_up
from sim_ecu import sensor_kernel as SK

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


class _Channel:
    """A latency of ``latency_samples`` cycles in front of a channel (:func:`sim_ecu.sensor_kernel.delayed`)."""

    def _init_delay(self, latency_samples: int) -> None:
        self.latency = int(latency_samples)
        self.buf = [0.0] * self.latency
        self.ds = [0.0] * SK.N_DELAY_STATE
        self.ds[SK.DS_N] = float(self.latency)


class QuantisedSensor(_Channel):
    """``quantise(value + bias + noise)`` delayed by ``latency_samples`` cycles (:func:`sim_ecu.sensor_kernel.quantised`).

    Parameters come from :class:`sim_ecu.plant_params.AnalogSensorParams`: ``resolution``
    (converter step in SI; 0 = none), ``noise`` (1 sigma), ``bias``, ``latency_samples``.
    The noise is drawn from ``rng`` (``rng.gauss``, one value per cycle while ``noise > 0``).
    """

    def __init__(self, p, rng: random.Random, noise_scale: float = 1.0) -> None:  # type: ignore[no-untyped-def]
        self.noise = p.noise * noise_scale
        self.rng = rng
        self.ap = [0.0] * SK.N_AN_PARAM
        self.ap[SK.AP_RES], self.ap[SK.AP_BIAS] = float(p.resolution), float(p.bias)
        self._init_delay(p.latency_samples)

    @property
    def res(self) -> float:
        """Converter step (SI unit of the value); 0 = none."""
        return self.ap[SK.AP_RES]

    @property
    def bias(self) -> float:
        """Zero-point error (SI unit of the value)."""
        return self.ap[SK.AP_BIAS]

    def draw(self, n: int) -> list[float]:
        """The noise of the next ``n`` cycles (the sequence ``__call__`` would draw)."""
        if self.noise > 0.0:
            g, s = self.rng.gauss, self.noise
            return [g(0.0, s) for _ in range(n)]
        return [0.0] * n

    def compiled_draw(self, gauss_block):  # type: ignore[no-untyped-def]
        """A ``draw(n) -> array`` giving the same sequence from the compiled ``gauss_block``
        (:func:`sim_ecu.sensor_kernel.gauss_block`); ``rng`` is not to be used after this."""
        if not self.noise > 0.0:
            return lambda n: np.zeros(n)
        state = self.rng.getstate()
        if state[2] is not None:  # a Box-Muller value pending: the block would start mid-pair
            raise ValueError("the compiled noise must start from a generator with no pending gauss value")
        mt = np.random.MT19937()
        mt.state = {"bit_generator": "MT19937", "state": {"key": np.array(state[1][:624], dtype=np.uint32), "pos": state[1][624]}}
        sigma = self.noise

        def draw(n: int) -> np.ndarray:
            out = np.empty(n)
            gauss_block(mt.random_raw(2 * n), sigma, out)
            return out

        return draw

    def __call__(self, v: float) -> float:
        z = self.rng.gauss(0.0, self.noise) if self.noise > 0.0 else 0.0
        return SK.delayed(self.buf, self.ds, SK.quantised(v, self.ap, z))


class EncoderSpeed(_Channel):
    """Speed of one shaft from an incremental encoder, computed by the ECU once per cycle
    (:func:`sim_ecu.sensor_kernel.encoder_speed`).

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
        self.edge_table = np.random.default_rng(rng.getrandbits(64)).standard_normal(self.n_rev) * sigma  # one per line
        self._edge_list: list[float] | None = None
        self.phase = rng.random()  # where the disk's first line sits at t = 0 (counts)
        self.period = p.method == "period"
        self.clk = p.timer_clock_hz
        ep = [0.0] * SK.N_ENC_PARAM
        ep[SK.EP_NREV], ep[SK.EP_Q], ep[SK.EP_PERIOD] = float(self.n_rev), self.q, 1.0 if self.period else 0.0
        ep[SK.EP_CLK], ep[SK.EP_SCALE] = float(p.timer_clock_hz), 1.0 + p.scale_error_ppm * 1e-6
        self.ep = ep
        self.e = [0.0] * SK.N_ENC_STATE  # the counters (the encoder owns them)
        self.e[SK.E_C] = self.phase  # continuous count position
        self._init_delay(p.latency_samples)

    @property
    def edge_err(self) -> list[float]:
        """The edge errors [counts] as Python floats (the reference path indexes them)."""
        if self._edge_list is None:
            self._edge_list = self.edge_table.tolist()
        return self._edge_list

    def __call__(self, t_s: float, w_rad_s: float) -> float:
        return SK.delayed(self.buf, self.ds, SK.encoder_speed(self.e, self.ep, self.edge_err, t_s, w_rad_s))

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
    """The ``realistic`` sensor chain (or ``realistic_x3``): see the module doc.

    All ten channels step in one call of :func:`sim_ecu.sensor_kernel.bench_step`, compiled by
    numba when installed (``compiled=None``; ``True`` requires it, ``False`` runs the reference
    path); both give the same values bit for bit. The converters' noise is drawn ``_BLOCK``
    cycles ahead from each sensor's own generator (the same sequence as one draw per cycle;
    compiled: :func:`sim_ecu.sensor_kernel.gauss_block` from the generator's state). Compiled, the
    state lives in packed arrays: the channel objects (``w_ps``, ...) keep their start state, and
    the chain is not picklable (its noise draws are closures); the reference path steps the
    channels' own state.
    """

    _BLOCK = 1024

    def __init__(self, cfg, noise_scale: float = 1.0, *, compiled: bool | None = None) -> None:  # type: ignore[no-untyped-def]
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
        encs = (self.w_ps, self.w_c1, self.w_c2, self.w_v)
        # SensorSet order: theta1, force1, theta2, force2, T_ps, T_d
        self._analog = (self.theta1, self.force1, self.theta2, self.force2, self.t_ps, self.t_d)
        self._encs = encs
        kernel = kernel_for("sensor chain", SK.compiled, compiled)
        self._build(kernel)
        if kernel is not None:  # compile (or load numba's cache) now, not in the first cycle of a run
            need = bool(compiled)
            ok = warm_up("sensor chain", kernel["bench_step"], 0.0, self._x.copy(), self._out.copy(), self._enc.copy(),
                         self._enc_p, self._err, self._an_p, self._noise, 0, self._buf.copy(), self._ds.copy(),
                         required=need) and warm_up(
                "sensor chain", kernel["gauss_block"], np.zeros(4, dtype=np.uint64), 1.0, np.empty(2), required=need
            )  # fmt: skip
            if not ok:
                self._build(None)
        self._k = self._BLOCK  # noise block used up: draw at the first cycle

    def _build(self, kernel) -> None:  # type: ignore[no-untyped-def]
        """The ten channels' state for ``kernel`` (compiled: packed arrays; ``None``: the channels' own lists)."""
        encs = self._encs
        chans = (*encs, *self._analog)
        width = max(1, max(ch.latency for ch in chans))
        n_edges = max(e.n_rev for e in encs)
        if kernel is not None:
            self._enc = np.array([e.e for e in encs])
            self._enc_p = np.array([e.ep for e in encs])
            self._err = np.zeros((SK.N_ENC, n_edges))
            for i, e in enumerate(encs):
                self._err[i, : e.n_rev] = e.edge_table
            self._an_p = np.array([a.ap for a in self._analog])
            self._buf = np.zeros((len(chans), width))
            self._ds = np.array([ch.ds for ch in chans])
            self._x, self._out = np.zeros(len(chans)), np.zeros(len(chans))
            self._noise = np.zeros((SK.N_AN, self._BLOCK))
            self._draws = [a.compiled_draw(kernel["gauss_block"]) for a in self._analog]
        else:  # the channels' own state, stepped in place
            self._enc = [e.e for e in encs]
            self._enc_p = [e.ep for e in encs]
            self._err = [e.edge_err for e in encs]
            self._an_p = [a.ap for a in self._analog]
            self._buf = [ch.buf for ch in chans]
            self._ds = [ch.ds for ch in chans]
            self._x, self._out = [0.0] * len(chans), [0.0] * len(chans)
            self._noise = [[0.0] * self._BLOCK for _ in range(SK.N_AN)]
            self._draws = [a.draw for a in self._analog]
        self._step = kernel["bench_step"] if kernel is not None else SK.bench_step
        self.compiled = kernel is not None

    def _refill(self) -> None:
        for j, draw in enumerate(self._draws):
            self._noise[j][:] = draw(self._BLOCK)
        self._k = 0

    def __call__(self, x: SensorSet) -> SensorSet:
        if self._k >= self._BLOCK:
            self._refill()
        xin = self._x
        (xin[0], xin[1], xin[2], xin[3], xin[4], xin[5], xin[6], xin[7], xin[8], xin[9]) = (
            x.w_ps_rad_s, x.w_c1_rad_s, x.w_c2_rad_s, x.w_v_rad_s,
            x.theta1_rad, x.force1_n, x.theta2_rad, x.force2_n, x.t_ps_nm, x.t_d_nm,
        )  # fmt: skip
        self._step(x.t_s, xin, self._out, self._enc, self._enc_p, self._err, self._an_p, self._noise, self._k,
                   self._buf, self._ds)  # fmt: skip
        self._k += 1
        out = self._out.tolist() if self.compiled else self._out
        return SensorSet(x.t_s, *out)


def sensor_model(  # type: ignore[no-untyped-def]
    cfg, sensor_set: str | None = None, *, compiled: bool | None = None
) -> Callable[[SensorSet], SensorSet]:
    """The sensor chain of the plant config ``cfg`` (its ``sensors.set`` unless ``sensor_set`` is given).

    ``compiled``: the bench sets' kernel compiled by numba (``None``: when installed; see
    :class:`BenchSensors`); the values are the same either way.
    """
    name = sensor_set or cfg.sensors.set
    if name == "ideal":
        return IdealSensors(cfg)
    if name in _NOISE_SCALE:
        return BenchSensors(cfg, _NOISE_SCALE[name], compiled=compiled)
    raise ValueError(f"unknown sensor set {name!r} (one of {', '.join(SENSOR_SETS)})")


def with_sensor_set(cfg, sensor_set: str):  # type: ignore[no-untyped-def]
    """``cfg`` (a plant config) with ``sensors.set`` replaced."""
    return dataclasses.replace(cfg, sensors=dataclasses.replace(cfg.sensors, set=sensor_set))

"""The virtual bench ECU on the bus (``brdct-hil sim-ecu``).

It integrates the plant truth (:class:`sim_ecu.plant.BrdctPlant`), publishes the sensor frames
of the DBC (the values pass through the bench's :class:`~sim_ecu.plant.SensorModel` noise, are
clipped to the DBC range like a saturating sensor, and are quantised by the DBC scaling when
encoded), applies the received CTRL_CMD with a zero-order hold (the plant adds its configured
transport delay and lags), and watches the controller's CTRL_STATUS heartbeat. It meets the
controller only on the bus: nothing here imports the controller core.

Bench states (BENCH_STATUS.BenchState):

* ``init``: before the controller takes over the bench holds its operating point
  (``ecu.preload_*``: first gear, clutch 1 clamped, source torque on); the plant does not
  advance.
* ``normal``: the commands are applied. ``CtrlMode`` safe (or a reserved value) means PMSM
  torque 0 and both actuators at ``ecu.safe_force_n``.
* ``safe_state`` (latched for the rest of the run): the controller's heartbeat stopped for
  ``plant.heartbeat_timeout_s`` (``CtrlHeartbeatLost`` = 1), or in lockstep the reply of a
  cycle did not come within ``timeouts.lockstep_reply_s``. PMSM torque 0 and actuators at
  ``ecu.safe_force_n``; the plant keeps running (the vehicle coasts).

Timing:

* ``lockstep``: wait for the controller's heartbeat, then per cycle ``k``: publish
  SUPERVISOR_REQ (when due), BENCH_STATUS (every 10th cycle) and the sensor set of ``k``
  (counter ``k mod 16``, state at ``t_k = k * period``), wait for CTRL_CMD with counter
  ``k mod 16``, apply it, integrate one period. Freshness is judged in simulated time.
* ``realtime``: absolute-deadline ticks at the sensor period (the DBC cycle of BENCH_SPEED);
  each tick first integrates the period since the last publish with the latest command (the
  controller's answer to that set, when it came in time: the timing of lockstep), then publishes
  the set of ``t_k``.

Supervisor role: with ``ecu.supervisor`` (the soft-HIL default) this node also plays the test
supervisor (its frames carry SUPERVISOR_REQ, as an operator console would): ``mode run`` from
the start, ``ShiftRequest upshift_1_2`` from ``ecu.shift_request_at_s`` (the controller itself
starts the shift when clutch 1 reaches 300 rpm), ``mode stop`` at the end of the scenario. Sent
from the bench's process so that in lockstep it is ordered with the sensor frames (exactly
reproducible). On a real bench the operator console sends it; set ``ecu.supervisor: false``.

Per cycle the ECU writes one row of ``ecu_truth.csv`` (truth for the metrics: true sensors,
torques, the road load, the actuator error, mu, temperatures, the applied command).

Fault injection (:mod:`sim_ecu.inject`, ``injector=``): every frame the bench sends passes
:meth:`~sim_ecu.inject.Injector.apply_tx` at the cycle time ``t_k`` (dropped, modified, or held
back for its delay and sent at the first cycle at or after it is due), every CTRL_STATUS/CTRL_CMD it
receives :meth:`~sim_ecu.inject.Injector.apply_rx` (heartbeat loss on the bench's receive side),
and each cycle sends :meth:`~sim_ecu.inject.Injector.extra_frames` (babble). Faults that break a
lockstep sensor set (drop, delay, corrupt_crc, freeze_counter, silence of a sensor frame) need
realtime timing: a lockstep controller only runs on complete sets.
"""

from __future__ import annotations

import dataclasses
import heapq
import math
import time
from pathlib import Path
from typing import Any

import can

from brdct_hil.bus import contract
from brdct_hil.bus.codec import NOT_DATA_FRAME, BusCodec, DecodedFrame
from brdct_hil.bus.contract import BenchState, CtrlMode, ModeRequest, ShiftRequest
from brdct_hil.bus.e2e import counter_of
from brdct_hil.bus.freshness import RxMonitor
from brdct_hil.bus.interfaces import NodeConfig, bus_label
from brdct_hil.bus.node import BusNode, FrameEncoder, can_frame, checked_codec
from brdct_hil.bus.timing import StopFlag
from brdct_hil.errors import UserError
from sim_ecu.inject import Injector
from sim_ecu.plant import BrdctPlant, PlantCommand, SensorModel, SensorSample, Truth
from sim_ecu.plant_params import PlantConfig, load_plant, substeps

__all__ = ["TRUTH_PREFIX", "BenchEcu", "EcuError", "EcuResult", "EcuSetup", "truth_columns"]

_SENSOR_FIELDS = tuple(f.name for f in dataclasses.fields(SensorSample) if f.name != "t_s")
_TRUTH_FIELDS = tuple(f.name for f in dataclasses.fields(Truth) if f.name != "t_s")
TRUTH_PREFIX = ("k", "t_s", "mono_s", "bench_state", "heartbeat_lost", "cmd_mode", "cmd_t_ps_nm", "cmd_force1_n", "cmd_force2_n", "temp1_c")


def truth_columns() -> tuple[str, ...]:
    """Columns of ``ecu_truth.csv``: cycle/state/applied command, true sensors, plant truth."""
    return (*TRUTH_PREFIX, *_SENSOR_FIELDS, *_TRUTH_FIELDS)


class EcuError(UserError):
    """The ECU cannot go on (no controller within the start timeout); one line, exit 2."""


@dataclasses.dataclass(frozen=True)
class EcuResult:
    cycles: int
    state: str
    safe_reason: str | None
    end_reason: str
    frames_rx: int
    frames_tx: int
    rx_stats: dict[str, Any]
    timing: dict[str, Any] | None
    failure: str | None = None  # the bench ended in its safe state (exit code 1); None otherwise


class _Supervisor:
    """The test supervisor's SUPERVISOR_REQ: run + shift request, stop at the end."""

    def __init__(self, shift_at_s: float, every: int) -> None:
        self.shift_at_s = shift_at_s
        self.every = every
        self.last: tuple[int, int, int] | None = None
        self.n = 0

    def due(self, t_s: float, finished: bool) -> dict[str, float] | None:
        mode = ModeRequest.STOP if finished else ModeRequest.RUN
        shift = ShiftRequest.UPSHIFT_1_2 if t_s >= self.shift_at_s - 1e-12 and not finished else ShiftRequest.NONE
        value = (int(shift), 0, int(mode))
        send = value != self.last or self.n >= self.every  # cyclic and on change
        self.n += 1
        if not send:
            return None
        self.n = 1
        self.last = value
        return {"ShiftRequest": value[0], "ResetRequest": value[1], "ModeRequest": value[2]}


@dataclasses.dataclass(frozen=True)
class EcuSetup:
    """What a :class:`BenchEcu` is built from, loaded and checked before its bus opens
    (:meth:`BenchEcu.setup`): plant config, DBC codec (bus load checked) and the injector."""

    plant_cfg: PlantConfig
    codec: BusCodec
    injector: Injector | None

    def reads(self) -> list[tuple[int, bool]]:
        """(ID, extended) of every frame the bench reads: the kernel filter on SocketCAN."""
        return [(self.codec.frame_id(n), self.codec.is_extended(n)) for n in ("CTRL_CMD", "CTRL_STATUS")]


class BenchEcu(BusNode):
    """The virtual bench node on ``bus``.

    Everything slow or refusable is loaded and checked by :meth:`setup` (one line, before a bus
    opens); a front builds the ECU from that setup once its bus is open.
    """

    NAME = "bench"
    RUNLOG_PREFIX = "ecu_"
    STATS_FILE = "ecu_rx_stats.json"

    @classmethod
    def setup(
        cls, node: NodeConfig, *, plant_cfg: PlantConfig | None = None, codec: BusCodec | None = None,
        injector: Injector | None = None,
    ) -> EcuSetup:  # fmt: skip
        """Load and check the configs, the DBC (bus load, one sensor cycle) and the injector; compile the plant."""
        codec = checked_codec(node, codec)[0]
        pc = plant_cfg or load_plant(node.plant)
        period = codec.cycle_time_s("BENCH_SPEED")
        for name in contract.SENSOR_SET:
            if abs(codec.cycle_time_s(name) - period) > 1e-9:
                raise UserError(f"{codec.path}: the sensor set frames must share one cycle time ({name})")
        if injector is not None and node.timing.mode == "lockstep" and injector.breaks_lockstep():
            raise UserError(
                f"sim-ecu: fault {injector.breaks_lockstep()[0]!r} breaks lockstep sensor sets (the controller only runs on "
                "complete sets): use timing mode realtime"
            )
        # numba when installed (the bench's whole period is one kernel call, ~10 us instead of ~330 us
        # interpreted: a 1 kHz bench and controller sharing one interpreter need that budget); compiled
        # here (or loaded from numba's cache: ~0.4 s), before the bus opens and any loop starts; every
        # plant of this process then uses the compiled kernel; the same for the bench sensor chain
        BrdctPlant(pc, compiled=None)
        SensorModel(pc)
        return EcuSetup(pc, codec, injector)

    def __init__(
        self,
        node: NodeConfig,
        bus: can.BusABC,
        out_dir: str | Path,
        *,
        plant_cfg: PlantConfig | None = None,
        codec: BusCodec | None = None,
        stop: StopFlag | None = None,
        clock: Any = time.monotonic,
        injector: Injector | None = None,
        setup: EcuSetup | None = None,
        rt: Any = None,
    ) -> None:
        setup = setup or self.setup(node, plant_cfg=plant_cfg, codec=codec, injector=injector)
        super().__init__(node, bus, out_dir, codec=setup.codec, stop=stop, clock=clock, rt=rt)
        self.injector = setup.injector
        self._delayed: list[tuple[float, int, int, bytes, tuple[bool, bool]]] = []  # (due t_k, seq, id, data, format)
        self._t_inject = 0.0  # the cycle time the injector judges its windows by
        self._delay_seq = 0
        self.injected_rx_drops = 0
        self.plant_cfg = setup.plant_cfg
        pc, ecu = self.plant_cfg, node.ecu
        self.period = self.tick_s = self.codec.cycle_time_s("BENCH_SPEED")
        self.status_every = max(1, round(self.codec.cycle_time_s("BENCH_STATUS") / self.period))
        self.plant = BrdctPlant(pc, compiled=None)
        self.sensors = SensorModel(pc)
        self.plant.preload(PlantCommand(ecu.preload_t_ps_nm, ecu.preload_force1_n, ecu.preload_force2_n))
        self.n_sub = substeps(self.period, pc.integration_step_s)
        self.plant.dt = self.period / self.n_sub
        self.steps = int(round((ecu.duration_s if ecu.duration_s is not None else pc.duration_s) / self.period))
        self.safe_cmd = PlantCommand(0.0, ecu.safe_force_n, ecu.safe_force_n)
        hb_cycle = self.codec.cycle_time_s("CTRL_STATUS")
        self.hb = RxMonitor(self.codec, ["CTRL_STATUS"], timeout_factor=pc.heartbeat_timeout_s / hb_cycle)
        self.cmd_rx = RxMonitor(self.codec, ["CTRL_CMD"], timeout_factor=node.rx.timeout_factor,
                                max_delta_counter=node.rx.max_delta_counter, bad_counter_limit=node.rx.bad_counter_limit)
        self.supervisor = _Supervisor(ecu.shift_request_at_s, max(1, round(self.codec.cycle_time_s("SUPERVISOR_REQ") / self.period))) if ecu.supervisor else None
        self.encoder = FrameEncoder(self.codec, self.codec.names)
        self._clip = {
            n: {s: self.codec.signal_range(n, s) for s in self.codec.signal_names(n)}
            for n in (*contract.SENSOR_SET, "BENCH_STATUS")
        }
        self.state = BenchState.INIT
        self.safe_reason: str | None = None
        self.heartbeat_lost = False
        self.k = 0  # the cycle being published / awaited
        self._held_s = 0.0  # time spent publishing the held INIT point (realtime): the clock of its sensor chain
        # the held INIT point is read by a sensor chain of its own (same seed and hardware): the run's chain starts
        # at k = 0 as in lockstep, whatever the hold took, so a realtime run reads the lockstep run's noise sample
        # for sample and their shift metrics differ by timing, not by the noise realisation (benchmarks/realtime.py)
        # (built here: its construction takes ~3 ms, more than a tick; lockstep publishes no held point)
        self._held_sensors: SensorModel | None = None if self.lockstep else SensorModel(pc)
        self.cmd = PlantCommand(ecu.preload_t_ps_nm, ecu.preload_force1_n, ecu.preload_force2_n)
        self.cmd_mode = -1
        self._latest_cmd: tuple[int, dict[str, float]] | None = None
        self._reply: dict[str, float] | None = None
        self._hb_seen = False
        self.finished = False
        self._truth_file: Any = None
        self._truth: Any = None
        self._phase = "handshake"
        self._wait_since = 0.0
        self._rt_published = False  # realtime: a set was published since the bench left INIT
        self._rt_after = 0  # realtime: cycles run since the scenario finished (the end grace)
        self._rt_grace = 1

    # -- lifecycle (the base's hooks) --------------------------------------------------------

    def _keeps_runlog(self) -> bool:
        return self.node.ecu.runlog

    def _open_outputs(self) -> None:
        self._truth_file, self._truth = self._open_csv(self.out_dir / "ecu_truth.csv", truth_columns())

    def _close_outputs(self) -> None:
        if self._truth_file is not None:
            self._truth_file.close()

    # -- rx ---------------------------------------------------------------------------------

    def _rx_dropped(self, dec: DecodedFrame) -> bool:
        if self.injector is not None and self.injector.apply_rx(self.k * self.period, dec.name):
            self.injected_rx_drops += 1  # heartbeat loss: the bench never saw this frame
            return True
        return False

    def receive(self, msg: can.Message, t_s: float) -> None:
        dec = self._accept(msg)  # echo filter, decode, injected receive drops, counted, run log
        if dec is None:
            return
        if dec.name == "CTRL_STATUS":
            if self.hb.update(dec, t_s):
                self._hb_seen = True
        elif dec.name == "CTRL_CMD":
            if self.cmd_rx.update(dec, t_s):
                self._latest_cmd = (dec.counter, dec.signals)  # type: ignore[assignment]
                if self.lockstep and self._phase == "await" and dec.counter == counter_of(self.k):
                    self._reply = dec.signals
        elif dec.status in NOT_DATA_FRAME:
            self.cmd_rx.update(dec, t_s)  # counted: unknown ID, or not a data frame (remote, CAN FD, error)

    # -- actions ----------------------------------------------------------------------------

    def _command_from(self, signals: dict[str, float]) -> PlantCommand:
        mode = int(signals["CtrlMode"])
        self.cmd_mode = mode
        if mode not in (CtrlMode.ARMED, CtrlMode.LOCKSTEP):
            return self.safe_cmd
        return PlantCommand(signals["PmsmTorqueCmd"], signals["Act1ForceCmd"], signals["Act2ForceCmd"])

    def enter_safe(self, reason: str, heartbeat: bool = False) -> None:
        if self.state != BenchState.SAFE_STATE:
            self.state = BenchState.SAFE_STATE
            self.safe_reason = reason
        self.heartbeat_lost = self.heartbeat_lost or heartbeat

    def _send(self, name: str, signals: dict[str, float], counter: int | None = None) -> None:
        data = self.encoder.encode(name, signals, counter)
        fid, extended, fd = self.encoder.formats[name]
        fmt = (extended, fd)
        if self.injector is None:
            self._send_raw(fid, data, fmt)
            return
        t = self._t_inject
        for fid, out, delay in self.injector.apply_tx(t, name, signals, data):
            if delay > 0.0:
                self._delay_seq += 1
                heapq.heappush(self._delayed, (t + delay, self._delay_seq, fid, out, fmt))
            else:
                self._send_raw(fid, out, fmt)

    def _send_injected(self, t_s: float) -> None:
        """Delayed frames now due, then this cycle's babble."""
        self._t_inject = t_s
        if self.injector is None:
            return
        while self._delayed and self._delayed[0][0] <= t_s + 1e-12:
            _, _, fid, data, fmt = heapq.heappop(self._delayed)
            self._send_raw(fid, data, fmt)
        for fid, data, _ in self.injector.extra_frames(t_s):
            self._send_raw(fid, data)

    def _send_raw(self, frame_id: int, data: bytes, fmt: tuple[bool, bool] = (False, False)) -> None:
        """Send one frame; ``fmt`` is (29-bit ID, CAN FD) as the DBC gives them (babble: classic 11-bit)."""
        msg = can_frame(frame_id, data, *fmt)
        try:
            self.bus.send(msg)
        except can.CanError as exc:
            raise UserError(f"sim-ecu: send failed on {bus_label(self.node.bus)}: {exc}") from None
        self._sent(msg)

    def _clipped(self, name: str, values: dict[str, float]) -> dict[str, float]:
        rng = self._clip[name]
        out = {}
        for s, v in values.items():
            lo, hi = rng[s]
            out[s] = lo if not v >= lo else hi if v > hi else v  # NaN -> lo (a failed sensor reads its floor)
        return out

    def publish(self, k: int, t_s: float, record: bool = True) -> None:
        """Supervisor request (when due), BENCH_STATUS (every 10th cycle) and the sensor set of cycle ``k``."""
        self._send_injected(t_s)
        if self.supervisor is not None:
            req = self.supervisor.due(t_s, self.finished)
            if req is not None:
                self._send("SUPERVISOR_REQ", req)
        true_s = self.plant.sensors()
        if self.state == BenchState.INIT:
            # while the plant is held the shafts still turn and the sensors keep sampling: their clock runs on by
            # the time held (an encoder would otherwise see no edge and read a frozen value); own chain, see __init__
            held = self._held_sensors or SensorModel(self.plant_cfg)  # (a lockstep bench is never held)
            self._held_sensors = held
            s = held(dataclasses.replace(true_s, t_s=true_s.t_s + self._held_s))
        else:
            s = self.sensors(true_s)
        c1, c2 = self.plant.clutch
        if k % self.status_every == 0:
            self._send("BENCH_STATUS", self._clipped("BENCH_STATUS", {
                "Clutch1Speed": s.w_c1_rad_s, "BenchState": int(self.state), "CtrlHeartbeatLost": int(self.heartbeat_lost),
                "Clutch1Temp": c1.temp_c + 273.15, "Clutch2Temp": c2.temp_c + 273.15,
            }))  # fmt: skip
        tag = counter_of(k) if self.lockstep else None
        self._send("BENCH_SPEED", self._clipped("BENCH_SPEED", {
            "PsSpeed": s.w_ps_rad_s, "Clutch2Speed": s.w_c2_rad_s, "WheelSpeed": s.w_v_rad_s}), tag)  # fmt: skip
        self._send("BENCH_ACTUATOR", self._clipped("BENCH_ACTUATOR", {
            "Act1Angle": s.theta1_rad, "Act2Angle": s.theta2_rad, "Act1Force": s.force1_n, "Act2Force": s.force2_n}), tag)  # fmt: skip
        self._send("BENCH_TORQUE", self._clipped("BENCH_TORQUE", {"PsTorque": s.t_ps_nm, "DriveTorque": s.t_d_nm}), tag)
        if record:
            self._record(k, t_s, true_s, c1.temp_c)

    def _record(self, k: int, t_s: float, true_s: SensorSample, temp1_c: float) -> None:
        truth = self.plant.truth()
        cmd = self.cmd
        row: list[Any] = [k, t_s, self.clock(), int(self.state), int(self.heartbeat_lost), self.cmd_mode,
                          cmd.t_ps_nm, cmd.force1_n, cmd.force2_n, temp1_c]
        row.extend(getattr(true_s, f) for f in _SENSOR_FIELDS)
        row.extend(getattr(truth, f) for f in _TRUTH_FIELDS)
        self.writer.put(self._write_truth_row, row)

    def _write_truth_row(self, row: list[Any]) -> None:
        self._truth.writerow([repr(float(v)) if isinstance(v, (float, bool)) else v for v in row])

    def integrate(self, cmd: PlantCommand) -> None:
        """Zero-order hold of ``cmd`` over one period (the plant applies its own delays and lags)."""
        if self.state == BenchState.SAFE_STATE:
            cmd = self.safe_cmd
        self.cmd = cmd
        self.plant.set_command(cmd)
        self.plant.advance(self.n_sub)
        if not all(math.isfinite(v) for v in (self.plant.w_ps, self.plant.w_out, self.plant.w_v)):
            raise UserError(f"sim-ecu: the plant diverged at t = {self.k * self.period:.4f} s (non-finite state)")

    # -- lockstep ---------------------------------------------------------------------------

    def advance(self) -> bool:
        """Lockstep state machine; True when it made progress."""
        if self.done:
            return False
        now = self.clock()
        if self._phase == "handshake":
            if not self._hb_seen:
                if now - self._t0 > self.node.timeouts.start_s:
                    raise EcuError(f"no controller heartbeat (CTRL_STATUS) within {self.node.timeouts.start_s:g} s on {bus_label(self.node.bus)}")
                return False
            self.state = BenchState.NORMAL
            self._begin_cycle(now)
            return True
        # awaiting the reply of cycle k
        if self.stop:
            self._finish(f"stopped by {self.stop.reason}")
            return True
        t_k = self.k * self.period
        if self._reply is not None:
            cmd = self._command_from(self._reply)
        elif self.state == BenchState.SAFE_STATE:
            cmd = self.safe_cmd
        elif now - self._wait_since > self.node.timeouts.lockstep_reply_s:
            self.enter_safe(f"no CTRL_CMD for cycle {self.k} within {self.node.timeouts.lockstep_reply_s:g} s")
            cmd = self.safe_cmd
        else:
            return False
        if self.state == BenchState.NORMAL and not self.hb.valid("CTRL_STATUS", t_k):
            self.enter_safe("controller heartbeat lost", heartbeat=True)
        self.integrate(cmd)
        self.k += 1
        if self.k >= self.steps or self.stop:
            self._finish("scenario complete" if self.k >= self.steps else f"stopped by {self.stop.reason}")
        else:
            self._begin_cycle(now)
        return True

    def _begin_cycle(self, now: float) -> None:
        self._reply = None
        self._phase = "await"
        self._wait_since = now
        self.publish(self.k, self.k * self.period)

    def _finish(self, reason: str) -> None:
        self._t_inject = self.k * self.period
        self.finished = True
        if self.supervisor is not None:
            req = self.supervisor.due(self.k * self.period, True)
            if req is not None:
                self._send("SUPERVISOR_REQ", req)
        self.done = True
        self.end_reason = reason

    def poll(self) -> bool:
        """Cooperative lockstep: handle pending frames, then advance; True on progress."""
        recv = self.bus.recv
        t_k = self._ls_time_s()
        while (msg := recv(0.0)) is not None:
            self.receive(msg, t_k)
        return self.advance()

    # the base's loop: frame by frame, the state machine advanced after each wait

    def _ls_running(self) -> bool:
        if self.done:
            return False
        if self.stop and self._phase == "handshake":
            self._finish(f"stopped by {self.stop.reason}")
            return False
        return True

    def _ls_wait_s(self) -> float:
        return 0.002 if self._reply is None else 0.0

    def _ls_time_s(self) -> float:
        return self.k * self.period

    def _ls_after(self, msg: can.Message | None) -> None:
        while self.advance():
            pass

    # -- realtime ---------------------------------------------------------------------------

    # the base's loop: absolute-deadline ticks at the sensor period

    def _rt_begin(self, t0: float) -> None:
        self._rt_grace = max(1, round(self.node.timeouts.end_grace_s / self.period))
        self._rt_after = 0
        self._rt_published = False

    def _rt_cycle(self, n: int, now_s: float) -> None:
        """Integrate the period since the last publish with the latest command, then publish the set of ``t_k``."""
        if self.stop and not self.finished:
            self.finished = True
            self.end_reason = f"stopped by {self.stop.reason}"
        if self._latest_cmd is not None:
            cmd = self._command_from(self._latest_cmd[1])
        else:
            cmd = self.cmd
        if self.state == BenchState.INIT:
            if self._hb_seen and self.cmd_mode == CtrlMode.ARMED:
                self.state = BenchState.NORMAL
            elif now_s > self.node.timeouts.start_s:
                raise EcuError(f"no armed controller within {self.node.timeouts.start_s:g} s on {bus_label(self.node.bus)}")
        if self.state == BenchState.INIT:
            self._held_s += self.period
            self.publish(0, 0.0, record=False)  # hold the operating point, plant frozen
        else:
            if self._rt_published:  # the period since the last publish, with the command that answered it (as lockstep)
                self.integrate(cmd)
                if not self.finished:
                    self.k += 1
                    if self.k >= self.steps:
                        self.finished = True
                        self.end_reason = "scenario complete"
                else:
                    self._rt_after += 1
            # after the supervisor's stop (scenario end) the controller ends: its silence is no fault then
            if self.state == BenchState.NORMAL and not self.finished and not self.hb.valid("CTRL_STATUS", now_s):
                self.enter_safe("controller heartbeat lost", heartbeat=True)
            self.publish(self.k, self.k * self.period, record=not self.finished)
            self._rt_published = True

    def _on_runaway(self, n: int, reason: str) -> None:
        """The self-check dropped the process to SCHED_OTHER: the bench goes safe."""
        self.enter_safe(f"realtime: {reason}")

    def _rt_after_cycle(self, n: int) -> bool:
        return self.finished and (self._rt_after >= self._rt_grace or self.state == BenchState.INIT)

    def _rt_end(self) -> None:
        self.done = True

    # -- front ------------------------------------------------------------------------------

    def run(self) -> EcuResult:
        return super().run()  # type: ignore[no-any-return]

    def rx_stats(self) -> dict[str, Any]:
        hb, cmd = self.hb.stats().as_dict(), self.cmd_rx.stats().as_dict()
        inject = None if self.injector is None else {"faults": self.injector.stats(), "rx_dropped": self.injected_rx_drops}
        doc: dict[str, Any] = {
            "node": "bench_ecu",
            "messages": {**hb["messages"], **cmd["messages"]},
            "unknown_ids": cmd["unknown_ids"],
            "not_data_frames": cmd["not_data_frames"],
            **self._frame_stats(),
        }
        if inject is not None:
            doc["inject"] = inject
        doc["realtime"] = self._realtime_stats()  # what the set-up applied (None: not a realtime node process)
        doc.update(self._output_stats())
        return doc

    def result(self) -> EcuResult:
        return EcuResult(
            cycles=self.k,
            state=BenchState(self.state).name.lower(),
            safe_reason=self.safe_reason,
            end_reason=self.end_reason,
            frames_rx=self.frames_rx,
            frames_tx=self.frames_tx,
            rx_stats=self.rx_stats(),
            timing=self.timing(),
            failure=f"the bench ended in its safe state ({self.safe_reason})" if self.state == BenchState.SAFE_STATE else None,
        )

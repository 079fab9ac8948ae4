"""Receive stage: per-message RX checks on top of :class:`~brdct_hil.bus.freshness.RxMonitor`.

Pure and clock-free: every frame is fed with its time (:meth:`RxChecks.update`), and once per
controller cycle :meth:`RxChecks.evaluate` answers with an :class:`RxResult` -- an ``ok`` flag,
:class:`~brdct_hil.bus.contract.FaultBit` reasons, and a
:class:`~brdct_hil.control.controller.Measurement` built only from usable data.

Checks (commaai panda ``rx_checks`` / AUTOSAR E2E style):

* **E2E and freshness** (RxMonitor): a frame with a bad DLC or CRC or a repeated/jumped counter
  never updates any state; it fills the message's leaky bad-frame window. A message is stale
  when its last good frame is older than ``timeout_factor`` cycle times.
* **Ranges**: every configured signal within its physical range (inside the DBC range, so a
  value at a DBC limit -- a saturated sensor -- is implausible).
* **Speeds vs. gear ratios**: ``|w_ps - w_ck| < lock_detect`` means clutch ``k`` is locked; then
  ``w_c1`` must equal ``r1 rf1 w_out`` with ``w_out = w_c2 / (r2 rf2)`` within tolerance. While
  armed in first (second) gear clutch 1 (2) must be locked (``expect_locked``). The wheel speed
  must follow the output shaft within the drive-shaft twist rate bound. ``Clutch1Speed`` comes
  with BENCH_STATUS (10 ms), so the ratio check runs when a BENCH_STATUS frame is accepted,
  against the latest BENCH_SPEED (at most ``speed_skew_max_s`` older; without one, against the next
  within ``speed_skew_max_s``; a status never checked is never used and counts as an implausible
  check, ``ratios_unchecked``). Its verdict needs
  ``ratio_confirm_checks`` implausible checks among the last ``ratio_confirm_window``: near
  standstill one encoder reading's noise tail reaches the tolerance (an M/T window of one or two
  edges), an intermittent or broken sensor does so again. A single implausible check is no
  verdict, but its BENCH_STATUS values are not used (the clutch-1 speed stays carried forward
  from the last plausible one), it is counted (``ratios_unconfirmed``) and warned (PLAUSIBILITY
  in ``warn_bits``, so CTRL_STATUS shows it).
* **Gradients**: a signal may change by at most ``gradients[signal]`` per frame (times the
  counter step) between consecutive accepted frames: a spike or a noise burst.
* **Sensor-set alignment**: BENCH_SPEED, BENCH_ACTUATOR and BENCH_TORQUE are sent together; their
  latest accepted counters may drift at most ``set_skew_max_frames`` from the alignment first
  seen. A frame that arrives late but intact (a delay) is fresh by its arrival time; this is how
  it shows.
* **Stuck-at**: a signal bit-identical for ``frames`` accepted frames while its counter moves
  (every accepted frame passed the counter check). Speeds and torques carry noise of at least
  half a DBC step, so a live sensor does not repeat 50 times. Forces and angles carry less noise
  than a step and *do* repeat while their true value is constant: they count only while an
  excitation moved by ``min_change`` (a force: its command; an angle: its force). Values in the
  exempt bands (end stops, a speed of exactly 0 at the DBC minimum) may repeat forever. A
  sensor stuck at an end stop is indistinguishable from the end stop and is left to the other
  checks; a force stuck while its command is constant is harmless until the command moves.
* **Bench state**: BENCH_STATUS ``BenchState = safe_state`` or ``CtrlHeartbeatLost = 1`` is
  ``BENCH_SAFE_STATE`` at once (the bench no longer applies our commands).
* **Unknown IDs**: a leaky level (+1 per unknown-ID frame, leaking ``unknown_id_leak_per_s``)
  at ``unknown_id_limit`` is ``RX_DLC_OR_UNKNOWN`` (a foreign or babbling node). An ID is
  known only with the ID format the DBC gives it (a 29-bit 0x00000080 is not SUPERVISOR_REQ).
  A remote or CAN FD-mismatched frame with a DBC frame's ID is no data frame of it either
  (:meth:`~brdct_hil.bus.codec.BusCodec.screen`): counted by reason (``not_data_frames``) and
  fed to the same level.

Measurement: from the last usable values of each frame; ``Clutch1Speed`` (10 ms) is carried
forward between two BENCH_STATUS frames with the 1 ms clutch-2 speed, as
:class:`brdct_hil.bus.measure.MeasurementBuilder` does (bit-identical with the service before
the safety layer and with the replay re-run).

Hold-last-value: a message that is not usable this cycle (stale, bad-frame window, or its latest
accepted frame implausible) contributes its last *usable* values for at most
``hold_max_cycles`` consecutive cycles (reported in ``warn_bits`` and ``held``); on the next cycle
it is a fault with its reason bits plus ``HOLD_LIMIT``. A message that was never usable gives
no Measurement (and its reason in ``fault_bits``). BENCH_STATUS stale adds
``BENCH_HEARTBEAT_LOST``: the bench's heartbeat is its status frame.

A dead receive thread needs no detector of its own: no frame reaches :meth:`update`, so every
message goes stale and :meth:`evaluate` faults within ``timeout_factor * cycle +
(hold_max_cycles + 1) * dt`` (see :meth:`RxChecks.detect_bound_s`).
"""

from __future__ import annotations

import math

from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from brdct_hil.bus.codec import NOT_DATA_FRAME, BusCodec, DecodedFrame, FrameStatus
from brdct_hil.bus.contract import SENSOR_SET, BenchState, FaultBit
from brdct_hil.bus.e2e import COUNTER_MODULO, counter_delta
from brdct_hil.bus.freshness import RxMonitor
from brdct_hil.bus.interfaces import RxOptions
from brdct_hil.bus.measure import MEASUREMENT_FRAMES, MeasurementBuilder
from brdct_hil.model.signals import Measurement
from brdct_hil.params import PowertrainParams
from brdct_hil.safety.config import (
    COMMAND_REFERENCES,
    SafetyParams,
    StuckSignalParams,
    split_signal_key,
)

__all__ = ["REQUIRED_INPUTS", "SUPERVISOR_FRAME", "RxChecks", "RxResult", "SpeedCheck", "StuckDetector"]

#: Frames the Measurement is built from.
REQUIRED_INPUTS: tuple[str, ...] = MEASUREMENT_FRAMES
SUPERVISOR_FRAME = "SUPERVISOR_REQ"

_TIMEOUT_PREFIXES = ("never", "timeout")
_EMPTY: Mapping[str, str] = MappingProxyType({})


@dataclass(frozen=True, slots=True)
class RxResult:
    """Verdict of one cycle.

    ``ok``: a Measurement is available and nothing is at fault. ``fault_bits``: reasons that are
    faults now. ``warn_bits``: reasons still within the hold bound plus the bad-frame events since
    the last cycle (for CTRL_STATUS). ``held``: messages whose last usable values are in use.
    """

    ok: bool
    fault_bits: int
    warn_bits: int
    measurement: Measurement | None
    held: tuple[str, ...] = ()
    reasons: Mapping[str, str] = field(default_factory=lambda: _EMPTY)


class StuckDetector:
    """Stuck-at rule of one signal (see :class:`~brdct_hil.safety.config.StuckSignalParams`).

    Without ``excite`` every frame of a bit-identical run counts. With ``excite`` the count starts
    only once the reference has moved ``min_change`` away from its value at the start of the run
    (the sensor then had a reason to change) and stops being evidence when the reference is
    unknown (not live) during the run.
    """

    __slots__ = ("rule", "frame", "signal", "ref_frame", "ref_signal", "last", "run", "anchor", "excited")

    def __init__(self, key: str, rule: StuckSignalParams) -> None:
        self.rule = rule
        self.frame, self.signal = split_signal_key(key) or (key, key)
        self.ref_frame: str | None = None
        self.ref_signal: str | None = None
        if rule.excite and rule.excite not in COMMAND_REFERENCES:
            self.ref_frame, self.ref_signal = split_signal_key(rule.excite) or (None, None)
        self.last: float | None = None
        self.run = 0  # frames counted as frozen
        self.anchor: float | None = None  # reference at the start of the run
        self.excited = False

    def reset(self) -> None:
        self.last = None
        self.run = 0

    def feed(self, value: float, ref: float | None) -> bool:
        """Account one accepted frame's value (and the excitation reference); True when stuck."""
        rule = self.rule
        if value <= rule.exempt_below or value >= rule.exempt_above or abs(value) < rule.exempt_within:
            self.last = None
            self.run = 0
            return False
        if value != self.last:
            self.last = value
            self.anchor = ref
            self.excited = False
            self.run = 0 if rule.excite else 1
            return False
        if not rule.excite:
            self.run += 1
        elif ref is None:
            self.anchor = None  # reference unknown (not live): no evidence
            self.excited = False
            self.run = 0
        elif self.anchor is None:
            self.anchor = ref  # evidence starts now
        else:
            if not self.excited and abs(ref - self.anchor) >= rule.min_change:
                self.excited = True
            if self.excited:
                self.run += 1
        return self.run >= rule.frames


class SpeedCheck:
    """Speeds vs. gear ratios (pure function object; ratios from the controller's powertrain)."""

    __slots__ = ("ratio1", "ratio2", "lock", "expect_slip", "tol", "rel", "wheel_tol")

    def __init__(self, powertrain: PowertrainParams, params: SafetyParams) -> None:
        p = params.plausibility
        self.ratio1 = powertrain.ratio1
        self.ratio2 = powertrain.ratio2
        self.lock = p.lock_detect_rad_s
        self.expect_slip = p.expect_locked_slip_rad_s
        self.tol = p.ratio_tol_rad_s
        self.rel = p.ratio_tol_rel
        self.wheel_tol = p.wheel_tol_rad_s

    def ratios(self, w_ps: float, w_c1: float, w_c2: float, expect_locked: int | None) -> str | None:
        """Why ``(w_ps, w_c1, w_c2)`` is implausible, None when plausible."""
        slip1, slip2 = abs(w_ps - w_c1), abs(w_ps - w_c2)
        if expect_locked == 1 and not slip1 <= self.expect_slip:
            return f"clutch 1 should be locked: |w_ps - w_c1| = {slip1:.3g} rad/s > {self.expect_slip:g}"
        if expect_locked == 2 and not slip2 <= self.expect_slip:
            return f"clutch 2 should be locked: |w_ps - w_c2| = {slip2:.3g} rad/s > {self.expect_slip:g}"
        if slip1 < self.lock or slip2 < self.lock or expect_locked:
            w_c1_from_c2 = self.ratio1 * w_c2 / self.ratio2
            err = abs(w_c1 - w_c1_from_c2)
            if not err <= self.tol + self.rel * abs(w_c1):
                which = 1 if slip1 < slip2 else 2
                return (
                    f"clutch {which} locked but w_c1 = {w_c1:.4g} rad/s differs from r1 rf1 w_c2/(r2 rf2) = "
                    f"{w_c1_from_c2:.4g} rad/s by {err:.3g}"
                )
        return None

    def wheel(self, w_c2: float, w_v: float) -> str | None:
        err = abs(w_c2 / self.ratio2 - w_v)
        if not err <= self.wheel_tol:
            return f"wheel speed {w_v:.4g} rad/s differs from the output shaft {w_c2 / self.ratio2:.4g} rad/s by {err:.3g}"
        return None

    def slip2(self, w_ps: float, w_c2: float, expect_locked: int | None) -> str | None:
        if expect_locked == 2:
            slip = abs(w_ps - w_c2)
            if not slip <= self.expect_slip:
                return f"clutch 2 should be locked: |w_ps - w_c2| = {slip:.3g} rad/s > {self.expect_slip:g}"
        return None


class _Msg:
    """Per-message state of the receive stage."""

    __slots__ = (
        "name", "ranges", "gradients", "stuck", "good", "prev", "prev_counter", "prev_t", "timeout_s",
        "frame_bits", "frame_reason", "hold", "bad_crc", "bad_counter", "bad_dlc",
    )  # fmt: skip

    def __init__(self, name: str, timeout_s: float) -> None:
        self.name = name
        self.timeout_s = timeout_s
        self.ranges: list[tuple[str, float, float]] = []
        self.gradients: list[tuple[str, float]] = []
        self.prev: Mapping[str, float] | None = None  # previous accepted values (gradient reference)
        self.prev_counter: int | None = None
        self.prev_t = 0.0
        self.stuck: list[StuckDetector] = []
        self.good: Mapping[str, float] | None = None  # last values that passed every check
        self.frame_bits = 0  # plausibility bits of the latest accepted frame
        self.frame_reason: str | None = None
        self.hold = 0  # consecutive cycles not usable
        self.bad_crc = self.bad_counter = self.bad_dlc = 0  # bad frames since the last usable cycle


class RxChecks:
    """The receive stage of the controller for ``codec``'s bench frames.

    ``dt_s`` is the controller period (for the detection bound). The monitor is built from
    ``e2e`` (the node config's ``rx`` section; default :class:`~brdct_hil.bus.interfaces.RxOptions`)
    and is available as :attr:`monitor` (statistics, ``rx_stats.json``).
    """

    def __init__(
        self,
        codec: BusCodec,
        params: SafetyParams,
        powertrain: PowertrainParams,
        *,
        dt_s: float,
        t0_s: float | None = None,
        e2e: RxOptions | None = None,
    ) -> None:
        self.codec = codec
        self.params = params
        self.dt_s = dt_s
        self.e2e = e2e = e2e or RxOptions()
        rx = params.rx
        # SUPERVISOR_REQ is always monitored (its requests); required fresh only with supervisor_required
        names = (*REQUIRED_INPUTS, SUPERVISOR_FRAME)
        self._required = names if rx.supervisor_required else REQUIRED_INPUTS
        self.monitor = RxMonitor(
            codec, names, timeout_factor=e2e.timeout_factor, max_delta_counter=e2e.max_delta_counter,
            bad_counter_limit=e2e.bad_counter_limit, t0_s=t0_s,
        )  # fmt: skip
        self._msgs: dict[str, _Msg] = {n: _Msg(n, e2e.timeout_factor * codec.cycle_time_s(n)) for n in names}
        for key, (lo, hi) in params.plausibility.ranges.items():
            frame, signal = split_signal_key(key) or ("", "")
            if frame in self._msgs:
                self._msgs[frame].ranges.append((signal, lo, hi))
        for key, step in params.plausibility.gradients.items():
            frame, signal = split_signal_key(key) or ("", "")
            if frame in self._msgs:
                self._msgs[frame].gradients.append((signal, step))
        self._set = tuple(n for n in SENSOR_SET if n in self._msgs)
        self._set_offsets: tuple[int, ...] | None = None
        self._set_recent_s = tuple(1.5 * codec.cycle_time_s(n) for n in self._set)  # a frame this young counts as recent
        self._set_max = params.plausibility.set_skew_max_frames
        self._set_reason: str | None = None
        if params.stuck.enabled:
            for key, rule in params.stuck.signals.items():
                det = StuckDetector(key, rule)
                if det.frame in self._msgs:
                    self._msgs[det.frame].stuck.append(det)
        self.speeds = SpeedCheck(powertrain, params)
        self._skew_s = params.plausibility.speed_skew_max_s
        self._cross_bits = 0  # speeds vs. ratios, judged at the latest BENCH_STATUS
        pl = params.plausibility
        self._cross_confirm = pl.ratio_confirm_checks
        self._cross_recent: deque[bool] = deque(maxlen=pl.ratio_confirm_window)  # the last checks: True = implausible
        self._cross_long_n = pl.ratio_longterm_checks
        self._cross_long: deque[bool] = deque(maxlen=pl.ratio_longterm_window)  # the same over the long window
        self._cross_reason: str | None = None
        self._pending: tuple[Mapping[str, float], float] | None = None  # a status waiting for a speed frame to be checked
        self._expect: int | None = None
        self._cmd: dict[str, float | None] = dict.fromkeys(COMMAND_REFERENCES)
        self._events = 0  # bad-frame reasons since the last evaluate (warn_bits)
        self._bench_bits = 0
        self._bench_reason: str | None = None
        self.bench_state: int | None = None  # BenchState of the last E2E-accepted BENCH_STATUS (None before one)
        self._unknown_level = 0.0
        self._unknown_t: float | None = None
        self._unknown_wall: float | None = None  # receive stamp [s] of the last foreign frame (lockstep)
        self._leaked_since_wall = 0.0  # nominal leak applied since then (cycle time, idle wall time)
        self.unknown_frames = 0
        self.plausibility_rejects: dict[str, int] = {}
        self.last_plausible = False
        self._builder = MeasurementBuilder(powertrain.ratio1 / powertrain.ratio2)

    # -- feeding -----------------------------------------------------------------------------

    def note_command(self, force1_n: float | None, force2_n: float | None = None) -> None:
        """The actuator force commands the bench applies now (None: not live, e.g. CtrlMode safe)."""
        self._cmd["Act1ForceCmd"] = force1_n
        self._cmd["Act2ForceCmd"] = force2_n if force1_n is not None else None

    def update(self, decoded: DecodedFrame, t_s: float, wall_s: float | None = None) -> bool:
        """Account one received frame at ``t_s``; True when it passed E2E (DLC, CRC, counter).

        Plausibility is judged here too but only decides whether the values become *usable*
        (:attr:`last_plausible`); :meth:`evaluate` reports it. An E2E-accepted frame counts for
        the lockstep sensor set either way (the cycle must run to judge it). ``wall_s``: the
        frame's receive stamp (lockstep, where ``t_s`` is cycle time): the unknown-ID level then
        leaks by whichever clock ran longer, so a foreign node's rate is judged per cycle when
        the lockstep runs faster than real time and per wall second when it runs slower (a
        1 kHz flood is 18 frames per cycle of an 18 ms lockstep cycle in an emulated VM: no babble).
        """
        self.last_plausible = False
        status = decoded.status
        if status in NOT_DATA_FRAME:
            self.monitor.update(decoded, t_s)
            if status is FrameStatus.ERROR_FRAME:  # bus health's business (SafetyLayer.receive_error_frame)
                return False
            if status is FrameStatus.UNKNOWN_ID:
                self.unknown_frames += 1
            self._foreign(t_s, wall_s)
            self._events |= FaultBit.RX_DLC_OR_UNKNOWN
            return False
        st = self._msgs.get(decoded.name)  # type: ignore[arg-type]
        accepted = self.monitor.update(decoded, t_s)
        if st is None:
            return False  # a known frame we do not watch (our own TX echo, CTRL_CMD)
        if not accepted:
            if status is FrameStatus.BAD_CRC:
                st.bad_crc += 1
                self._events |= FaultBit.RX_CRC
            elif status is FrameStatus.BAD_DLC:
                st.bad_dlc += 1
                self._events |= FaultBit.RX_DLC_OR_UNKNOWN
            else:
                st.bad_counter += 1
                self._events |= FaultBit.RX_COUNTER
            return False
        sig = decoded.signals
        reason: str | None = None
        if decoded.counter is not None and decoded.counter == st.prev_counter:
            # RxMonitor restarts the sequence after a timeout and accepts any counter; the same counter
            # as the last accepted frame is still a repeat (a sender whose counter froze)
            st.bad_counter += 1
            self._events |= FaultBit.RX_COUNTER
            self._count("repeat_after_gap")
            st.frame_bits = int(FaultBit.RX_COUNTER)
            st.frame_reason = f"counter {decoded.counter} repeated across a gap"
            return False
        name = st.name
        if name != "BENCH_STATUS":  # (a status frame only once its values are used, below)
            self._builder.accept(name, sig)  # clutch-1 carry-forward state (shared with the replay)
        for signal, lo, hi in st.ranges:
            v = sig[signal]
            if not lo <= v <= hi:
                reason = f"{signal} = {v:.6g} outside [{lo:g}, {hi:g}]"
                self._count("range")
                break
        prev, counter = st.prev, decoded.counter
        if prev is not None and st.gradients and t_s - st.prev_t <= st.timeout_s:
            steps = 1 if counter is None or st.prev_counter is None else (counter_delta(counter, st.prev_counter) or 1)
            for signal, max_step in st.gradients:
                change = abs(sig[signal] - prev[signal])
                if change > max_step * steps and reason is None:
                    reason = f"{signal} changed by {change:.4g} in {steps} frame(s) (> {max_step:g} per frame)"
                    self._count("gradient")
        st.prev, st.prev_counter, st.prev_t = sig, counter, t_s
        for det in st.stuck:
            ref = self._reference(det, sig)
            if det.feed(sig[det.signal], ref) and reason is None:
                reason = f"{det.signal} stuck at {det.last:.6g} for {det.run} frames"
                self._count("stuck")
        if name == "BENCH_SPEED" and reason is None:
            reason = self.speeds.wheel(sig["Clutch2Speed"], sig["WheelSpeed"]) or self.speeds.slip2(
                sig["PsSpeed"], sig["Clutch2Speed"], self._expect
            )
            if reason is not None:
                self._count("speeds")
        outlier = False
        if name == "BENCH_STATUS":
            self._bench_state(sig)
            if self._pending is not None:  # the status before it found no speed frame to be checked against
                self._unchecked("no BENCH_SPEED within speed_skew_max_s after it")
            if reason is None:
                outlier = self._cross_check(sig, t_s)
        elif name == "BENCH_SPEED" and self._pending is not None:
            self._check_pending(sig, t_s, reason)
        st.frame_bits = 0 if reason is None else int(FaultBit.PLAUSIBILITY)
        st.frame_reason = reason
        if reason is None and not outlier and not (self._cross_bits and name in ("BENCH_SPEED", "BENCH_STATUS")):
            st.good = sig
            self.last_plausible = True
            if name == "BENCH_STATUS":  # the carry-forward restarts from this clutch-1 speed only when it is used
                self._builder.accept(name, sig)
        return True

    def _reference(self, det: StuckDetector, sig: Mapping[str, float]) -> float | None:
        excite = det.rule.excite
        if not excite:
            return None
        if det.ref_frame is None:
            return self._cmd.get(excite)
        if det.ref_frame == det.frame:
            return sig.get(det.ref_signal)  # type: ignore[arg-type]
        return self.monitor.values(det.ref_frame).get(det.ref_signal) if det.ref_frame in self._msgs else None  # type: ignore[arg-type]

    def _count(self, kind: str) -> None:
        self.plausibility_rejects[kind] = self.plausibility_rejects.get(kind, 0) + 1

    def _foreign(self, t_s: float, wall_s: float | None = None) -> None:
        """A frame of no DBC message (unknown ID, remote, CAN FD-mismatched): fills the unknown-ID level."""
        self._leak_unknown(t_s)
        if wall_s is not None and math.isfinite(wall_s):  # (a stamp is the receiver's; never trust a non-finite one)
            last, self._unknown_wall = self._unknown_wall, wall_s
            if last is not None and wall_s > last:  # the wall clock ran longer than the cycle clock: leak the rest
                extra = self.params.rx.unknown_id_leak_per_s * (wall_s - last) - self._leaked_since_wall
                if extra > 0.0:
                    self._unknown_level = max(0.0, self._unknown_level - extra)
            self._leaked_since_wall = 0.0
        self._unknown_level += 1.0

    def leak_idle(self, elapsed_s: float) -> None:
        """Leak the unknown-ID level by ``elapsed_s`` of wall time while no cycle runs (lockstep,
        before the first sensor set: the cycle clock stands still)."""
        if elapsed_s > 0.0:
            self._leak(self.params.rx.unknown_id_leak_per_s * elapsed_s)

    def _leak_unknown(self, t_s: float) -> None:
        last = self._unknown_t
        self._unknown_t = t_s
        if last is not None and t_s > last:
            self._leak(self.params.rx.unknown_id_leak_per_s * (t_s - last))

    def _leak(self, amount: float) -> None:
        self._unknown_level = max(0.0, self._unknown_level - amount)
        self._leaked_since_wall += amount

    def _bench_state(self, sig: Mapping[str, float]) -> None:
        state = self.bench_state = int(sig["BenchState"])
        lost = int(sig["CtrlHeartbeatLost"])
        if state == BenchState.SAFE_STATE or lost:
            self._bench_bits = int(FaultBit.BENCH_SAFE_STATE)
            self._bench_reason = "bench reports its safe state" + (" (controller heartbeat lost)" if lost else "")
        else:
            self._bench_bits = 0
            self._bench_reason = None

    def _cross_check(self, status: Mapping[str, float], t_s: float) -> bool:
        """Speeds vs. ratios at an accepted BENCH_STATUS, against the latest plausible BENCH_SPEED; True when its
        values are not used now (this check found them implausible, verdict or not, or it is pending).

        Without a consistent speed snapshot (the latest BENCH_SPEED implausible or older than ``speed_skew_max_s``:
        the first status of a run, a status after a gap) the check waits for the next BENCH_SPEED within
        ``speed_skew_max_s`` (:meth:`_check_pending`); its values are used only once it passed. (They were used
        unchecked.)
        """
        sp = self._msgs["BENCH_SPEED"]
        if sp.frame_bits or self.monitor.age_s("BENCH_SPEED", t_s) > self._skew_s:
            self._pending = (status, t_s)
            return True
        return self._ratio_verdict(self.speeds.ratios(*self._speed_args(self.monitor.values("BENCH_SPEED"), status)))

    def _speed_args(self, speed: Mapping[str, float], status: Mapping[str, float]) -> tuple[float, float, float, int | None]:
        return speed["PsSpeed"], status["Clutch1Speed"], speed["Clutch2Speed"], self._expect

    def _check_pending(self, speed: Mapping[str, float], t_s: float, speed_reason: str | None) -> None:
        """A BENCH_SPEED after a status that waited for one: checked against it when it is plausible and within
        ``speed_skew_max_s``; then the status's values are used (the carry-forward restarts from it, paired with
        this frame as the bench's order pairs it), else the status stays unchecked (:meth:`_unchecked`)."""
        status, t_status = self._pending  # type: ignore[misc]
        if speed_reason is not None or t_s - t_status > self._skew_s:
            self._unchecked("the BENCH_SPEED after it " + ("implausible" if speed_reason else "too late"))
            return
        self._pending = None
        if self._ratio_verdict(self.speeds.ratios(*self._speed_args(speed, status))):
            return
        st = self._msgs["BENCH_STATUS"]
        if st.frame_bits == 0:
            st.good = status
            self._builder.accept("BENCH_STATUS", status)
            self._builder.accept("BENCH_SPEED", speed)

    def _unchecked(self, why: str) -> None:
        """A status whose clutch-1 speed could not be checked: its values are never used, and for the verdict it
        counts as an implausible check (a bench whose statuses cannot be checked faults as one whose are wrong)."""
        self._pending = None
        self._count("ratios_unchecked")
        self._ratio_verdict(f"Clutch1Speed could not be checked against the speeds ({why})")

    def _ratio_verdict(self, reason: str | None) -> bool:
        """One ratio check's outcome into the verdict: ``ratio_confirm_checks`` implausible among the last
        ``ratio_confirm_window`` checks, or ``ratio_longterm_checks`` among the last ``ratio_longterm_window``
        (a sensor wrong at every 4th check never fills the short window); True when the status's values are not
        to be used (implausible, verdict or not)."""
        recent, long = self._cross_recent, self._cross_long
        recent.append(reason is not None)
        long.append(reason is not None)
        if reason is None:
            self._cross_bits = 0
            self._cross_reason = None
            return False
        bad, bad_long = sum(recent), sum(long)
        if bad_long >= self._cross_long_n and bad < self._cross_confirm:  # rare but recurring: a sensor wrong at every 4th check
            bad, recent = bad_long, long
        elif bad < self._cross_confirm:
            # one sample pair: an encoder's noise tail near standstill (an M/T window of one or two edges) reaches
            # the tolerance about once in a few thousand checks; an intermittent or broken sensor does so again
            self._count("ratios_unconfirmed")
            self._events |= FaultBit.PLAUSIBILITY
            return True
        if not self._cross_bits:
            self._count("ratios")
        self._cross_bits = int(FaultBit.PLAUSIBILITY)
        short_one = self._cross_confirm == 1 and recent is self._cross_recent
        self._cross_reason = reason if short_one else f"{reason} ({bad} of the last {len(recent)} checks)"
        return True

    # -- per cycle ---------------------------------------------------------------------------

    def evaluate(self, t_s: float, expect_locked: int | None = None, sample_t_s: float | None = None) -> RxResult:
        """The verdict at ``t_s``. ``expect_locked``: clutch (1, 2) the shift phase says is closed; ``sample_t_s``:
        the Measurement's time (the core's clock: the cycle's sample time), default ``t_s``."""
        self._expect = expect_locked
        hold_max = self.params.rx.hold_max_cycles
        fault = warn = 0
        held: list[str] = []
        reasons: dict[str, str] = {}
        reason_of = self.monitor.reason
        set_bits = self._set_skew(t_s)
        for name in self._required:
            st = self._msgs[name]
            why = reason_of(name, t_s)
            bits = 0
            if why is not None:
                # the kinds of bad frames since the message was last usable: the root cause of a timeout too
                bits = (
                    (FaultBit.RX_CRC if st.bad_crc else 0)
                    | (FaultBit.RX_COUNTER if st.bad_counter else 0)
                    | (FaultBit.RX_DLC_OR_UNKNOWN if st.bad_dlc else 0)
                )
                if why.startswith(_TIMEOUT_PREFIXES):
                    bits |= FaultBit.RX_TIMEOUT
                    if name == "BENCH_STATUS":
                        bits |= FaultBit.BENCH_HEARTBEAT_LOST
                else:  # bad-frame window
                    bits = bits or FaultBit.RX_COUNTER
            plaus = st.frame_bits | (set_bits if name in self._set else 0)
            if self._cross_bits and name in ("BENCH_SPEED", "BENCH_STATUS"):
                plaus |= self._cross_bits
                why = why or self._cross_reason
            if plaus:
                bits |= plaus
                why = why or st.frame_reason
            if not bits:
                st.hold = 0
                st.bad_crc = st.bad_counter = st.bad_dlc = 0
                continue
            st.hold += 1
            reasons[name] = why or "not usable"
            if st.good is None:
                fault |= bits
            elif st.hold > hold_max:
                fault |= bits | FaultBit.HOLD_LIMIT
                reasons[name] += f" (held {st.hold - 1} cycles, limit {hold_max})"
            else:
                warn |= bits
                held.append(name)
        if set_bits:
            reasons["sensor_set"] = self._set_reason or "sensor set skewed"
        if self._bench_bits and self.monitor.valid("BENCH_STATUS", t_s):
            fault |= self._bench_bits
            reasons["BENCH_STATUS"] = self._bench_reason or "bench safe state"
        self._leak_unknown(t_s)
        if self._unknown_level >= self.params.rx.unknown_id_limit:
            fault |= FaultBit.RX_DLC_OR_UNKNOWN
            reasons["unknown_ids"] = f"unknown-ID frame level {self._unknown_level:.0f} >= {self.params.rx.unknown_id_limit:g}"
        warn |= self._events
        self._events = 0
        m = self._measurement(t_s if sample_t_s is None else sample_t_s)
        return RxResult(
            ok=not fault and m is not None,
            fault_bits=int(fault),
            warn_bits=int(warn) & ~int(fault),
            measurement=m,
            held=tuple(held),
            reasons=MappingProxyType(reasons) if reasons else _EMPTY,
        )

    def _set_skew(self, t_s: float) -> int:
        """PLAUSIBILITY when the sensor set's latest counters left their first alignment by more than allowed.

        Only frames that arrived within the last 1.5 cycle times are compared (a frame that is
        merely missing lags legitimately; freshness and the hold bound judge it).
        """
        names = self._set
        mon = self.monitor
        if not names:
            return 0
        counters = [mon.counter(n) for n in names]
        if self._set_offsets is None:
            if all(mon.valid(n, t_s) for n in names) and all(c is not None for c in counters):
                c0 = counters[0]
                self._set_offsets = tuple(counter_delta(c, c0) for c in counters)  # type: ignore[operator]
            return 0
        age = mon.age_s
        recent = [
            counter_delta(c, off)
            for n, c, off, young in zip(names, counters, self._set_offsets, self._set_recent_s)
            if c is not None and age(n, t_s) <= young
        ]
        worst = 0  # the largest circular distance of any two (min(d, M - d) is symmetric: each pair once)
        for i, a in enumerate(recent):
            for b in recent[i + 1:]:
                d = counter_delta(a, b)
                d = min(d, COUNTER_MODULO - d)
                if d > worst:
                    worst = d
        if worst <= self._set_max:
            return 0
        self._count("set_skew")
        self._set_reason = f"sensor set counters {counters} skewed by {worst} frames (alignment {list(self._set_offsets)})"
        return int(FaultBit.PLAUSIBILITY)

    def _measurement(self, t_s: float) -> Measurement | None:
        msgs = self._msgs
        sp, act, tq, st = (msgs[n].good for n in REQUIRED_INPUTS)
        if sp is None or act is None or tq is None or st is None:
            return None
        # Clutch1Speed comes every 10 ms; in between it is carried forward with the 1 ms clutch-2
        # speed (both input shafts are geared to the output shaft), exactly as the replay does
        return self._builder.measurement(
            {"BENCH_SPEED": sp, "BENCH_ACTUATOR": act, "BENCH_TORQUE": tq, "BENCH_STATUS": st}, t_s
        )

    # -- queries -----------------------------------------------------------------------------

    def supervisor(self, t_s: float) -> Mapping[str, float] | None:
        """Latest accepted SUPERVISOR_REQ values while that message is valid, else None."""
        if SUPERVISOR_FRAME not in self._msgs or not self.monitor.valid(SUPERVISOR_FRAME, t_s):
            return None
        return self.monitor.values(SUPERVISOR_FRAME)

    def detect_bound_s(self, name: str) -> float:
        """Worst-case time from the last good frame of ``name`` to the fault when it stops.

        ``timeout_factor * cycle`` until stale, ``hold_max_cycles`` held cycles, the faulting cycle,
        and one cycle of quantisation (the check runs once per controller period).
        """
        return self.e2e.timeout_factor * self.codec.cycle_time_s(name) + (self.params.rx.hold_max_cycles + 2) * self.dt_s

    def stats(self) -> dict[str, Any]:
        doc: dict[str, Any] = self.monitor.stats().as_dict()
        doc["plausibility_rejects"] = dict(self.plausibility_rejects)
        doc["unknown_frames"] = self.unknown_frames
        return doc

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._msgs)


"""Controller service on a python-can virtual bus, driven frame by frame by a hand-written bench,
and the timing helpers (absolute-deadline ticker, lockstep set/cycle counting)."""

from __future__ import annotations

import csv
import inspect
import json
import math
import uuid
from dataclasses import replace
from pathlib import Path

import can
import pytest

from brdct_hil import cli
from brdct_hil.bus.codec import BusCodec
from brdct_hil.bus.contract import BenchState, CtrlMode, FaultBit
from brdct_hil.bus.e2e import counter_of, next_counter
from brdct_hil.bus.interfaces import load_node_config, open_bus
from brdct_hil.bus.timing import CycleCount, DeadlineTicker, LockstepSet, percentiles
from brdct_hil.control.controller import Command
from brdct_hil.control.shift import Phase
from brdct_hil.safety.config import load_safety
from brdct_hil.service import ControllerService

W_PS = 250 * 2 * math.pi / 60
# the hand-written bench below sends noise-free constant values, which the safety layer's stuck-at
# check would (rightly) flag after 50 frames; it is tested in tests/test_rx_checks.py
SAFETY = replace(load_safety(), stuck=replace(load_safety().stuck, enabled=False))


class Bench:
    """A minimal bench + supervisor on the bus: encodes frames like the real ones."""

    def __init__(self, codec: BusCodec, bus: can.BusABC) -> None:
        self.codec, self.bus = codec, bus
        self.counters: dict[str, int] = {}
        self.w = W_PS  # input shaft and clutch-1 speed (clutch 1 locked, first gear)

    def send(self, name: str, signals: dict, counter: int | None = None, *, raw: bytes | None = None, frame_id: int | None = None) -> None:
        if counter is None:
            counter = self.counters.get(name, 0)
            self.counters[name] = next_counter(counter)
        data = raw if raw is not None else self.codec.encode(name, signals, counter)
        fid = frame_id if frame_id is not None else self.codec.frame_id(name)
        self.bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))

    def supervisor(self, shift: int = 1, mode: int = 1, reset: int = 0) -> None:
        self.send("SUPERVISOR_REQ", {"ShiftRequest": shift, "ModeRequest": mode, "ResetRequest": reset})

    def status(self, state: int = 0) -> None:
        self.send("BENCH_STATUS", {"Clutch1Speed": self.w, "BenchState": state, "CtrlHeartbeatLost": 0,
                                   "Clutch1Temp": 363.15, "Clutch2Temp": 363.15})

    def sensor_set(self, k: int, w_ps: float | None = None) -> None:
        tag = counter_of(k)
        w = self.w
        self.send("BENCH_SPEED", {"PsSpeed": w if w_ps is None else w_ps, "Clutch2Speed": w * 8.34 / 15.4, "WheelSpeed": w / 15.4}, tag)
        self.send("BENCH_ACTUATOR", {"Act1Angle": 0.05, "Act2Angle": 0.0, "Act1Force": 250.0, "Act2Force": 0.0}, tag)
        self.send("BENCH_TORQUE", {"PsTorque": 17.0, "DriveTorque": 250.0}, tag)

    def cycle(self, k: int, *, status: bool | None = None) -> None:
        if status or (status is None and k % 10 == 0):
            self.status()
        self.sensor_set(k)

    def received(self) -> list[tuple[str, dict, int]]:
        out = []
        while (m := self.bus.recv(0.0)) is not None:
            d = self.codec.decode(m.arbitration_id, m.data)
            out.append((d.name, d.signals, d.counter))
        return out


@pytest.fixture
def rig(tmp_path: Path, codec: BusCodec, ctrl_cfg, feedback):  # type: ignore[no-untyped-def]
    node = load_node_config()
    node = replace(node, bus=replace(node.bus, channel=f"svc-{uuid.uuid4()}"), runlog=replace(node.runlog, format="log"),
                   rx=replace(node.rx, timeout_factor=3.0))
    buses = [open_bus(node.bus), open_bus(node.bus)]
    svc = ControllerService(node, buses[0], tmp_path, ctrl_cfg=ctrl_cfg, feedback=feedback, codec=codec, safety=SAFETY)
    svc.open()
    yield svc, Bench(codec, buses[1]), tmp_path
    svc.close()
    for b in buses:
        b.shutdown()


def _step(svc: ControllerService, bench: Bench, k: int, **kw) -> list[tuple[str, dict, int]]:
    bench.cycle(k, **kw)
    svc.poll()
    return bench.received()


def test_cycle_is_one_screen() -> None:
    src = inspect.getsource(ControllerService.cycle)
    assert len(src.splitlines()) <= 12
    for stage in ("rx_check", "measurement", "core", "gate", "transmit"):
        assert f"self.{stage}(" in src


def test_lockstep_reply_status_first_same_counter(rig) -> None:  # type: ignore[no-untyped-def]
    svc, bench, out = rig
    bench.received()  # idle heartbeats before the first set
    bench.supervisor()
    for k in range(12):
        got = _step(svc, bench, k)
        names = [g[0] for g in got]
        if k == 0 and names[:2] == ["CTRL_STATUS", "CTRL_STATUS"]:  # an idle heartbeat just before the first set
            names = names[1:]
        cmd = got[-1]
        assert cmd[0] == "CTRL_CMD" and cmd[2] == counter_of(k)
        assert names == (["CTRL_STATUS", "CTRL_CMD"] if k % 10 == 0 else ["CTRL_CMD"])
        assert int(cmd[1]["CtrlMode"]) == CtrlMode.LOCKSTEP
        assert (cmd[1]["PmsmTorqueCmd"], cmd[1]["Act1ForceCmd"], cmd[1]["Act2ForceCmd"]) == (17.0, 250.0, 0.0)
        if k % 10 == 0:
            st = [g for g in got if g[0] == "CTRL_STATUS"][-1][1]
            assert st["CycleCounter"] == k and st["Armed"] == 1 and st["FaultBits"] == 0
    assert svc.k == 11 and svc.armed and svc.ctrl.phase == Phase.FIRST_GEAR
    svc.flush()
    rows = list(csv.DictReader(open(out / "ctrl_trace.csv", encoding="utf-8")))
    assert [int(r["k"]) for r in rows] == list(range(12)) and float(rows[5]["t_s"]) == pytest.approx(0.005)


def test_safe_until_run_requested(rig) -> None:  # type: ignore[no-untyped-def]
    svc, bench, _ = rig
    bench.received()
    for k in range(3):
        cmd = _step(svc, bench, k)[-1][1]
        assert int(cmd["CtrlMode"]) == CtrlMode.SAFE and cmd["PmsmTorqueCmd"] == 0.0 and cmd["Act1ForceCmd"] == 0.0
    assert not svc.armed and svc.fault == 0
    bench.supervisor()
    cmd = _step(svc, bench, 3)[-1][1]
    assert int(cmd["CtrlMode"]) == CtrlMode.LOCKSTEP and cmd["PmsmTorqueCmd"] == 17.0


def test_armed_on_a_bench_still_in_init_holds_the_first_gear_command_and_the_core_starts_with_the_bench(rig, caplog) -> None:  # type: ignore[no-untyped-def]
    """The core's first sample is the bench's first running one: while BENCH_STATUS says INIT (the virtual bench holds
    its operating point until it sees an armed CTRL_CMD) the armed service sends the first-gear command without a core
    step (a step on the held point fed the tare and the estimator a sample the lockstep run has not)."""
    svc, bench, out = rig
    bench.received()
    bench.supervisor()
    steps: list[float] = []
    real_step = svc.ctrl.step
    svc.ctrl.step = lambda m: (steps.append(m.t_s), real_step(m))[1]  # type: ignore[method-assign]
    for k in range(5):
        bench.status(BenchState.INIT)
        bench.sensor_set(k)
        svc.poll()
        cmd = bench.received()[-1][1]
        assert svc.armed and int(cmd["CtrlMode"]) == CtrlMode.LOCKSTEP
        assert (cmd["PmsmTorqueCmd"], cmd["Act1ForceCmd"], cmd["Act2ForceCmd"]) == (17.0, 250.0, 0.0)
    assert steps == [] and svc.bench_init_cycles == 5 and svc.ctrl.tare is not None and svc.ctrl.tare._t0 is None
    for k in range(5, 8):
        bench.status(BenchState.NORMAL)
        bench.sensor_set(k)
        svc.poll()
        cmd = bench.received()[-1][1]
        assert (cmd["PmsmTorqueCmd"], cmd["Act1ForceCmd"], cmd["Act2ForceCmd"]) == (17.0, 250.0, 0.0)
    assert steps == pytest.approx([0.005, 0.006, 0.007]) and svc.bench_init_cycles == 5
    for k in range(8, 10):  # INIT again once the core ran: it goes on (a freeze left holes in its clock), said once
        bench.status(BenchState.INIT)
        bench.sensor_set(k)
        svc.poll()
    assert steps == pytest.approx([0.005, 0.006, 0.007, 0.008, 0.009]) and svc.bench_init_cycles == 5
    assert sum("reports INIT after the core started" in r.message for r in caplog.records) == 1
    assert svc.result().bench_init_cycles == 5
    svc.close()  # the replay's re-run keeps the same rule (core_waits_for_bench): its log, re-run
    assert cli.main(["replay", str(out / "runlog.log"), "--out", str(out / "replay"), "--no-plots"]) == 0
    rr = json.loads((out / "replay" / "replay_summary.json").read_text())["rerun"]
    assert rr["bench_init_cycles"] == 5 and rr["steps"] == 10 and rr["compared"] == rr["equal"] == 10


def test_a_bench_that_stays_in_init_is_said_as_a_warning(rig, caplog, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """No bound (the bench decides when it runs), but never silent: a review held 3000 cycles with only an info line."""
    import brdct_hil.service as service_mod

    monkeypatch.setattr(service_mod, "_BENCH_INIT_WARN_CYCLES", 4)
    svc, bench, _ = rig
    bench.received()
    bench.supervisor()
    for k in range(6):
        bench.status(BenchState.INIT)
        bench.sensor_set(k)
        svc.poll()
    warned = [r for r in caplog.records if r.levelname == "WARNING" and "still reports INIT" in r.message]
    assert len(warned) == 1 and "armed for 4 cycles" in warned[0].message and svc.bench_init_cycles == 6


def test_the_core_runs_on_the_cycle_sample_time_and_freshness_on_the_receive_time(rig) -> None:  # type: ignore[no-untyped-def]
    """Realtime passes the cycle's wall time for freshness (``t_rx``); the core's clock stays the sample time (its
    phase timers and tare window ran on each cycle's wake jitter before)."""
    svc, bench, _ = rig
    bench.received()
    bench.supervisor()
    for k in range(3):
        _step(svc, bench, k, status=True)
    seen: list[float] = []
    real_step = svc.ctrl.step
    svc.ctrl.step = lambda m: (seen.append(m.t_s), real_step(m))[1]  # type: ignore[method-assign]
    svc.cycle(0.003, 3, t_rx=0.00337)
    assert seen == [0.003]
    for k in range(4, 9):  # the same frames judged 1 s later: stale (RX timeout once the hold is used up)
        svc.cycle(k * 1e-3, k, t_rx=1.0 + k * 1e-3)
    assert svc.fault & FaultBit.RX_TIMEOUT and not svc.armed
    assert all(t == pytest.approx(k * 1e-3) for k, t in zip(range(3, 9), seen))  # held cycles still on the sample clock


def test_stale_input_aborts_latches_and_reset_rearms(rig) -> None:  # type: ignore[no-untyped-def]
    svc, bench, _ = rig
    bench.received()
    bench.supervisor()
    for k in range(31):  # BENCH_STATUS (10 ms, stale after 30 ms) only at k = 0
        cmd = _step(svc, bench, k, status=(k == 0))[-1][1]
    assert svc.armed and int(cmd["CtrlMode"]) == CtrlMode.LOCKSTEP  # age 30 ms: still fresh
    k = 31
    while svc.armed:  # stale from k = 31, held at most hold_max_cycles, then the fault
        cmd = _step(svc, bench, k, status=False)[-1][1]
        k += 1
    assert (k - 1) * 1e-3 <= svc.safety.detect_bound_s("BENCH_STATUS") + 1e-9
    assert svc.fault & FaultBit.RX_TIMEOUT and svc.fault & FaultBit.HOLD_LIMIT and svc.ctrl.phase == Phase.ABORTED
    # the safe ramp, sent live: PMSM torque to zero first, the actuators only then
    assert int(cmd["CtrlMode"]) == CtrlMode.LOCKSTEP and cmd["PmsmTorqueCmd"] < 17.0 and cmd["Act1ForceCmd"] == 250.0
    while int(cmd["CtrlMode"]) != CtrlMode.SAFE:
        cmd = _step(svc, bench, k, status=True)[-1][1]
        assert cmd["Act1ForceCmd"] == 250.0 or cmd["PmsmTorqueCmd"] == 0.0
        k += 1
    assert (cmd["PmsmTorqueCmd"], cmd["Act1ForceCmd"], cmd["Act2ForceCmd"]) == (0.0, 0.0, 0.0)
    while k % 10:  # inputs fresh again: still latched
        cmd = _step(svc, bench, k, status=True)[-1][1]
        assert int(cmd["CtrlMode"]) == CtrlMode.SAFE
        k += 1
    got = _step(svc, bench, k)  # CTRL_STATUS reports the latched reason and the aborted phase
    assert got[0][0] == "CTRL_STATUS" and got[0][1]["FaultBits"] & FaultBit.RX_TIMEOUT and got[0][1]["ShiftPhase"] == 5
    bench.supervisor(reset=1)  # too early: the inputs have not been fresh for rearm_fresh_s yet
    cmd = _step(svc, bench, k + 1, status=True)[-1][1]
    assert svc.fault and not svc.armed and int(cmd["CtrlMode"]) == CtrlMode.SAFE
    bench.supervisor(reset=0)
    k0 = k + 2
    for k in range(k0, k0 + round(SAFETY.safe_state.rearm_fresh_s / 1e-3)):
        _step(svc, bench, k, status=True)
    bench.supervisor(reset=1)
    cmd = _step(svc, bench, k + 1, status=True)[-1][1]
    assert svc.fault == 0 and svc.armed and svc.ctrl.phase == Phase.FIRST_GEAR
    assert int(cmd["CtrlMode"]) == CtrlMode.LOCKSTEP and cmd["PmsmTorqueCmd"] == 17.0


def test_bad_frames_counted_and_ignored(rig, codec: BusCodec) -> None:  # type: ignore[no-untyped-def]
    svc, bench, out = rig
    bench.received()
    bench.supervisor()
    _step(svc, bench, 0)
    good = codec.encode("BENCH_SPEED", {"PsSpeed": 600.0, "Clutch2Speed": 1.0, "WheelSpeed": 1.0}, 1)
    bad_crc = bytes(good[:7]) + bytes([good[7] ^ 0x5A])
    bench.send("", {}, raw=bad_crc, frame_id=0x110)  # bad CRC, absurd values
    bench.send("", {}, raw=good[:6], frame_id=0x110)  # wrong DLC
    bench.send("", {}, raw=b"\x11\x22\x33", frame_id=0x7F0)  # unknown ID
    bench.send("", {}, raw=codec.encode("BENCH_TORQUE", {"PsTorque": 99.0, "DriveTorque": 0.0}, 0), frame_id=0x112)  # repeated counter
    for k in range(1, 11):
        _step(svc, bench, k)
    stats = svc.monitor.stats()
    sp = stats.messages["BENCH_SPEED"]
    assert (sp.bad_crc, sp.bad_dlc, sp.ok) == (1, 1, 11)
    assert stats.messages["BENCH_TORQUE"].bad_counter == 1 and dict(stats.unknown_ids) == {0x7F0: 1}
    assert svc.armed and svc.fault == 0  # single bad frames: counted, not a trip
    svc.flush()
    rows = list(csv.DictReader(open(out / "ctrl_trace.csv", encoding="utf-8")))
    assert all(float(r["m_w_ps_rad_s"]) == pytest.approx(W_PS, abs=0.01) for r in rows)  # bad values never used
    assert all(float(r["m_t_ps_nm"]) == pytest.approx(17.0) for r in rows)
    # the events are reported once, in the next CTRL_STATUS (cycle 10)
    bits = svc.events
    assert bits == 0
    log = [ln for ln in open(out / "runlog_decoded.csv", encoding="utf-8")]
    assert sum(",bad_crc," in ln for ln in log) == 1 and sum(",unknown_id," in ln for ln in log) == 1


def test_gate_trips_on_non_finite_command(rig) -> None:  # type: ignore[no-untyped-def]
    svc, bench, _ = rig
    bench.received()
    bench.supervisor()
    _step(svc, bench, 0)
    svc.ctrl.step = lambda m: Command(float("nan"), 250.0, 0.0, Phase.FIRST_GEAR)  # type: ignore[method-assign]
    cmd = _step(svc, bench, 1)[-1][1]
    assert svc.fault & FaultBit.INTERNAL and not svc.armed
    # the safety layer ramps from the last good command: torque first (live), then CtrlMode safe
    assert int(cmd["CtrlMode"]) == CtrlMode.LOCKSTEP and cmd["PmsmTorqueCmd"] == 16.0 and cmd["Act1ForceCmd"] == 250.0
    k = 2
    while int(cmd["CtrlMode"]) != CtrlMode.SAFE:
        cmd = _step(svc, bench, k)[-1][1]
        k += 1
    assert cmd["PmsmTorqueCmd"] == 0.0 and k < 40


def test_supervisor_stop_ends_the_service(rig) -> None:  # type: ignore[no-untyped-def]
    svc, bench, _ = rig
    bench.received()
    bench.supervisor()
    for k in range(3):
        _step(svc, bench, k)
    bench.supervisor(shift=0, mode=0)
    svc.poll()
    assert svc.done and svc.end_reason == "supervisor stop" and not svc.armed
    assert svc.fault & FaultBit.SUPERVISOR_STOP


def _supervisor_stop(bench: Bench) -> bytes:
    """A valid SUPERVISOR_REQ ``ModeRequest = stop`` payload with the next counter (accepted if it were that frame)."""
    counter = bench.counters.get("SUPERVISOR_REQ", 0)
    bench.counters["SUPERVISOR_REQ"] = next_counter(counter)
    return bench.codec.encode("SUPERVISOR_REQ", {"ShiftRequest": 0, "ModeRequest": 0, "ResetRequest": 0}, counter)


def _start_shift(svc: ControllerService, bench: Bench) -> int:
    """Arm, then run at 320 rpm (above the 300 rpm trigger) until the shift is under way; the next cycle."""
    bench.received()
    bench.supervisor()
    bench.w = 320 * 2 * math.pi / 60
    for k in range(40):
        _step(svc, bench, k)
        if svc.ctrl.phase == Phase.TORQUE_PHASE:
            return k + 1
    raise AssertionError(f"the shift did not start (phase {svc.ctrl.phase})")


def test_issue9_29bit_alias_of_supervisor_req_is_unknown_not_a_stop(rig, codec: BusCodec) -> None:  # type: ignore[no-untyped-def]
    """A 29-bit 0x00000080 carrying a valid SUPERVISOR_REQ stop is no SUPERVISOR_REQ (the DBC's is 11-bit)."""
    svc, bench, out = rig
    k = _start_shift(svc, bench)
    bench.bus.send(can.Message(arbitration_id=codec.frame_id("SUPERVISOR_REQ"), is_extended_id=True, data=_supervisor_stop(bench)))
    for k in range(k, k + 3):
        _step(svc, bench, k)
    assert not svc.done and svc.armed and svc.fault == 0 and not svc.stop_requested
    assert svc.ctrl.phase in (Phase.TORQUE_PHASE, Phase.INERTIA_PHASE)  # the shift goes on
    stats = svc.monitor.stats()
    assert dict(stats.unknown_ids) == {(1 << 32) | 0x80: 1} and stats.as_dict()["unknown_ids"] == {"0x00000080": 1}
    assert stats.messages["SUPERVISOR_REQ"].received == 1  # only the run request
    assert svc.safety.rx.unknown_frames == 1
    svc.flush()
    rows = [r for r in csv.DictReader(open(out / "runlog_decoded.csv", encoding="utf-8")) if r["direction"] == "rx"]
    alias = [r for r in rows if r["id"] == "0x00000080"]
    assert len(alias) == 1 and alias[0]["frame"] == "" and alias[0]["status"] == "unknown_id" and alias[0]["ModeRequest"] == ""
    assert [r["frame"] for r in rows if r["id"] == "0x080"] == ["SUPERVISOR_REQ"]  # the real one, 3 hex digits


def test_issue9_remote_fd_and_error_frames_with_a_dbc_id_are_counted_never_decoded(rig, codec: BusCodec) -> None:  # type: ignore[no-untyped-def]
    svc, bench, out = rig
    k = _start_shift(svc, bench)
    sup = codec.frame_id("SUPERVISOR_REQ")
    bench.bus.send(can.Message(arbitration_id=sup, is_extended_id=False, is_fd=True, data=_supervisor_stop(bench)))
    bench.bus.send(can.Message(arbitration_id=sup, is_extended_id=False, is_remote_frame=True, dlc=3))
    bench.bus.send(can.Message(arbitration_id=0x080, is_extended_id=False, is_error_frame=True, data=bytes(8)))  # CAN_ERR_BUSERROR
    for k in range(k, k + 3):
        _step(svc, bench, k)
    assert not svc.done and svc.armed and svc.fault == 0 and svc.ctrl.phase in (Phase.TORQUE_PHASE, Phase.INERTIA_PHASE)
    stats = svc.monitor.stats()
    assert stats.as_dict()["not_data_frames"] == {"fd_mismatch": {"0x080": 1}, "remote_frame": {"0x080": 1}}
    assert stats.messages["SUPERVISOR_REQ"].received == 1 and stats.messages["SUPERVISOR_REQ"].bad_dlc == 0
    assert stats.unknown_ids == {} and svc.safety.health.error_frames == 1  # the error frame: bus health
    svc.flush()
    counts = svc.runlog.counts["rx"]  # type: ignore[union-attr]
    assert (counts["fd_mismatch"], counts["remote_frame"], counts["error_frame"]) == (1, 1, 1)
    rows = [r for r in csv.DictReader(open(out / "runlog_decoded.csv", encoding="utf-8")) if r["id"] == "0x080"]
    assert [(r["frame"], r["status"]) for r in rows] == [
        ("SUPERVISOR_REQ", "ok"), ("", "fd_mismatch"), ("", "remote_frame"), ("", "error_frame")]


def test_realtime_ticks_without_a_bench(tmp_path: Path, codec: BusCodec, ctrl_cfg, feedback) -> None:  # type: ignore[no-untyped-def]
    node = load_node_config()
    node = replace(node, bus=replace(node.bus, channel=f"rt-{uuid.uuid4()}"), timing=replace(node.timing, mode="realtime"),
                   service=replace(node.service, max_duration_s=0.05))
    bus, peer = open_bus(node.bus), open_bus(node.bus)
    try:
        with ControllerService(node, bus, tmp_path, ctrl_cfg=ctrl_cfg, feedback=feedback, codec=codec) as svc:
            res = svc.run()
        assert res.end_reason == "max_duration_s reached" and res.armed_cycles == 0
        assert res.timing is not None and res.timing["ticks"] + res.timing["skipped"] == res.cycles >= 45
        frames = []
        while (m := peer.recv(0.0)) is not None:
            frames.append(codec.decode(m.arbitration_id, m.data))
        cmds = [f for f in frames if f.name == "CTRL_CMD"]
        assert len(cmds) == res.timing["ticks"] + 1 and all(int(f.signals["CtrlMode"]) == CtrlMode.SAFE for f in cmds)
        assert [f.counter for f in cmds[:17]] == [*range(16), 0]  # realtime: rolling counter per frame
    finally:
        bus.shutdown()
        peer.shutdown()


# -- timing helpers ---------------------------------------------------------------------------


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_ticker_absolute_deadlines_no_drift() -> None:
    clk = FakeClock()
    tk = DeadlineTicker(0.001, clock=clk)
    tk.start()
    for n in range(1000):
        clk.t = 100.0 + n * 0.001 + 0.0003  # every wake 0.3 ms late
        assert tk.tick() == n
        assert not tk.end_cycle()
    assert tk.deadline == pytest.approx(100.0 + 1000 * 0.001, abs=1e-12)  # late wakes do not push the grid
    st = tk.stats()
    assert st.overruns == 0 and st.skipped == 0 and st.lateness_us["p50"] == pytest.approx(300.0)
    assert st.jitter_us["max"] == pytest.approx(0.0, abs=1e-6)


def test_ticker_counts_overruns_and_skips() -> None:
    clk = FakeClock()
    tk = DeadlineTicker(0.001, clock=clk)
    tk.start()
    tk.tick()
    clk.t += 0.0015  # the work of cycle 0 ends after deadline 1
    assert tk.end_cycle() and tk.overruns == 1
    assert tk.tick() == 1  # 0.5 ms late: cycle 1 still runs
    clk.t += 0.0035  # a stall of several periods
    tk.end_cycle()
    assert tk.tick() == 5 and tk.skipped == 3  # deadlines 2..4 passed entirely: resume on the grid
    assert tk.deadline == pytest.approx(100.006)


def test_lockstep_set_and_cycle_count() -> None:
    s = LockstepSet(["A", "B", "C"])
    assert not s.add("A", 3) and not s.add("B", 3) and not s.add("B", 3)
    assert s.add("C", 3) and not s.add("C", 3)  # complete exactly once
    assert not s.add("A", 4) and not s.add("B", 5)  # a mixed set restarts on the new tag
    assert not s.add("X", 5) and not s.add("A", None)
    c = CycleCount()
    assert [c.advance(t) for t in (0, 1, 2, counter_of(15))] == [0, 1, 2, 15]
    assert c.advance(0) == 16 and c.advance(3) == 19 and c.next == 20


def test_percentiles_nearest_rank() -> None:
    p = percentiles([float(v) for v in range(1, 101)])
    assert p == {"p50": 50.0, "p99": 99.0, "max": 100.0}
    assert percentiles([]) == {"p50": None, "p99": None, "max": None}

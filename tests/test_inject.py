"""Fault injection: the SPEC parser, every fault kind on the frames, and detection end to end.

The end-to-end part closes the loop without a bus or a service: plant truth + sensor noise ->
bench frames (DBC-encoded, counters k mod 16) -> :class:`~sim_ecu.inject.Injector` -> the
controller's :class:`~brdct_hil.safety.SafetyLayer` + ShiftController -> CTRL_CMD/CTRL_STATUS ->
the bench (heartbeat watch, its own safe state). Each fault kind must be detected within its
bound and the safe state reached (a reduced, pure fault matrix).
"""

from __future__ import annotations

import heapq
import math
import random
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from brdct_hil.bus.codec import BusCodec, FrameStatus
from brdct_hil.bus.contract import BenchState, CtrlMode, FaultBit
from brdct_hil.bus.e2e import counter_of, next_counter
from brdct_hil.bus.freshness import RxMonitor
from brdct_hil.control.controller import ShiftController
from brdct_hil.params import load_controller
from brdct_hil.safety import SafetyLayer
from brdct_hil.safety.config import load_safety
from sim_ecu.inject import (
    FAULT_KINDS,
    Injector,
    InjectSpecError,
    load_specs,
    parse_spec,
    specs_from_config,
)
from sim_ecu.plant import BrdctPlant, PlantCommand, SensorModel
from sim_ecu.plant_params import load_plant

DT = 1e-3


# -- the SPEC grammar -------------------------------------------------------------------------------


GOOD = {
    "drop:BENCH_SPEED:rate=1.0@1.2s+0.3s": ("drop", "BENCH_SPEED", 1.2, 0.3, {"rate": 1.0, "seed": 0}),
    "stuck:BENCH_ACTUATOR.Act2Force:value=50@1.0s+0.5s": ("stuck", "BENCH_ACTUATOR.Act2Force", 1.0, 0.5, {"value": 50.0}),
    "corrupt_crc:BENCH_TORQUE@1.1s+0.2s": ("corrupt_crc", "BENCH_TORQUE", 1.1, 0.2, {"rate": 1.0, "seed": 0}),
    "silence:*@1.2s+0.3s": ("silence", "*", 1.2, 0.3, {}),
    "babble:0x001:rate_hz=5000@1.0s+0.2s": ("babble", "0x001", 1.0, 0.2, {"rate_hz": 5000.0, "dlc": 8}),
    "heartbeat_loss:CTRL_STATUS@1.3s+0.5s": ("heartbeat_loss", "CTRL_STATUS", 1.3, 0.5, {"rate": 1.0, "seed": 0}),
    "delay:BENCH_TORQUE:delay_s=5ms@1000ms+200ms": ("delay", "BENCH_TORQUE", 1.0, 0.2, {"delay_s": 0.005}),
    "freeze_counter:BENCH_ACTUATOR@1+0.1": ("freeze_counter", "BENCH_ACTUATOR", 1.0, 0.1, {}),
    "noise:BENCH_SPEED.PsSpeed:sigma=2.5,seed=7@0.5s+1e-1s": ("noise", "BENCH_SPEED.PsSpeed", 0.5, 0.1, {"sigma": 2.5, "seed": 7}),
    "out_of_range:BENCH_ACTUATOR.Act1Angle:side=min@2s+inf": ("out_of_range", "BENCH_ACTUATOR.Act1Angle", 2.0, math.inf, {"side": "min"}),
    " babble:BENCH_SPEED:rate_hz=2kHz,dlc=2,data=0xbeef@0s+1s ": ("babble", "BENCH_SPEED", 0.0, 1.0, {"rate_hz": 2000.0, "dlc": 2, "data": b"\xbe\xef"}),
}


@pytest.mark.parametrize("text", list(GOOD))
def test_parse_good_specs(codec: BusCodec, text: str) -> None:
    spec = parse_spec(text)
    kind, target, start, duration, params = GOOD[text]
    assert (spec.kind, spec.target, spec.start_s, spec.duration_s, dict(spec.params)) == (kind, target, pytest.approx(start), duration, params)
    Injector([spec], codec)  # the names exist in the DBC


BAD = {
    "drop:BENCH_SPEED": "missing @START+DURATION",
    "drop:BENCH_SPEED@1.2s": "bad timing",
    "drop:BENCH_SPEED@1.2s+": "bad timing",
    "drop:BENCH_SPEED@-1s+1s": "bad timing",
    "drop:BENCH_SPEED@1s+0s": "DURATION must be > 0",
    "drop:BENCH_SPEED@1min+1s": "bad timing",
    "dorp:BENCH_SPEED@1s+1s": "unknown kind 'dorp'",
    ":BENCH_SPEED@1s+1s": "unknown kind ''",
    "drop@1s+1s": "missing TARGET",
    "drop:BENCH_SPEED:rate=2@1s+1s": "rate=2 must lie within [0, 1]",
    "drop:BENCH_SPEED:rate=x@1s+1s": "rate='x' is not a number",
    "drop:BENCH_SPEED:ratio=1@1s+1s": "unknown key 'ratio' for drop (allowed: rate, seed)",
    "drop:BENCH_SPEED:rate=1,rate=1@1s+1s": "given twice",
    "drop:BENCH_SPEED:rate@1s+1s": "is not key=value",
    "drop:BENCH_SPEED:@1s+1s": "empty parameter list",
    "drop:BENCH_SPEED.PsSpeed@1s+1s": "needs a frame name",
    "stuck:BENCH_SPEED@1s+1s": "needs a FRAME.Signal target",
    "noise:BENCH_SPEED.PsSpeed@1s+1s": "noise needs sigma=",
    "noise:BENCH_SPEED.PsSpeed:sigma=0@1s+1s": "sigma=0 must be > 0",
    "out_of_range:BENCH_SPEED.PsSpeed:side=up@1s+1s": "must be max or min",
    "babble:0x1G@1s+1s": "babble needs an ID",
    "babble:0x001:dlc=9@1s+1s": "dlc=9 must lie within 0..8",
    "babble:0x001:data=zz@1s+1s": "is not hex bytes",
    "heartbeat_loss:*@1s+1s": "heartbeat_loss needs the frame",
    "freeze_counter:BENCH_SPEED:rate=1@1s+1s": "unknown key 'rate' for freeze_counter (allowed: none)",
}

BAD_NAMES = {
    "drop:BENCH_SPEEDX@1s+1s": "no frame 'BENCH_SPEEDX'",
    "stuck:BENCH_SPEED.Nope@1s+1s": "frame BENCH_SPEED has no signal 'Nope'",
    "stuck:BENCH_ACTUATOR.Act2Force:value=5000@1s+1s": "outside the DBC range [-2048, 2047.5]",
    "babble:0x800@1s+1s": "not an 11-bit CAN ID",
    "babble:0x001:dlc=4,data=01@1s+1s": "data has 1 bytes but dlc=4",
    "heartbeat_loss:CTRL_STAT@1s+1s": "no frame 'CTRL_STAT'",
}


@pytest.mark.parametrize("text", list(BAD))
def test_parse_bad_specs_one_clear_line(text: str) -> None:
    with pytest.raises(InjectSpecError) as exc:
        parse_spec(text)
    msg = str(exc.value)
    assert msg.startswith(f"fault spec {text.strip()!r}: ") and BAD[text] in msg and "\n" not in msg


@pytest.mark.parametrize("text", list(BAD_NAMES))
def test_specs_naming_unknown_frames_or_values(codec: BusCodec, text: str) -> None:
    with pytest.raises(InjectSpecError) as exc:
        Injector([text], codec)
    assert BAD_NAMES[text] in str(exc.value) and text in str(exc.value)


SIDE_ERRORS = {
    "drop:CTRL_CMD@1s+1s": "the bench does not send CTRL_CMD, so drop would change nothing",
    "delay:SUPERVISOR_REQ@1s+1s": "the bench does not send SUPERVISOR_REQ",
    "stuck:CTRL_CMD.Act1ForceCmd@1s+1s": "the bench does not send CTRL_CMD",
    "silence:CTRL_STATUS@1s+1s": "the bench does not send CTRL_STATUS",
    "heartbeat_loss:BENCH_SPEED@1s+1s": "the bench sends BENCH_SPEED, it does not receive it",
}


@pytest.mark.parametrize("text", list(SIDE_ERRORS))
def test_issue9_15_faults_on_frames_the_bench_does_not_handle_are_rejected(codec: BusCodec, text: str) -> None:
    with pytest.raises(InjectSpecError) as exc:
        Injector([text], codec)
    msg = str(exc.value)
    assert SIDE_ERRORS[text] in msg and text in msg and "\n" not in msg
    if text.startswith("heartbeat_loss"):
        assert "CTRL_CMD, CTRL_STATUS, SUPERVISOR_REQ" in msg  # what it can hide
    else:
        assert "BENCH_ACTUATOR, BENCH_SPEED, BENCH_STATUS, BENCH_TORQUE" in msg  # what can be injected


def test_issue9_15_softhil_rejects_drop_ctrl_cmd(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    from brdct_hil.cli import main

    assert main(["softhil", "--out", str(tmp_path / "x"), "--no-plot", "--inject", "drop:CTRL_CMD@1s+1s"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "heartbeat_loss:CTRL_CMD" in err[0] and "BENCH_SPEED" in err[0]
    # the kinds and frames that do act are still accepted
    Injector(["drop:BENCH_SPEED@1s+1s", "heartbeat_loss:CTRL_CMD@1s+1s", "babble:CTRL_CMD@1s+1s", "silence:*@1s+1s"],
             BusCodec.default())


def test_specs_from_config_and_file(tmp_path, codec: BusCodec) -> None:  # type: ignore[no-untyped-def]
    assert [s.kind for s in specs_from_config(["drop:BENCH_SPEED@1s+1s", "silence:*@2s+1s"], "x.yaml")] == ["drop", "silence"]
    assert specs_from_config(None, "x.yaml") == []
    with pytest.raises(InjectSpecError, match=r"^x\.yaml: inject: expected a list"):
        specs_from_config("drop:BENCH_SPEED@1s+1s", "x.yaml")
    path = tmp_path / "faults.yaml"
    path.write_text("inject:\n  - drop:BENCH_SPEED@1s+1s\n  - 'corrupt_crc:BENCH_TORQUE@1s'\n")
    with pytest.raises(InjectSpecError) as exc:
        load_specs(path)
    assert str(exc.value).startswith(f"{path}: inject[1]: fault spec 'corrupt_crc:BENCH_TORQUE@1s': bad timing")
    path.write_text("inject: [drop:BENCH_SPEED@1s+1s]\n")
    assert load_specs(path)[0].target == "BENCH_SPEED"
    path.write_text("other: 1\n")
    with pytest.raises(InjectSpecError, match="inject: missing key"):
        load_specs(path)
    path.write_text("inject: [\n")
    with pytest.raises(Exception) as exc2:
        load_specs(path)
    assert type(exc2.value).__name__ == "ConfigError" and "line" in str(exc2.value)


# -- every kind on the frames ------------------------------------------------------------------------


SPEED = {"PsSpeed": 26.0, "Clutch2Speed": 13.5, "WheelSpeed": 1.7}
ACT = {"Act1Angle": 0.054, "Act2Angle": 0.0, "Act1Force": 250.0, "Act2Force": 0.0}


def tx(inj: Injector, codec: BusCodec, t: float, name: str, sig: dict[str, float], counter: int):  # type: ignore[no-untyped-def]
    return inj.apply_tx(t, name, sig, codec.encode(name, sig, counter))


def test_outside_the_window_frames_pass_untouched(codec: BusCodec) -> None:
    inj = Injector([f"{k}:{t}@1s+0.5s" for k, t in (
        ("drop", "BENCH_SPEED"), ("delay", "BENCH_SPEED"), ("corrupt_crc", "*"), ("freeze_counter", "*"),
        ("stuck", "BENCH_SPEED.PsSpeed"), ("out_of_range", "BENCH_SPEED.WheelSpeed"), ("silence", "*"))] +
        ["noise:BENCH_SPEED.PsSpeed:sigma=1@1s+0.5s", "babble:0x001@1s+0.5s", "heartbeat_loss:CTRL_STATUS@1s+0.5s"], codec)  # fmt: skip
    for t in (0.0, 0.999, 1.5, 2.0):
        data = codec.encode("BENCH_SPEED", SPEED, 3)
        assert inj.apply_tx(t, "BENCH_SPEED", SPEED, data) == [(0x110, data, 0.0)]
        assert not inj.apply_rx(t, "CTRL_STATUS")
    assert inj.extra_frames(0.999) == []
    assert all(s["affected"] == 0 for s in inj.stats())
    assert [s.kind for s in inj.active(1.0)] == [s.kind for s in inj.specs]


def test_drop_rate_is_seeded_and_proportional(codec: BusCodec) -> None:
    def dropped(spec: str) -> list[bool]:
        inj = Injector([spec], codec)
        return [tx(inj, codec, 0.001 * k, "BENCH_SPEED", SPEED, counter_of(k)) == [] for k in range(4000)]

    assert all(dropped("drop:BENCH_SPEED@0s+10s"))
    assert not any(dropped("drop:BENCH_SPEED:rate=0@0s+10s"))
    half = dropped("drop:BENCH_SPEED:rate=0.5,seed=3@0s+10s")
    assert 0.45 < sum(half) / len(half) < 0.55 and half == dropped("drop:BENCH_SPEED:rate=0.5,seed=3@0s+10s")
    assert half != dropped("drop:BENCH_SPEED:rate=0.5,seed=4@0s+10s")
    inj = Injector(["drop:BENCH_SPEED@0s+10s"], codec)
    assert tx(inj, codec, 0.0, "BENCH_ACTUATOR", ACT, 0) != []  # other frames untouched


def test_delay_corrupt_freeze(codec: BusCodec) -> None:
    inj = Injector(["delay:BENCH_SPEED:delay_s=5ms@0s+1s"], codec)
    ((fid, data, delay),) = tx(inj, codec, 0.1, "BENCH_SPEED", SPEED, 1)
    assert (fid, delay) == (0x110, 0.005) and data == codec.encode("BENCH_SPEED", SPEED, 1)
    inj = Injector(["corrupt_crc:BENCH_SPEED@0s+1s"], codec)
    ((_, data, _),) = tx(inj, codec, 0.1, "BENCH_SPEED", SPEED, 1)
    good = codec.encode("BENCH_SPEED", SPEED, 1)
    assert codec.decode(0x110, data).status is FrameStatus.BAD_CRC and data[:7] == good[:7] and data[7] == good[7] ^ 0xFF
    inj = Injector(["freeze_counter:BENCH_ACTUATOR@0s+1s"], codec)
    counters = []
    for k in range(5, 30):
        ((_, data, _),) = tx(inj, codec, 0.01 * k / 30, "BENCH_ACTUATOR", ACT, counter_of(k))
        dec = codec.decode(0x111, data)
        assert dec.status is FrameStatus.OK and dec.signals == codec.decode(0x111, codec.encode("BENCH_ACTUATOR", ACT, 0)).signals
        counters.append(dec.counter)
    assert set(counters) == {5}  # valid CRC, the counter stuck at its value at START


def test_signal_faults(codec: BusCodec) -> None:
    def values(spec: str, n: int = 50, sig: dict[str, float] | None = None) -> list[dict[str, float]]:
        inj = Injector([spec], codec)
        out = []
        for k in range(n):
            s = dict(sig or SPEED)
            s["PsSpeed"] += 0.01 * k  # a live signal
            ((_, data, _),) = tx(inj, codec, 0.4 * k / n, "BENCH_SPEED", s, counter_of(k))
            dec = codec.decode(0x110, data)
            assert dec.status is FrameStatus.OK and dec.counter == counter_of(k)  # CRC valid, counter moving
            out.append(dec.signals)
        return out

    assert {v["PsSpeed"] for v in values("stuck:BENCH_SPEED.PsSpeed:value=30@0s+1s")} == {30.0}
    assert {v["PsSpeed"] for v in values("stuck:BENCH_SPEED.PsSpeed@0s+1s")} == {26.0}  # frozen at its value at START
    assert {v["PsSpeed"] for v in values("out_of_range:BENCH_SPEED.PsSpeed@0s+1s")} == {655.35}
    assert {v["WheelSpeed"] for v in values("out_of_range:BENCH_SPEED.WheelSpeed:side=min@0s+1s")} == {-524.288}
    assert {v["PsSpeed"] for v in values("out_of_range:BENCH_SPEED.PsSpeed:value=700@0s+1s" .replace("700", "650"))} == {650.0}
    noisy = values("noise:BENCH_SPEED.PsSpeed:sigma=2@0s+1s", 2000)
    dev = [v["PsSpeed"] - (26.0 + 0.01 * k) for k, v in enumerate(noisy)]
    sd = math.sqrt(sum(d * d for d in dev) / len(dev))
    assert 1.8 < sd < 2.2 and all(v["Clutch2Speed"] == 13.5 for v in noisy)
    clipped = values("noise:BENCH_SPEED.PsSpeed:sigma=500@0s+1s", 200)
    assert all(0.0 <= v["PsSpeed"] <= 655.35 for v in clipped)  # kept inside the DBC range (sendable)


def test_silence_babble_heartbeat_loss_and_stacking(codec: BusCodec) -> None:
    inj = Injector(["silence:*@1s+0.1s"], codec)
    for name, sig in (("BENCH_SPEED", SPEED), ("BENCH_ACTUATOR", ACT)):
        assert tx(inj, codec, 1.05, name, sig, 0) == [] and tx(inj, codec, 1.1, name, sig, 0) != []
    inj = Injector(["silence:BENCH_ACTUATOR@1s+0.1s"], codec)
    assert tx(inj, codec, 1.05, "BENCH_SPEED", SPEED, 0) != [] and tx(inj, codec, 1.05, "BENCH_ACTUATOR", ACT, 0) == []
    inj = Injector(["babble:0x001:rate_hz=5000@1.0s+0.2s"], codec)
    got = []
    for k in range(900, 1300):
        got += inj.extra_frames(k * 1e-3)
    assert len(got) == 1000 and set(got) == {(0x001, bytes(8), 0.0)}
    inj = Injector(["babble:0x001:rate_hz=1e6@0s+10s"], codec, max_burst=100)
    assert len(inj.extra_frames(1.0)) == 100  # bounded per call
    inj = Injector(["heartbeat_loss:CTRL_STATUS@1.3s+0.5s"], codec)
    assert not inj.apply_rx(1.29, "CTRL_STATUS") and inj.apply_rx(1.3, "CTRL_STATUS") and not inj.apply_rx(1.3, "CTRL_CMD")
    assert not inj.apply_rx(1.8, "CTRL_STATUS")
    inj = Injector(["stuck:BENCH_SPEED.PsSpeed:value=1@0s+1s", "corrupt_crc:BENCH_SPEED@0s+1s", "delay:BENCH_SPEED:delay_s=0.002@0s+1s",
                    "delay:BENCH_SPEED:delay_s=0.003@0s+1s"], codec)  # fmt: skip
    ((_, data, delay),) = tx(inj, codec, 0.5, "BENCH_SPEED", SPEED, 2)
    assert delay == pytest.approx(0.005) and codec.decode(0x110, data).status is FrameStatus.BAD_CRC
    fixed = bytearray(data)
    fixed[7] ^= 0xFF
    assert codec.decode(0x110, bytes(fixed)).signals["PsSpeed"] == 1.0
    assert [s["affected"] for s in inj.stats()] == [1, 1, 1, 1]
    assert set(FAULT_KINDS) == {"drop", "delay", "corrupt_crc", "freeze_counter", "stuck", "noise", "out_of_range",
                                "babble", "silence", "heartbeat_loss"}  # fmt: skip


# -- end to end: detected within the bound, safe state reached -----------------------------------


@dataclass
class LoopResult:
    fault_s: float
    tripped_s: float | None
    safe_s: float | None
    bench_safe_s: float | None
    fault_bits: int
    frames_offered: int  # frames the bench wanted to send
    frames_sent: int  # after the injector (dropped ones missing, babble added)
    frames_delivered: int
    phase_at_end: int
    states: list[str] = field(default_factory=list)
    commands: list[tuple[float, float, float, float]] = field(default_factory=list)  # (t, T_ps, F1, F2) sent


def closed_loop(specs: list[str], until_s: float, codec: BusCodec) -> LoopResult:
    """Plant + bench frames + injector + SafetyLayer + core, 1 ms cycles (see the module docstring)."""
    cfg, pc = load_controller(), load_plant()
    safety = SafetyLayer(codec, load_safety(), cfg, t0_s=0.0)
    ctrl = ShiftController(cfg)
    ctrl.request_shift()
    plant, sensors = BrdctPlant(pc), SensorModel(pc)
    sh = cfg.shift
    plant.preload(PlantCommand(sh.t_ps_nm, sh.clamp_force_n, sh.open_force_n))
    n_sub = round(DT / pc.integration_step_s)
    plant.dt = DT / n_sub
    inj = Injector(specs, codec)
    hb = RxMonitor(codec, ["CTRL_STATUS"], timeout_factor=pc.heartbeat_timeout_s / codec.cycle_time_s("CTRL_STATUS"), t0_s=0.0)
    counters = dict.fromkeys(codec.names, 0)
    ranges = {n: {s: codec.signal_range(n, s) for s in codec.signal_names(n)} for n in codec.names}
    queue: list[tuple[float, int, int, bytes]] = []
    seq = 0
    offered = sent = delivered = 0
    bench_safe_s: float | None = None
    bench_cmd = PlantCommand(sh.t_ps_nm, sh.clamp_force_n, sh.open_force_n)
    fault_s = min(parse_spec(s).start_s for s in specs) if specs else math.inf

    def bench_send(name: str, sig: dict[str, float], t: float, counter: int | None = None) -> None:
        nonlocal seq, sent, offered
        offered += 1
        sig = {k: min(max(v, ranges[name][k][0]), ranges[name][k][1]) for k, v in sig.items()}
        if counter is None:
            counter = counters[name]
            counters[name] = next_counter(counter)
        for fid, data, delay in inj.apply_tx(t, name, sig, codec.encode(name, sig, counter)):
            heapq.heappush(queue, (t + delay, seq, fid, data))
            seq += 1
            sent += 1

    commands: list[tuple[float, float, float, float]] = []
    k = 0
    while k * DT < until_s:
        t = k * DT
        # bench: publish the state of t_k
        s = sensors(plant.sensors())
        bench_state = BenchState.SAFE_STATE if bench_safe_s is not None else BenchState.NORMAL
        if k % 100 == 0:
            bench_send("SUPERVISOR_REQ", {"ShiftRequest": 1, "ResetRequest": 0, "ModeRequest": 1}, t)
        if k % 10 == 0:
            bench_send("BENCH_STATUS", {"Clutch1Speed": s.w_c1_rad_s, "BenchState": int(bench_state),
                                        "CtrlHeartbeatLost": int(bench_safe_s is not None), "Clutch1Temp": 363.15, "Clutch2Temp": 363.15}, t)  # fmt: skip
        bench_send("BENCH_SPEED", {"PsSpeed": s.w_ps_rad_s, "Clutch2Speed": s.w_c2_rad_s, "WheelSpeed": s.w_v_rad_s}, t, counter_of(k))
        bench_send("BENCH_ACTUATOR", {"Act1Angle": s.theta1_rad, "Act2Angle": s.theta2_rad, "Act1Force": s.force1_n, "Act2Force": s.force2_n}, t, counter_of(k))
        bench_send("BENCH_TORQUE", {"PsTorque": s.t_ps_nm, "DriveTorque": s.t_d_nm}, t, counter_of(k))
        for fid, data, _ in inj.extra_frames(t):
            heapq.heappush(queue, (t, seq, fid, data))
            seq += 1
            sent += 1
        # controller: receive what is due, one cycle
        while queue and queue[0][0] <= t + 1e-12:
            t_rx, _, fid, data = heapq.heappop(queue)
            safety.receive(codec.decode(fid, data), t)
            delivered += 1
        plan = safety.begin_cycle(t, run=True, phase=ctrl.phase)
        if plan.abort:
            ctrl.abort(t)
        cmd = ctrl.step(plan.measurement) if plan.run_core else None
        out = safety.end_cycle(t, cmd)
        if out.abort:
            ctrl.abort(t)
        commands.append((t, out.t_ps_nm, out.force1_n, out.force2_n))
        ctrl_frames = []
        if k % 10 == 0:
            ctrl_frames.append(("CTRL_STATUS", codec.encode("CTRL_STATUS", {"ShiftPhase": int(ctrl.phase), "Armed": int(out.armed),
                                                                           "FaultBits": out.status_bits, "CycleCounter": k % 65536}, counter_of(k // 10))))  # fmt: skip
        mode = CtrlMode.LOCKSTEP if out.live else CtrlMode.SAFE
        ctrl_frames.append(("CTRL_CMD", codec.encode("CTRL_CMD", {"PmsmTorqueCmd": out.t_ps_nm, "Act1ForceCmd": out.force1_n,
                                                                 "Act2ForceCmd": out.force2_n, "CtrlMode": int(mode)}, counter_of(k))))  # fmt: skip
        # bench: receive (heartbeat loss on its receive side), apply, integrate one period
        for name, data in ctrl_frames:
            if inj.apply_rx(t, name):
                continue
            dec = codec.decode(codec.frame_id(name), data)
            if name == "CTRL_STATUS":
                hb.update(dec, t)
            elif dec.status is FrameStatus.OK:
                live = int(dec.signals["CtrlMode"]) in (CtrlMode.ARMED, CtrlMode.LOCKSTEP)
                bench_cmd = PlantCommand(dec.signals["PmsmTorqueCmd"], dec.signals["Act1ForceCmd"], dec.signals["Act2ForceCmd"]) if live else PlantCommand(0.0, 0.0, 0.0)
        if bench_safe_s is None and not hb.valid("CTRL_STATUS", t):
            bench_safe_s = t
        plant.set_command(PlantCommand(0.0, 0.0, 0.0) if bench_safe_s is not None else bench_cmd)
        for _ in range(n_sub):
            plant.step()
        k += 1
    sm = safety.sm
    return LoopResult(fault_s, sm.tripped_s, sm.safe_reached_s, bench_safe_s, sm.fault_bits, offered, sent, delivered, int(ctrl.phase),
                      [tr.target.value for tr in sm.transitions], commands)  # fmt: skip


def test_nominal_closed_loop_never_trips(codec: BusCodec) -> None:
    r = closed_loop([], 2.2, codec)
    assert r.tripped_s is None and r.bench_safe_s is None and r.states == ["armed"]
    assert r.phase_at_end == 4  # second gear: the shift completed with the safety layer in the loop
    assert r.frames_delivered == r.frames_sent == r.frames_offered


#: (spec, bound after START [s], FaultBits that must be set). Bounds: detect_bound 8 ms = 3 ms stale +
#: 3 held cycles + 2 cycles; the stuck-at count 50 frames after its excitation; the bench heartbeat
#: timeout 50 ms + a CTRL_STATUS period + a BENCH_STATUS period + 2 cycles.
MATRIX = [
    ("drop:BENCH_SPEED:rate=1.0@0.3s+0.3s", 0.008, FaultBit.RX_TIMEOUT | FaultBit.HOLD_LIMIT),
    ("delay:BENCH_TORQUE:delay_s=5ms@0.3s+0.2s", 0.013, FaultBit.HOLD_LIMIT),
    ("corrupt_crc:BENCH_TORQUE@0.3s+0.2s", 0.008, FaultBit.RX_CRC | FaultBit.HOLD_LIMIT),
    ("freeze_counter:BENCH_ACTUATOR@0.3s+0.2s", 0.008, FaultBit.RX_COUNTER | FaultBit.HOLD_LIMIT),
    ("stuck:BENCH_ACTUATOR.Act2Force:value=50@1.0s+0.5s", None, FaultBit.PLAUSIBILITY | FaultBit.HOLD_LIMIT),
    ("noise:BENCH_SPEED.PsSpeed:sigma=5.0@0.3s+0.2s", 0.030, FaultBit.PLAUSIBILITY | FaultBit.HOLD_LIMIT),
    ("out_of_range:BENCH_ACTUATOR.Act1Angle@0.3s+0.2s", 0.005, FaultBit.PLAUSIBILITY | FaultBit.HOLD_LIMIT),
    ("babble:0x001:rate_hz=5000@0.3s+0.2s", 0.015, FaultBit.RX_DLC_OR_UNKNOWN),
    ("silence:*@0.3s+0.3s", 0.008, FaultBit.RX_TIMEOUT | FaultBit.HOLD_LIMIT),
    ("heartbeat_loss:CTRL_STATUS@0.3s+0.5s", 0.072, FaultBit.BENCH_SAFE_STATE),
]


@pytest.mark.parametrize(("spec", "bound_s", "bits"), MATRIX, ids=[m[0].split(":")[0] for m in MATRIX])
def test_every_fault_kind_detected_within_its_bound(codec: BusCodec, spec: str, bound_s: float | None, bits: int) -> None:
    start = parse_spec(spec).start_s
    r = closed_loop([spec], start + 0.15, codec)
    assert r.tripped_s is not None, r
    if bound_s is None:  # stuck-at: counted once the command moved min_change from its value at START
        bound_s = stuck_bound_s(r, start, "BENCH_ACTUATOR.Act2Force")
    detect = (r.bench_safe_s if spec.startswith("heartbeat_loss") else r.tripped_s) - start  # type: ignore[operator]
    assert 0.0 <= detect <= bound_s + 1e-9, (spec, detect, r)
    assert r.tripped_s - start <= bound_s + 1e-9  # the controller follows (sees the bench's safe state)
    assert r.fault_bits & bits == bits, (spec, hex(r.fault_bits))
    assert r.safe_s is not None and r.safe_s - r.tripped_s <= 0.05  # torque ramp 17 ms + force ramp 10 ms
    assert r.states[-3:] == ["armed", "fault", "safe"]


def stuck_bound_s(r: LoopResult, start: float, key: str) -> float:
    """(excitation time - START) + (frames + hold_max + 2) cycles, from the commands actually sent."""
    p = load_safety()
    rule = p.stuck.signals[key]
    col = 3 if key.endswith("Act2Force") else 2
    sent = [c for c in r.commands if c[0] >= start]
    anchor = sent[0][col]
    t_excite = next(c[0] for c in sent if abs(c[col] - anchor) >= rule.min_change)
    return (t_excite - start) + (rule.frames + p.rx.hold_max_cycles + 2) * DT


def test_random_drop_below_the_limit_is_tolerated(codec: BusCodec) -> None:
    """One lost frame in ten is within max_delta_counter and the hold bound: no trip."""
    r = closed_loop(["drop:BENCH_SPEED:rate=0.1,seed=1@0.1s+0.3s"], 0.45, codec)
    assert r.tripped_s is None and r.frames_delivered == r.frames_sent < r.frames_offered


def test_seeded_runs_are_reproducible(codec: BusCodec) -> None:
    a = closed_loop(["noise:BENCH_SPEED.PsSpeed:sigma=5.0,seed=2@0.1s+0.1s"], 0.25, codec)
    b = closed_loop(["noise:BENCH_SPEED.PsSpeed:sigma=5.0,seed=2@0.1s+0.1s"], 0.25, codec)
    assert a == b
    assert random.Random(0).random() == random.Random(0).random()


# -- through the real soft-HIL: service + virtual bench ECU on a bus -----------------------------


def _fault_matrix_module():  # type: ignore[no-untyped-def]
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "fault_matrix.py"
    spec = importlib.util.spec_from_file_location("fault_matrix", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


REDUCED = [
    "out_of_range:BENCH_ACTUATOR.Act1Angle@0.3s+0.2s",  # lockstep (sets stay complete)
    "heartbeat_loss:CTRL_STATUS@0.3s+0.3s",  # lockstep, detected by the bench
    "drop:BENCH_SPEED:rate=1.0@0.3s+0.2s",  # realtime (breaks lockstep sets)
]


def test_reduced_fault_matrix_through_softhil(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import json

    fm = _fault_matrix_module()
    rows = fm.run_matrix(REDUCED, tmp_path, tail_s=0.15)
    doc = json.loads((tmp_path / "fault_matrix.json").read_text())
    assert [list(r) for r in doc] == [list(fm.KEYS)] * len(REDUCED)
    table = fm.format_table(rows)
    for r in rows:
        assert fm.ok(r), (table, r["_detail"])
    assert [r["_detail"]["mode"] for r in rows] == ["lockstep", "lockstep", "realtime"]
    assert rows[0]["detect_s"] == pytest.approx(0.003, abs=1e-9)  # lockstep: exact (held 3 cycles, faults the 4th)
    assert rows[1]["_detail"]["bench"] == "safe_state" and rows[1]["_detail"]["bits"] & FaultBit.BENCH_SAFE_STATE
    assert rows[2]["_detail"]["bits"] & FaultBit.RX_TIMEOUT


def test_softhil_cli_inject_one_line_errors_and_auto_realtime(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    from brdct_hil.cli import main

    assert main(["softhil", "--out", str(tmp_path / "bad"), "--no-plot", "--inject", "drop:BENCH_SPEEDX@1s+1s"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "fault spec 'drop:BENCH_SPEEDX@1s+1s': no frame 'BENCH_SPEEDX'" in err[0]
    assert main(["softhil", "--out", str(tmp_path / "lk"), "--no-plot", "--mode", "lockstep", "--inject", "silence:*@1s+1s"]) == 2
    assert "use --mode realtime" in capsys.readouterr().err
    cfg = tmp_path / "faults.yaml"
    cfg.write_text("inject:\n  - out_of_range:BENCH_TORQUE.PsTorque:value=300@0.3s+0.1s\n")
    from brdct_hil.bus.interfaces import load_node_config, node_config_to_mapping
    import dataclasses
    import yaml

    node = load_node_config()
    short = tmp_path / "short.yaml"
    data = node_config_to_mapping(dataclasses.replace(node, ecu=dataclasses.replace(node.ecu, duration_s=0.4)))
    short.write_text(yaml.safe_dump(data))
    code = main(["softhil", "--config", str(short), "--out", str(tmp_path / "ok"), "--no-plot", "--inject-file", str(cfg),
                 "--inject", "babble:0x7F0:rate_hz=100@0.35s+0.01s"])  # fmt: skip
    out, err = capsys.readouterr()
    assert code == 1  # the run ended with the shift aborted: results written, the exit code says so
    assert "softhil: shift not completed: controller: phase ABORTED" in err and "PLAUSIBILITY" in err
    assert "fault out_of_range:BENCH_TORQUE.PsTorque:value=300@0.3s+0.1s: 100 frames affected" in out
    assert "armed -> fault" in out and "safety: state safe" in out and "PLAUSIBILITY" in out


def _sigkill_run(tmp_path, udp_pair_config):  # type: ignore[no-untyped-def]
    """One two-process realtime run; SIGKILL the controller at the inertia phase. (t_kill, ecu rows),
    or None when the controller never reached the inertia phase armed (it tripped early: the host
    descheduled a node longer than the freshness bound) -- the caller retries."""
    import csv
    import os
    import signal
    import subprocess
    import sys
    import time

    from brdct_hil.bus.contract import ShiftPhase
    from brdct_hil.bus.interfaces import open_bus

    node, cfg = udp_pair_config(tmp_path / "cfg.yaml", 2.0, mode="realtime")
    codec = BusCodec.default()
    listen = open_bus(node.bus)
    base = [sys.executable, "-m", "brdct_hil"]
    ecu = subprocess.Popen([*base, "sim-ecu", "--config", str(cfg), "--out", str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ctrl = subprocess.Popen([*base, "run", "--config", str(cfg), "--out", str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t_kill = None
    armed_seen = False
    try:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and t_kill is None:
            msg = listen.recv(0.05)
            if msg is None:
                if ecu.poll() is not None:
                    break
                continue
            dec = codec.decode(msg.arbitration_id, msg.data)
            if dec.name != "CTRL_STATUS" or dec.status is not FrameStatus.OK:
                continue
            armed_seen = armed_seen or bool(dec.signals["Armed"])
            if armed_seen and not int(dec.signals["Armed"]):
                break  # tripped before the inertia phase: not this test's subject
            if int(dec.signals["ShiftPhase"]) == ShiftPhase.INERTIA_PHASE and int(dec.signals["Armed"]):
                os.kill(ctrl.pid, signal.SIGKILL)
                t_kill = time.monotonic()
        if t_kill is None:
            return None
        assert ecu.wait(timeout=30) == 1  # the bench finishes its scenario in its safe state (exit 1), no crash
        assert ctrl.wait(timeout=10) == -signal.SIGKILL
    finally:
        for p in (ecu, ctrl):
            if p.poll() is None:
                p.kill()
                p.wait()
        listen.shutdown()
    return t_kill, list(csv.DictReader(open(tmp_path / "ecu_truth.csv", encoding="utf-8")))


@pytest.mark.skipif(not hasattr(__import__("signal"), "SIGKILL"), reason="needs SIGKILL")
def test_sigkill_controller_in_the_inertia_phase_bench_goes_safe(tmp_path, udp_pair_config) -> None:  # type: ignore[no-untyped-def]
    """Two processes on udp_multicast, realtime: kill -9 the controller once CTRL_STATUS reports the
    inertia phase; the bench must enter its own safe state within its heartbeat bound."""
    codec = BusCodec.default()
    plant = load_plant()
    # a start may trip before the inertia phase (not this test's subject): measured ~1 start in 4 on this
    # machine, the controller's cold first realtime cycles judging 10 ms freshness (armed at 6-27 ms of the
    # loop, tripped 2-7 ms later); up to 6 starts
    for attempt in range(6):
        got = _sigkill_run(tmp_path / f"run{attempt}", udp_pair_config)
        if got is not None:
            break
    else:  # each start tripped before the inertia phase (host stalls past the 10 ms freshness bound)
        pytest.skip("host too slow: the controller never reached the inertia phase armed in 6 starts")
    t_kill, rows = got
    # the bench's heartbeat bound: its timeout + one CTRL_STATUS period (the last heartbeat may be
    # that old at the kill) + 20 ms for two processes on a shared desktop (both on CLOCK_MONOTONIC)
    bound = plant.heartbeat_timeout_s + codec.cycle_time_s("CTRL_STATUS") + 0.020
    i_lost = next(i for i, r in enumerate(rows) if r["heartbeat_lost"] == "1")
    t_safe = float(rows[i_lost]["mono_s"])
    print(f"SIGKILL in the inertia phase -> bench safe state after {1e3 * (t_safe - t_kill):.1f} ms (bound {1e3 * bound:.0f} ms)")
    assert 0.0 < t_safe - t_kill <= bound, (t_safe - t_kill, bound)
    after = rows[i_lost + 1:]  # a row records the command applied before that cycle's heartbeat check
    assert after and all(int(r["bench_state"]) == BenchState.SAFE_STATE for r in rows[i_lost:])
    assert all((float(r["cmd_t_ps_nm"]), float(r["cmd_force1_n"]), float(r["cmd_force2_n"])) == (0.0, 0.0, 0.0) for r in after)


@pytest.mark.parametrize(("spec", "expect"), [
    ("drop:BENCH_SPEED@100s+1s", "it starts at 100 s, after the run's 2.6 s: it would change nothing"),
    ("heartbeat_loss:SUPERVISOR_REQ@1.3s+0.5s", "the bench plays the supervisor (ecu.supervisor: true)"),
])  # fmt: skip
def test_a_spec_the_run_cannot_act_on_is_refused(tmp_path, capsys, spec: str, expect: str) -> None:  # type: ignore[no-untyped-def]
    """A review: both ran with '0 frames affected' and exit 0 (inject's rule: a spec changing nothing is an error)."""
    from brdct_hil import cli

    code = cli.main(["softhil", "--no-plot", "--out", str(tmp_path / "o"), "--inject", spec])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and expect in err[0], err


def test_sim_ecu_refuses_a_spec_the_run_cannot_act_on_before_the_bus(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    from brdct_hil import cli

    code = cli.main(["sim-ecu", "--config", str(Path(cli.__file__).resolve().parents[1] / "config" / "softhil.yaml"),
                     "--out", str(tmp_path / "o"), "--inject", "heartbeat_loss:SUPERVISOR_REQ@0.5s+0.5s"])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "the bench plays the supervisor" in err[0], err

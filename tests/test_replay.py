"""brdct-hil replay: lockstep logs re-run bit-identically, every format decodes alike, the fast
path equals cantools, bad input is counted (never a traceback), frames go onto a bus."""

from __future__ import annotations

import dataclasses
import gzip
import json
import math
import random
import time
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from brdct_hil import cli
from brdct_hil.bus.codec import BusCodec, FrameStatus
from brdct_hil.bus.contract import CtrlMode
from brdct_hil.bus.e2e import counter_of, e2e_crc, next_counter
from brdct_hil.control.controller import ShiftController
from brdct_hil.replay import measurement_from_frames
from brdct_hil.replay.decode import STATUS_NAMES, VectorDecoder
from brdct_hil.replay.engine import EXIT_TRUNCATED, ReplayOptions, run_replay
from brdct_hil.bus.measure import (
    MeasurementBuilder,
    command_signals,
    sensor_set_time_s,
)
from brdct_hil.replay.reader import (
    FLAG_BRS,
    FLAG_ERR,
    FLAG_ESI,
    FLAG_EXT,
    FLAG_FD,
    FLAG_RTR,
    FLAG_RX,
    Problems,
    open_source,
)

T0 = 1_700_000_000.0


# -- a lockstep soft-HIL-like log, made offline ------------------------------------------------


def _clip(codec: BusCodec, name: str, values: dict[str, float]) -> dict[str, float]:
    out = {}
    for sig, v in values.items():
        lo, hi = codec.signal_range(name, sig)
        out[sig] = min(max(v, lo), hi)
    return out


def lockstep_messages(codec, ctrl_cfg, plant_cfg, duration_s: float, *, safe_cycles: int = 0) -> list[can.Message]:
    """The bus traffic of a lockstep soft-HIL run, made without a bus.

    Like ``simulate.run_offline``: the plant truth at 0.1 ms, sensor noise, one controller
    sample per 1 ms. Each cycle the bench's frames are encoded with the codec (values
    clipped to the DBC ranges), the controller steps on the *decoded* frames through
    :class:`MeasurementBuilder` at ``t = k * dt`` and its command is encoded as CTRL_CMD
    (counter ``k mod 16``) after the service's TX gate (bumpless from the measured state at
    arming: rate limits, tie-up guard); the plant then applies the quantised command. The first
    ``safe_cycles`` cycles the controller is not armed and sends CtrlMode safe.
    """
    from brdct_hil.model.ballramp import BallRamp
    from brdct_hil.safety.config import load_safety
    from brdct_hil.safety.tx_gate import TxGate
    from sim_ecu.plant import BrdctPlant, PlantCommand, SensorModel

    safety = load_safety()
    gate = TxGate(codec, safety.tx, BallRamp(ctrl_cfg.ballramp), dt_s=ctrl_cfg.sample_time_s,
                  safe_force_n=safety.safe_state.safe_force_n)

    ctrl = ShiftController(ctrl_cfg)
    builder = MeasurementBuilder.from_config(ctrl_cfg)
    plant, sensors = BrdctPlant(plant_cfg), SensorModel(plant_cfg)
    sh = ctrl_cfg.shift
    plant.preload(PlantCommand(sh.t_ps_nm, sh.clamp_force_n, sh.open_force_n))
    dt = ctrl_cfg.sample_time_s
    n_sub = max(1, round(dt / plant_cfg.integration_step_s))
    plant.dt = dt / n_sub
    ids = {n: codec.frame_id(n) for n in codec.names}
    cnt = dict.fromkeys(codec.names, 0)
    latest: dict[str, dict[str, float]] = {}
    out: list[can.Message] = []

    def send(name, values, counter, t, rx):
        data = codec.encode(name, values, counter)
        out.append(can.Message(timestamp=t, arbitration_id=ids[name], is_extended_id=False, data=data, is_rx=rx, channel=0))
        dec = codec.decode(ids[name], data)
        latest[name] = dec.signals
        builder.accept(name, dec.signals)
        return dec.signals

    def cyclic(name):
        c = cnt[name]
        cnt[name] = next_counter(c)
        return c

    for k in range(round(duration_s / dt)):
        tk = T0 + k * dt
        if k % 100 == 0:
            send("SUPERVISOR_REQ", {"ShiftRequest": 1, "ModeRequest": 1, "ResetRequest": 0}, cyclic("SUPERVISOR_REQ"), tk, True)
            ctrl.request_shift()
        s, truth = sensors(plant.sensors()), plant.truth()
        if k % 10 == 0:
            send("BENCH_STATUS", _clip(codec, "BENCH_STATUS", {
                "Clutch1Speed": s.w_c1_rad_s, "BenchState": 0, "CtrlHeartbeatLost": 0,
                "Clutch1Temp": 363.15, "Clutch2Temp": truth.temp2_c + 273.15}), cyclic("BENCH_STATUS"), tk + 10e-6, True)
        send("BENCH_SPEED", _clip(codec, "BENCH_SPEED", {
            "PsSpeed": s.w_ps_rad_s, "Clutch2Speed": s.w_c2_rad_s, "WheelSpeed": s.w_v_rad_s}), counter_of(k), tk + 20e-6, True)
        send("BENCH_ACTUATOR", _clip(codec, "BENCH_ACTUATOR", {
            "Act1Angle": s.theta1_rad, "Act2Angle": s.theta2_rad, "Act1Force": s.force1_n, "Act2Force": s.force2_n}),
            counter_of(k), tk + 40e-6, True)
        send("BENCH_TORQUE", _clip(codec, "BENCH_TORQUE", {"PsTorque": s.t_ps_nm, "DriveTorque": s.t_d_nm}),
             counter_of(k), tk + 60e-6, True)
        armed = k >= safe_cycles
        if armed:
            m = builder.measurement(latest, sensor_set_time_s(k, dt))
            if k == safe_cycles:
                gate.reset_reference(k * dt - dt, m.t_ps_nm, m.force1_n, m.force2_n)
            cmd = ctrl.step(m)
            g = gate.check(k * dt, cmd.t_ps_nm, cmd.force1_n, cmd.force2_n, armed=True, phase=cmd.phase)
            assert not g.hard, g
            cmd = dataclasses.replace(cmd, t_ps_nm=g.t_ps_nm, force1_n=g.force1_n, force2_n=g.force2_n)
            sig = command_signals(cmd, CtrlMode.LOCKSTEP)
        else:
            sig = {"PmsmTorqueCmd": 0.0, "Act1ForceCmd": sh.open_force_n, "Act2ForceCmd": sh.open_force_n, "CtrlMode": 0}
        if k % 10 == 0:
            send("CTRL_STATUS", {"ShiftPhase": 0, "Armed": int(armed), "FaultBits": 0, "CycleCounter": k},
                 cyclic("CTRL_STATUS"), tk + 150e-6, False)
        c = send("CTRL_CMD", sig, counter_of(k), tk + 200e-6, False)
        plant.set_command(PlantCommand(c["PmsmTorqueCmd"], c["Act1ForceCmd"], c["Act2ForceCmd"]))
        for _ in range(n_sub):
            plant.step()
    return out


def write(path: Path, messages: list[can.Message]) -> Path:
    gz = path.suffix == ".gz"
    target = path.with_suffix("") if gz else path
    with can.Logger(str(target)) as w:
        for m in messages:
            w.on_message_received(m)
    if gz:
        path.write_bytes(gzip.compress(target.read_bytes()))
        target.unlink()
    return path


@pytest.fixture(scope="module")
def shift_msgs(codec, ctrl_cfg, plant_cfg) -> list[can.Message]:
    """A full up-shift (2.6 s, all phases)."""
    return lockstep_messages(codec, ctrl_cfg, plant_cfg, 2.6)


@pytest.fixture(scope="module")
def short_msgs(codec, ctrl_cfg, plant_cfg) -> list[can.Message]:
    """1.2 s: first gear, torque phase and the start of the inertia phase."""
    return lockstep_messages(codec, ctrl_cfg, plant_cfg, 1.2)


def replay(capsys, *args: str) -> tuple[int, str, str]:
    code = cli.main(["replay", *map(str, args)])
    cap = capsys.readouterr()
    assert "Traceback" not in cap.out + cap.err
    return code, cap.out, cap.err


def summary(out: Path) -> dict:
    return json.loads((out / "replay_summary.json").read_text())


def assert_bit_identical(s: dict, compared: int) -> None:
    assert s["rerun"]["compared"] == compared
    assert s["rerun"]["equal"] == compared
    assert s["rerun"]["diverged"] == 0
    assert s["command_max_abs_diff"] == {"PmsmTorqueCmd": 0.0, "Act1ForceCmd": 0.0, "Act2ForceCmd": 0.0}
    assert s["command_rms_diff"] == {"PmsmTorqueCmd": 0.0, "Act1ForceCmd": 0.0, "Act2ForceCmd": 0.0}
    assert s["first_divergence_s"] is None


# -- re-run: bit-identical commands ------------------------------------------------------------


def test_lockstep_log_replays_bit_identically(tmp_path, capsys, shift_msgs) -> None:
    log = write(tmp_path / "run.blf", shift_msgs)
    code, out, err = replay(capsys, log, "--out", tmp_path / "o")
    assert code == 0, err
    s = summary(tmp_path / "o")
    assert s["frames"] == s["decoded"] == len(shift_msgs)
    assert s["rejected"] == {} and s["unknown_ids"] == {}
    assert s["complete"] is True and s["error"] is None
    assert_bit_identical(s, 2600)
    phases = s["rerun"]["phase_start_s"]
    assert list(phases) == ["first_gear", "torque_phase", "inertia_phase", "lockup", "second_gear"]
    assert "first divergence: none" in out
    for name in ("replay_summary.json", "rerun.csv", "shift.png", "commands.png", "signals/CTRL_CMD.csv"):
        assert (tmp_path / "o" / name).is_file(), name
    # rerun.csv: recorded == recomputed on every compared row
    import csv

    with open(tmp_path / "o" / "rerun.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2600 and all(r["equal"] == "1" for r in rows)


def test_safe_cycles_are_not_compared(tmp_path, capsys, codec, ctrl_cfg, plant_cfg) -> None:
    msgs = lockstep_messages(codec, ctrl_cfg, plant_cfg, 0.7, safe_cycles=40)
    code, _, _ = replay(capsys, write(tmp_path / "run.log", msgs), "--out", tmp_path / "o", "--no-plots")
    s = summary(tmp_path / "o")
    assert code == 0
    assert s["rerun"]["safe_mode_cycles"] == 40
    assert s["rerun"]["steps"] == 660
    assert_bit_identical(s, 660)


def test_a_changed_command_is_found(tmp_path, capsys, codec, short_msgs) -> None:
    msgs = [m for m in short_msgs]  # copies of the list, the one changed message is new
    cmd_id = codec.frame_id("CTRL_CMD")
    cmds = [i for i, m in enumerate(msgs) if m.arbitration_id == cmd_id]
    i = cmds[700]
    dec = codec.decode(cmd_id, msgs[i].data)
    sig = dict(dec.signals)
    sig["Act2ForceCmd"] += 0.25
    msgs[i] = can.Message(timestamp=msgs[i].timestamp, arbitration_id=cmd_id, is_extended_id=False,
                          data=codec.encode("CTRL_CMD", sig, dec.counter), is_rx=False)
    code, _out, _ = replay(capsys, write(tmp_path / "run.blf", msgs), "--out", tmp_path / "o", "--no-plots")
    s = summary(tmp_path / "o")
    assert code == 0
    assert s["rerun"]["diverged"] == 1 and s["rerun"]["equal"] == 1199
    assert s["command_max_abs_diff"]["Act2ForceCmd"] == pytest.approx(0.25)
    assert s["command_max_abs_diff"]["PmsmTorqueCmd"] == 0.0
    fd = s["rerun"]["first_divergence"]
    assert fd["cycle"] == 700 and fd["record"] == i + 1
    assert s["first_divergence_s"] == pytest.approx(msgs[i].timestamp - T0, abs=1e-6)


def test_softhil_run_log_replays_bit_identically(tmp_path, capsys) -> None:
    softhil = pytest.importorskip("brdct_hil.softhil", reason="brdct_hil.softhil (the service's soft-HIL front) is not there yet")
    import argparse

    parser = cli.build_parser()
    try:
        args = parser.parse_args(["softhil", "--out", str(tmp_path / "sh"), "--no-plot"])
    except SystemExit:  # not registered in the CLI yet: use its own register()
        p = argparse.ArgumentParser()
        softhil.register(p.add_subparsers(dest="command"))
        args = p.parse_args(["softhil", "--out", str(tmp_path / "sh"), "--no-plot"])
    assert args.func(args) == 0
    capsys.readouterr()
    log = tmp_path / "sh" / "runlog.blf"
    assert log.is_file()
    code, _out, err = replay(capsys, log, "--out", tmp_path / "o", "--no-plots")
    assert code == 0, err
    s = summary(tmp_path / "o")
    assert s["rerun"]["steps"] > 2000
    assert_bit_identical(s, s["rerun"]["steps"])


# -- formats -------------------------------------------------------------------------------------


def _signal_rows(folder: Path) -> dict[str, list[str]]:
    out = {}
    for f in sorted((folder / "signals").glob("*.csv")):
        lines = f.read_text().splitlines()
        out[f.stem] = [",".join(line.split(",")[3:]) for line in lines]  # drop record, t_s, dir
    return out


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log", ".trc", ".csv", ".blf.gz", ".log.gz", ".asc.gz"])
def test_every_format_decodes_the_same(tmp_path, capsys, short_msgs, suffix, request) -> None:
    ref_dir = tmp_path / "ref"
    replay(capsys, write(tmp_path / "ref.blf", short_msgs), "--out", ref_dir, "--no-plots", "--no-rerun")
    log = write(tmp_path / f"run{suffix}", short_msgs)
    code, _, err = replay(capsys, log, "--out", tmp_path / "o", "--no-plots")
    assert code == 0, err
    s = summary(tmp_path / "o")
    assert s["frames"] == s["decoded"] == len(short_msgs)
    assert _signal_rows(tmp_path / "o") == _signal_rows(ref_dir)
    assert_bit_identical(s, 1200)
    if suffix in (".blf", ".asc", ".log", ".trc"):  # CSV does not keep the direction
        m = s["messages"]
        assert m["CTRL_CMD"]["tx"] == 1200 and m["BENCH_SPEED"]["rx"] == 1200


def test_format_option_overrides_the_suffix(tmp_path, capsys, short_msgs) -> None:
    log = write(tmp_path / "run.log", short_msgs[:500])
    txt = log.rename(tmp_path / "candump.txt")
    code, _, err = replay(capsys, txt, "--no-rerun")
    assert code == 2 and "--format" in err
    code, out, _ = replay(capsys, txt, "--no-rerun", "--format", "log")
    assert code == 0 and "500 frames, 500 decoded" in out


# -- fast path == python-can + cantools ----------------------------------------------------------


def _random_messages(codec: BusCodec, n: int, seed: int) -> list[can.Message]:
    rng = random.Random(seed)
    names = list(codec.names)
    out = []
    t = T0
    for i in range(n):
        t += rng.choice((0.0, 1e-6, 2.5e-4, 1e-3, 0.0123456789))
        r = rng.random()
        kw = {"timestamp": t, "is_rx": rng.random() < 0.7, "channel": 0}
        if r < 0.6:  # a DBC frame, CRC right (or not), length right (or not)
            name = rng.choice(names)
            length = codec.length(name)
            if rng.random() < 0.05:
                length = rng.randint(0, 8)
            data = bytearray(rng.randbytes(length))
            if length == codec.length(name) and rng.random() < 0.8:
                data[-1] = e2e_crc(codec.data_id(name), bytes(data[:-1]))
            out.append(can.Message(arbitration_id=codec.frame_id(name), is_extended_id=False, data=bytes(data), **kw))
        elif r < 0.75:
            out.append(can.Message(arbitration_id=rng.randint(0, 0x7FF), is_extended_id=False,
                                   data=rng.randbytes(rng.randint(0, 8)), **kw))
        elif r < 0.85:
            out.append(can.Message(arbitration_id=rng.randint(0, 0x1FFFFFFF), is_extended_id=True,
                                   data=rng.randbytes(rng.randint(0, 8)), **kw))
        elif r < 0.9:
            out.append(can.Message(arbitration_id=rng.randint(0, 0x7FF), is_extended_id=False, is_remote_frame=True,
                                   dlc=rng.randint(0, 8), **kw))
        elif r < 0.95:
            length = rng.choice((0, 1, 8, 12, 16, 24, 32, 48, 64))
            out.append(can.Message(arbitration_id=rng.randint(0, 0x7FF), is_extended_id=False, is_fd=True,
                                   bitrate_switch=rng.random() < 0.5, error_state_indicator=rng.random() < 0.3,
                                   data=rng.randbytes(length), **kw))
        else:
            out.append(can.Message(is_error_frame=True, arbitration_id=0, data=b"", **kw))
    return out


def _read_all(path: Path):
    problems = Problems()
    src = open_source(path, None, problems)
    chunks = list(src.chunks(1000))
    src.close()
    return chunks, problems


@pytest.mark.parametrize("suffix", [".blf", ".log"])
def test_fast_readers_equal_python_can(tmp_path, codec, suffix) -> None:
    msgs = _random_messages(codec, 6000, seed=1)
    log = write(tmp_path / f"r{suffix}", msgs)
    chunks, problems = _read_all(log)
    assert not problems.counts
    ref = list(can.LogReader(str(log)))
    rows = [(c, i) for c in chunks for i in range(len(c))]
    assert len(rows) == len(ref) == len(msgs)
    for (c, i), m in zip(rows, ref):
        f = int(c.flags[i])
        assert float(c.t[i]) == m.timestamp  # bit-identical timestamps
        assert bool(f & FLAG_ERR) == m.is_error_frame
        if m.is_error_frame:
            continue
        assert bool(f & FLAG_RX) == m.is_rx
        assert int(c.can_id[i]) == m.arbitration_id
        assert bool(f & FLAG_EXT) == m.is_extended_id
        assert bool(f & FLAG_RTR) == m.is_remote_frame
        assert bool(f & FLAG_FD) == m.is_fd
        assert bool(f & FLAG_BRS) == m.bitrate_switch and bool(f & FLAG_ESI) == m.error_state_indicator
        if not m.is_remote_frame:
            assert c.payload(i) == bytes(m.data)


def test_vector_decode_equals_cantools_and_codec_for_every_frame(tmp_path, codec) -> None:
    msgs = _random_messages(codec, 20000, seed=2)
    log = write(tmp_path / "r.blf", msgs)
    chunks, _ = _read_all(log)
    decoder = VectorDecoder(codec)
    db = cantools.database.load_file(str(codec.path))
    n_ok = 0
    by_name = {name: codec.message(name) for name in codec.names}
    for chunk in chunks:
        dec = decoder.decode(chunk)
        pos = {}
        for name, block in dec.blocks.items():
            for j, r in enumerate(block.rows.tolist()):
                pos[r] = (name, j)
        for i in range(len(chunk)):
            f = int(chunk.flags[i])
            st = STATUS_NAMES[int(dec.status[i])]
            if f & FLAG_ERR:
                assert st == "error_frame"
                continue
            if f & FLAG_RTR and i in pos:
                assert st == "remote_frame"
                continue
            fid, data = int(chunk.can_id[i]), chunk.payload(i)
            ref = codec.decode_message(can.Message(arbitration_id=fid, is_extended_id=bool(f & FLAG_EXT),
                                                   is_fd=bool(f & FLAG_FD), data=data))  # the online rule
            assert st == ref.status.value
            if ref.status is not FrameStatus.OK:
                continue
            name, j = pos[i]
            block = dec.blocks[name]
            got = {s: float(v[j]) for s, v in block.values.items()}
            assert got == ref.signals  # == the codec
            cm = db.decode_message(fid, data, decode_choices=False)
            assert int(block.counter[j]) == cm.pop("Counter") == ref.counter
            cm.pop("Crc")
            assert got == cm  # == cantools
            assert by_name[name].frame_id == fid
            n_ok += 1
    assert n_ok > 7000


def test_vector_decode_big_endian_and_signed(tmp_path) -> None:
    """Motorola signals (any start bit, signed, offsets) decode like cantools."""
    dbc = tmp_path / "be.dbc"
    dbc.write_text(
        'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: A B\n\n'
        "BO_ 512 MOTO: 8 A\n"
        ' SG_ S1 : 7|12@0- (0.5,-3) [-1027|1020.5] "" B\n'
        ' SG_ S2 : 11|9@0+ (1,0) [0|511] "" B\n'
        ' SG_ S3 : 18|20@0- (0.001,1.5) [-522.788|525.787] "" B\n'
        ' SG_ S4 : 46|3@0+ (2,1) [1|15] "" B\n'
        ' SG_ S5 : 48|16@1- (0.01,0) [-327.68|327.67] "" B\n'
        "BO_ 513 MIXED: 5 A\n"
        ' SG_ M1 : 3|10@0+ (0.1,0) [0|102.3] "" B\n'
        ' SG_ M2 : 16|12@1- (1,0) [-2048|2047] "" B\n'
        ' SG_ Counter : 28|4@1+ (1,0) [0|15] "" B\n'
        ' SG_ Crc : 32|8@1+ (1,0) [0|255] "" B\n'
    )
    be = BusCodec(dbc, require={})
    decoder = VectorDecoder(be)
    db = cantools.database.load_file(str(dbc))
    rng = random.Random(5)
    msgs = []
    for i in range(3000):
        name = rng.choice(("MOTO", "MIXED"))
        data = bytearray(rng.randbytes(be.length(name)))
        if name == "MIXED":
            data[4] = e2e_crc(be.data_id(name), bytes(data[:4]))
        msgs.append(can.Message(timestamp=i * 1e-3, arbitration_id=be.frame_id(name), is_extended_id=False, data=bytes(data)))
    chunks, _ = _read_all(write(tmp_path / "be.log", msgs))
    n = 0
    for chunk in chunks:
        dec = decoder.decode(chunk)
        for name, block in dec.blocks.items():
            assert block.ok.all()
            for j, r in enumerate(block.rows.tolist()):
                ref = db.decode_message(int(chunk.can_id[r]), chunk.payload(r), decode_choices=False)
                ref.pop("Crc", None)
                counter = ref.pop("Counter", None)
                assert {s: float(v[j]) for s, v in block.values.items()} == ref
                if counter is not None:
                    assert int(block.counter[j]) == counter
                n += 1
    assert n == 3000


# -- statistics, chunking ------------------------------------------------------------------------


def test_statistics_count_gaps_counters_and_jitter(tmp_path, capsys, codec, short_msgs) -> None:
    speed = codec.frame_id("BENCH_SPEED")
    sp = [i for i, m in enumerate(short_msgs) if m.arbitration_id == speed]
    drop = set(sp[300:305])  # 5 ms gap in BENCH_SPEED: counter jump of 6, one gap > 3 ms
    msgs = [m for i, m in enumerate(short_msgs) if i not in drop]
    code, _, _ = replay(capsys, write(tmp_path / "g.blf", msgs), "--out", tmp_path / "o", "--no-plots")
    assert code == 0
    s = summary(tmp_path / "o")
    m = s["messages"]["BENCH_SPEED"]
    assert m["count"] == 1195
    first_after = sp[305] - 5 + 1  # object number of the first speed frame after the gap in the new log
    assert m["gaps"]["count"] == 1 and m["gaps"]["first"][0]["object"] == first_after
    assert m["gaps"]["first"][0]["gap_s"] == pytest.approx(0.006, abs=1e-6)
    assert m["counter_failures"] == 1 and m["counter_jumps"] == 1 and m["frames_lost"] == 5
    assert m["first_counter_failure_objects"] == [first_after]
    assert m["rate_hz"] == pytest.approx(1194 / 1.199, rel=1e-3)
    assert m["inter_arrival_s"]["p50"] == pytest.approx(1e-3, rel=0.01)
    assert m["inter_arrival_s"]["max"] == pytest.approx(0.006, abs=1e-6)
    assert s["messages"]["BENCH_TORQUE"]["gaps"]["count"] == 0
    # the re-run receives like the service: the jump of 6 > max_delta_counter 2 is rejected by the
    # RxMonitor, so 6 sets never complete and their 6 CTRL_CMD frames have no set to answer
    assert s["rerun"]["rx_rejected"] == 1
    assert s["rerun"]["unmatched_commands"] == 6
    assert s["rerun"]["compared"] == 1194


def test_small_chunks_give_the_same_summary(tmp_path, codec, short_msgs) -> None:
    msgs = list(short_msgs)
    msgs[1000] = can.Message(timestamp=msgs[1000].timestamp, arbitration_id=0x7AB, data=b"\x01\x02", is_extended_id=False)
    log = write(tmp_path / "c.blf", msgs)
    a, ca = run_replay(ReplayOptions(log=log, plots=False, chunk_size=65536))
    b, cb = run_replay(ReplayOptions(log=log, plots=False, chunk_size=97))
    for s in (a, b):
        for key in ("elapsed_s", "frames_per_s"):
            s.pop(key)
    assert ca == cb == 0
    assert _close(a, b)


def _close(a, b) -> bool:
    """Equal, floats to 1e-9 relative (running mean/variance merge in a different order)."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_close(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(_close(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float):
        return a == pytest.approx(b, rel=1e-9, abs=1e-15)
    return a == b


# -- bad input -----------------------------------------------------------------------------------


def test_truncated_blf_reports_the_object_reached(tmp_path, capsys, shift_msgs) -> None:
    full = write(tmp_path / "full.blf", shift_msgs).read_bytes()
    cut = tmp_path / "cut.blf"
    cut.write_bytes(full[: len(full) // 2 + 77])
    code, _out, err = replay(capsys, cut, "--out", tmp_path / "o", "--no-plots")
    assert code == EXIT_TRUNCATED  # was 1 before exit 3 said "truncated" (issue 9.8)
    s = summary(tmp_path / "o")
    assert s["complete"] is False and s["truncated"] is True
    assert "truncated" in s["error"] and "object" in s["error"]
    assert 0 < s["frames"] < len(shift_msgs)
    assert s["frames"] == s["decoded"]
    assert "error:" in err and "truncated" in err
    assert s["rerun"]["compared"] > 0 and s["rerun"]["diverged"] == 0  # what was read still re-runs


def test_corrupt_blf_container_is_skipped(tmp_path, capsys, shift_msgs) -> None:
    data = bytearray(write(tmp_path / "full.blf", shift_msgs).read_bytes())
    second = data.find(b"LOBJ", 144 + 16)  # second log container
    for k in range(second + 200, second + 260):
        data[k] ^= 0xFF
    bad = tmp_path / "bad.blf"
    bad.write_bytes(bytes(data))
    code, _, err = replay(capsys, bad, "--out", tmp_path / "o", "--no-plots", "--no-rerun")
    s = summary(tmp_path / "o")
    assert code == 0 and s["complete"]
    assert s["problems"]["counts"]["corrupt_container"] == 1
    assert "corrupt_container" in err
    assert 0 < s["frames"] < len(shift_msgs)


def _blf_containers(data: bytes) -> list[int]:
    """Byte offsets of the top-level objects (log containers) of a BLF."""
    import struct

    pos, out = 144, []
    while pos + 16 <= len(data):
        size = struct.unpack_from("<4sHHLL", data, pos)[3]
        out.append(pos)
        pos += size + size % 4
    return out


def _python_can_count(path: Path) -> int:
    with can.BLFReader(str(path)) as r:
        return sum(1 for _ in r)


def test_issue9_3_blf_bad_container_signature_keeps_the_frames_before(tmp_path, capsys, shift_msgs) -> None:
    data = bytearray(write(tmp_path / "full.blf", shift_msgs).read_bytes())
    offs = _blf_containers(bytes(data))
    assert len(offs) >= 3
    damaged = offs[-2]
    before = tmp_path / "before.blf"
    before.write_bytes(bytes(data[:damaged]))
    expected = _python_can_count(before)
    last = tmp_path / "upto_last.blf"
    last.write_bytes(bytes(data[: offs[-1]]))
    in_last = len(shift_msgs) - _python_can_count(last)  # frames of the last container (and one spanning into it)
    data[damaged : damaged + 4] = b"XXXX"
    bad = tmp_path / "bad.blf"
    bad.write_bytes(bytes(data))
    code, _out, err = replay(capsys, bad, "--out", tmp_path / "o", "--no-plots")
    s = summary(tmp_path / "o")
    assert code == 1 and not s["complete"]
    assert 0 < expected < len(shift_msgs)
    # every frame before the damage, counted, and the reader resynchronised on the last container
    assert s["frames"] == s["decoded"] + s["rejected"].get("garbled", 0)  # an object cut by the damage: garbled
    assert expected + in_last - 1 <= s["decoded"] <= expected + in_last
    assert s["problems"]["counts"]["corrupt_header"] == 1
    assert f"byte {damaged}" in s["error"] and "XXXX" in s["error"]
    assert s["rerun"]["compared"] > 0 and s["rerun"]["diverged"] == 0  # and replayed
    assert "error:" in err


def test_issue9_3_concatenated_blfs_are_both_read(tmp_path, capsys, short_msgs) -> None:
    one = write(tmp_path / "one.blf", short_msgs).read_bytes()
    cat = tmp_path / "cat.blf"
    cat.write_bytes(one + one)
    code, out, _err = replay(capsys, cat, "--out", tmp_path / "o", "--no-plots", "--no-rerun")
    s = summary(tmp_path / "o")
    assert s["frames"] == s["decoded"] == 2 * len(short_msgs)
    assert s["messages"]["BENCH_SPEED"]["count"] == 2 * sum(m.arbitration_id == 0x110 for m in short_msgs)
    assert s["error"] is None and code == 0
    assert any(f"second file header at byte {len(one)}" in n for n in s["notes"])
    assert "concatenated" in out


def test_issue9_3_truncated_blf_gz_keeps_the_frames_before(tmp_path, capsys, shift_msgs) -> None:
    raw = write(tmp_path / "full.blf", shift_msgs).read_bytes()
    offs = _blf_containers(raw)
    gz = gzip.compress(raw)
    cut = tmp_path / "cut.blf.gz"
    cut.write_bytes(gz[: len(gz) * 3 // 4])
    avail = len(zlib_prefix(cut.read_bytes()))
    whole = [o for o in offs[1:] if o <= avail]  # containers that end inside the readable prefix
    prefix = tmp_path / "prefix.blf"
    prefix.write_bytes(raw[: whole[-1]])
    at_least = _python_can_count(prefix)
    code, _out, _err = replay(capsys, cut, "--out", tmp_path / "o", "--no-plots", "--no-rerun")
    s = summary(tmp_path / "o")
    assert not s["complete"] and code != 0 and "truncated" in s["error"]
    assert at_least > 0
    assert at_least <= s["frames"] == s["decoded"] < len(shift_msgs)


def zlib_prefix(gz: bytes) -> bytes:
    """What a gzip stream cut short still decompresses to."""
    import zlib

    return zlib.decompressobj(wbits=31).decompress(gz)


@pytest.mark.parametrize("content", [b"", b"not a blf file at all" * 20, b"LOGG"])
def test_unreadable_blf_exits_1_with_summary(tmp_path, capsys, content) -> None:
    log = tmp_path / "x.blf"
    log.write_bytes(content)
    code, _, err = replay(capsys, log, "--out", tmp_path / "o")
    assert code == 1
    s = summary(tmp_path / "o")
    assert s["complete"] is False and "BLF" in s["error"]
    assert s["frames"] == 0 and "error:" in err


@pytest.mark.parametrize("name,content,reason", [
    ("junk.blf", b"junk", "not a BLF file"),
    ("empty.trc", b"", "empty file"),
    ("empty.blf", b"", "BLF"),
])
def test_issue9_15_unreadable_log_error_with_path_and_no_empty_report(tmp_path, capsys, name, content, reason) -> None:
    log = tmp_path / name
    log.write_bytes(content)
    code, out, err = replay(capsys, log, "--out", tmp_path / "o")
    assert code == 1
    assert "frames" not in out  # no report of nothing
    first = err.splitlines()[0]
    assert first.startswith(f"brdct-hil replay: error: {log}: ") and reason in first
    s = summary(tmp_path / "o")
    assert s["frames"] == 0 and reason in s["error"] and not s["complete"]


def test_candump_garbled_lines_unknown_ids_dlc_crc_are_counted_with_line_numbers(tmp_path, capsys, short_msgs, codec) -> None:
    lines = write(tmp_path / "ok.log", short_msgs[:2000]).read_text().splitlines()
    speed_id = codec.frame_id("BENCH_SPEED")
    lines[9] = "this is not a frame"
    lines[19] = "(1700000000.0) can0 110#ZZ00"  # bad hex
    lines[29] = "(oops) can0 110#00"  # bad timestamp
    lines[39] = lines[39].replace("#", "")  # no ID#DATA
    # frame-level faults at known lines
    i_crc = next(i for i in range(100, 200) if f" {speed_id:03X}#" in lines[i])
    head, data = lines[i_crc].split("#")
    b = bytearray.fromhex(data.split()[0])
    b[-1] ^= 0x01
    lines[i_crc] = f"{head}#{b.hex().upper()} R"
    i_dlc = next(i for i in range(200, 300) if f" {speed_id:03X}#" in lines[i])
    head, data = lines[i_dlc].split("#")
    lines[i_dlc] = f"{head}#{data.split()[0][:-2]} R"
    lines[400] = "(1700000000.4) can0 7AB#0102 R"
    lines.append("(1700000002.0) can0 110#00112")  # truncated last line (odd hex, no newline): the log is cut short
    log = tmp_path / "bad.log"
    log.write_text("\n".join(lines))
    code, _out, err = replay(capsys, log, "--out", tmp_path / "o", "--no-plots", "--no-rerun")
    assert code == EXIT_TRUNCATED
    s = summary(tmp_path / "o")
    assert s["truncated"] and f"line {len(lines)}: the log ends inside a line" in s["error"]
    assert s["rejected"] == {"garbled": 4, "bad_crc": 1, "bad_dlc": 1, "unknown_id": 1}
    assert s["frames"] == len(lines) - 1 and s["decoded"] == len(lines) - 8
    probs = {(p["reason"], p["line"]) for p in s["problems"]["first"]}
    assert {("garbled", 10), ("garbled", 20), ("garbled", 30), ("garbled", 40)} <= probs
    assert ("bad_crc", i_crc + 1) in probs and ("bad_dlc", i_dlc + 1) in probs and ("unknown_id", 401) in probs
    assert s["unknown_ids"] == {"0x7AB": 1}
    m = s["messages"]["BENCH_SPEED"]
    assert m["crc_failures"] == 1 and m["first_crc_failure_lines"] == [i_crc + 1]
    assert m["dlc_failures"] == 1 and m["first_dlc_failure_lines"] == [i_dlc + 1]
    assert "garbled 4" in err


@pytest.mark.parametrize("suffix", [".asc", ".csv", ".trc"])
def test_python_can_text_formats_resume_after_a_garbled_line(tmp_path, capsys, short_msgs, suffix) -> None:
    lines = write(tmp_path / f"ok{suffix}", short_msgs[:300]).read_text().splitlines()
    n_before = len(lines)
    key = {".asc": " 110 ", ".csv": ",0x110,", ".trc": " 0110 "}[suffix]
    target = next(i for i in range(len(lines) // 2, len(lines)) if key in lines[i])
    if suffix == ".csv":
        lines[target] = lines[target].rsplit(",", 1)[0] + ",@@@notbase64"
    elif suffix == ".asc":
        lines[target] = lines[target].replace(" d 8 ", " d 8 ZZ ", 1)
    else:
        cols = lines[target].split()
        cols[-1] = "QQ"
        lines[target] = " ".join(cols)
    log = tmp_path / f"bad{suffix}"
    log.write_text("\n".join(lines) + "\n")
    code, _, err = replay(capsys, log, "--out", tmp_path / "o", "--no-plots", "--no-rerun")
    assert code == 0, err
    s = summary(tmp_path / "o")
    assert s["decoded"] == 299, s["problems"]
    assert s["rejected"].get("garbled", 0) + s["rejected"].get("bad_crc", 0) + s["rejected"].get("bad_dlc", 0) == 1
    lines_hit = [p.get("line") for p in s["problems"]["first"]]
    assert target + 1 in lines_hit
    assert len(lines) == n_before


def test_issue9_10_asc_lines_python_can_skips_are_counted(tmp_path, capsys, short_msgs) -> None:
    lines = write(tmp_path / "ok.asc", short_msgs[:300]).read_text().splitlines()
    first = next(i for i, x in enumerate(lines) if " Rx " in x or " Tx " in x)
    bad = {first + 20: "garbage line here", first + 40: lines[first + 40].split(" d ")[0],  # no data part
           first + 60: "@@@@", first + 80: "  0.0x1 1 110 Rx d 1 00", first + 100: "1.0 1 ZZZ Rx d 8 00"}
    for i, text in bad.items():
        lines[i] = text
    events = ["   0.0600 1  Statistic: D 0 R 0 XD 0 XR 0 E 0 O 0 B 0.00%", "   0.0600 CAN 1 Status:chip status error active",
              "// a comment", ""]
    lines[first + 120 : first + 120] = events
    log = tmp_path / "bad.asc"
    log.write_text("\n".join(lines) + "\n")
    code, _out, err = replay(capsys, log, "--out", tmp_path / "o", "--no-plots", "--no-rerun")
    s = summary(tmp_path / "o")
    assert code == 0, err
    assert s["rejected"] == {"garbled": 5}
    assert s["decoded"] == 300 - 5 and s["frames"] == 300
    assert {p["line"] for p in s["problems"]["first"] if p["reason"] == "garbled"} == {i + 1 for i in bad}
    assert s["ignored_objects"] == 2  # the two events are not frames, and not garbage either


def test_issue9_10_trc_line_python_can_skips_is_counted(tmp_path, capsys, short_msgs) -> None:
    lines = write(tmp_path / "ok.trc", short_msgs[:300]).read_text().splitlines()
    target = next(i for i in range(len(lines) // 2, len(lines)) if " DT " in lines[i])
    lines[target] = lines[target].replace(" DT ", " XX ")
    log = tmp_path / "bad.trc"
    log.write_text("\n".join(lines) + "\n")
    code, _out, _err = replay(capsys, log, "--out", tmp_path / "o", "--no-plots", "--no-rerun")
    s = summary(tmp_path / "o")
    assert code == 0 and s["rejected"] == {"garbled": 1} and s["decoded"] == 299
    assert [p["line"] for p in s["problems"]["first"]] == [target + 1]


@pytest.mark.parametrize("name", ["random.asc", "blf_bytes.log", "random.trc", "random.csv"])
def test_issue9_10_a_log_without_a_frame_is_an_error(tmp_path, capsys, short_msgs, name) -> None:
    log = tmp_path / name
    if name.startswith("blf"):
        log.write_bytes(write(tmp_path / "real.blf", short_msgs[:2000]).read_bytes())
    else:
        log.write_bytes(random.Random(9).randbytes(20000))
    code, _out, err = replay(capsys, log, "--out", tmp_path / "o", "--no-plots")
    s = summary(tmp_path / "o")
    assert code == 1 and not s["complete"]
    assert "no CAN frame" in s["error"] and "--format" in s["error"] and "error:" in err
    assert s["decoded"] == 0 and s["frames"] == sum(s["problems"]["counts"].values()) > 0  # every line counted


def test_truncated_gzip_exits_1(tmp_path, capsys, short_msgs) -> None:
    gz = write(tmp_path / "r.log.gz", short_msgs).read_bytes()
    cut = tmp_path / "cut.log.gz"
    cut.write_bytes(gz[: len(gz) // 2])
    code, _, _err = replay(capsys, cut, "--out", tmp_path / "o", "--no-rerun", "--no-plots")
    s = summary(tmp_path / "o")
    assert code == EXIT_TRUNCATED and not s["complete"] and s["truncated"] is True  # was 1 before exit 3 (issue 9.8)
    assert 0 < s["decoded"] < len(short_msgs)
    assert "line" in s["error"]


def test_issue9_8_blf_never_closed_by_its_writer_exits_3(tmp_path, capsys, short_msgs) -> None:
    """A killed writer leaves python-can's provisional header (file size 144): every frame is
    read and re-run, and the exit code, the summary and stderr say "truncated"."""
    import struct

    data = bytearray(write(tmp_path / "ok.blf", short_msgs).read_bytes())
    struct.pack_into("<Q", data, 16, 144)  # the header BLFWriter writes before stop()
    log = tmp_path / "killed.blf"
    log.write_bytes(bytes(data))
    code, _out, err = replay(capsys, log, "--out", tmp_path / "o", "--no-plots")
    s = summary(tmp_path / "o")
    assert code == EXIT_TRUNCATED == 3
    assert s["truncated"] is True and s["complete"] is False and "never completed" in s["error"]
    assert s["frames"] == s["decoded"] == len(short_msgs) and s["rerun"]["diverged"] == 0
    assert "truncated" in err
    code, _out, _err = replay(capsys, tmp_path / "ok.blf", "--out", tmp_path / "o2", "--no-plots", "--no-rerun")
    assert code == 0 and summary(tmp_path / "o2")["truncated"] is False


def test_issue9_8_asc_without_end_of_trigger_block_exits_3(tmp_path, capsys, short_msgs) -> None:
    lines = write(tmp_path / "ok.asc", short_msgs[:500]).read_text().splitlines(keepends=True)
    assert lines[-1].startswith("End TriggerBlock")
    log = tmp_path / "killed.asc"
    log.write_text("".join(lines[:-1]))
    code, _out, _err = replay(capsys, log, "--out", tmp_path / "o", "--no-plots", "--no-rerun")
    s = summary(tmp_path / "o")
    assert code == 3 and s["truncated"] is True and "End TriggerBlock" in s["error"]
    assert s["frames"] == s["decoded"] == 500


def test_issue9_8_help_documents_exit_3(capsys) -> None:
    with pytest.raises(SystemExit):
        cli.main(["replay", "--help"])
    assert "3: log truncated" in " ".join(capsys.readouterr().out.split())


def _set_time(line: str, stamp: str) -> str:
    return f"({stamp})" + line[line.index(")") + 1 :]


def _shift_time(line: str, by_s: float) -> str:
    return _set_time(line, f"{float(line[1 : line.index(')')]) + by_s:.6f}")


def test_issue9_9_bad_timestamps_are_counted_and_timing_stays_sane(tmp_path, capsys, short_msgs) -> None:
    lines = write(tmp_path / "ok.log", short_msgs).read_text().splitlines()
    lines[100] = _set_time(lines[100], "inf")
    lines[200] = _set_time(lines[200], "nan")
    lines[300] = _set_time(lines[300], "1699999000.000000")  # one frame 1000 s behind its neighbours
    lines[2000:] = [_shift_time(x, -5.0) for x in lines[2000:]]  # the clock set back 5 s for good
    log = tmp_path / "bad_time.log"
    log.write_text("\n".join(lines) + "\n")
    code, _out, err = replay(capsys, log, "--out", tmp_path / "o", "--no-plots")
    s = summary(tmp_path / "o")
    assert code == 0 and s["frames"] == s["decoded"] == len(short_msgs)
    assert {k: v for k, v in s["problems"]["counts"].items() if k.startswith("timestamp")} == {
        "timestamp_nonfinite": 2, "timestamp_outlier": 1, "timestamp_backwards": 1}
    where = {(p["reason"], p["line"]) for p in s["problems"]["first"]}
    assert {("timestamp_nonfinite", 101), ("timestamp_nonfinite", 201), ("timestamp_outlier", 301),
            ("timestamp_backwards", 2001)} <= where
    assert "timestamp_backwards 1" in err
    assert s["duration_s"] == pytest.approx(1.2, abs=0.01)
    for name, m in s["messages"].items():
        ia = m["inter_arrival_s"]
        assert ia["mean"] is not None and ia["std"] is not None and ia["negative"] == 0, name
        assert 0 <= ia["min"] <= ia["max"] <= 0.11, name
        assert m["rate_hz"] == pytest.approx(1.0 / m["cycle_time_s"], rel=0.02), name
    assert s["rerun"]["diverged"] == 0 and s["first_divergence_s"] is None


def test_issue9_9_first_divergence_uses_sane_log_time(tmp_path, capsys, codec, short_msgs) -> None:
    msgs = list(short_msgs)
    cmd_id = codec.frame_id("CTRL_CMD")
    i = [k for k, m in enumerate(msgs) if m.arbitration_id == cmd_id][700]
    dec = codec.decode(cmd_id, msgs[i].data)
    sig = dict(dec.signals, Act2ForceCmd=dec.signals["Act2ForceCmd"] + 0.25)
    msgs[i] = can.Message(timestamp=msgs[i].timestamp, arbitration_id=cmd_id, is_extended_id=False,
                          data=codec.encode("CTRL_CMD", sig, dec.counter), is_rx=False)
    lines = write(tmp_path / "run.log", msgs).read_text().splitlines()
    lines[0] = _set_time(lines[0], "nan")
    lines[1000:] = [_shift_time(x, -3.0) for x in lines[1000:]]
    (tmp_path / "bad.log").write_text("\n".join(lines) + "\n")
    code, _out, _ = replay(capsys, tmp_path / "bad.log", "--out", tmp_path / "o", "--no-plots")
    s = summary(tmp_path / "o")
    assert code == 0 and s["rerun"]["diverged"] == 1
    assert s["first_divergence_s"] == pytest.approx(msgs[i].timestamp - T0, abs=1e-3)


def test_issue9_9_onto_bus_never_sleeps_on_a_bad_timestamp(tmp_path, short_msgs) -> None:
    import subprocess
    import sys

    lines = write(tmp_path / "ok.log", short_msgs[:400]).read_text().splitlines()
    lines[50] = _set_time(lines[50], "inf")
    lines[100] = _set_time(lines[100], "nan")
    lines[150:] = [_shift_time(x, -30.0) for x in lines[150:]]
    (tmp_path / "bad.log").write_text("\n".join(lines) + "\n")
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-m", "brdct_hil", "replay", str(tmp_path / "bad.log"), "--out", str(tmp_path / "o"),
                        "--onto-bus", f"virtual:bad-time-{time.time_ns()}", "--no-plots"],
                       capture_output=True, text=True, timeout=30, cwd=Path(__file__).resolve().parents[1])
    took = time.monotonic() - t0
    assert p.returncode == 0, p.stderr
    s = summary(tmp_path / "o")
    assert s["onto_bus"]["sent"] + s["onto_bus"]["commands_withheld"] == 400
    assert took < 20  # the log spans 0.1 s; before, the inf line slept 60 s


def test_usage_errors_exit_2(tmp_path, capsys) -> None:
    code, _, err = replay(capsys, tmp_path / "missing.blf")
    assert code == 2 and "not found" in err
    (tmp_path / "x.xyz").write_text("")
    code, _, err = replay(capsys, tmp_path / "x.xyz")
    assert code == 2 and "format" in err
    (tmp_path / "e.log").write_text("")
    code, _, err = replay(capsys, tmp_path / "e.log", "--filter", "NO_SUCH_FRAME")
    assert code == 2 and "NO_SUCH_FRAME" in err
    code, _, err = replay(capsys, tmp_path / "e.log", "--dbc", tmp_path / "nope.dbc")
    assert code == 2 and "DBC" in err
    code, _, err = replay(capsys, tmp_path / "e.log", "--config", tmp_path / "nope.yaml")
    assert code == 2 and "nope.yaml" in err
    code, _out, err = replay(capsys, tmp_path / "e.log")
    assert code == 1 and "empty file" in err  # was exit 0, "0 frames": a log without a frame is an error (issue 9.10)


# -- outputs ---------------------------------------------------------------------------------------


def test_signals_csv_and_filter(tmp_path, capsys, short_msgs, codec) -> None:
    log = write(tmp_path / "r.blf", short_msgs)
    code, _, _ = replay(capsys, log, "--out", tmp_path / "o", "--filter", "BENCH_SPEED", "--filter", "ctrl_cmd",
                        "--no-rerun", "--no-plots")
    assert code == 0
    files = sorted(p.name for p in (tmp_path / "o" / "signals").glob("*.csv"))
    assert files == ["BENCH_SPEED.csv", "CTRL_CMD.csv"]
    rows = (tmp_path / "o" / "signals" / "BENCH_SPEED.csv").read_text().splitlines()
    assert rows[0] == "record,t_s,dir,counter,PsSpeed,Clutch2Speed,WheelSpeed"
    first = next(m for m in short_msgs if m.arbitration_id == codec.frame_id("BENCH_SPEED"))
    dec = codec.decode(first.arbitration_id, first.data)
    _rec, _t, d, c, *vals = rows[1].split(",")
    assert d == "rx" and int(c) == dec.counter
    assert [float(v) for v in vals] == pytest.approx([dec.signals[s] for s in ("PsSpeed", "Clutch2Speed", "WheelSpeed")], abs=1e-12)
    assert len(rows) == 1201


def test_parquet_when_pyarrow_is_there(tmp_path, capsys, short_msgs) -> None:
    pq = pytest.importorskip("pyarrow.parquet", reason="pyarrow not installed (Parquet output is optional)")
    log = write(tmp_path / "r.blf", short_msgs)
    replay(capsys, log, "--out", tmp_path / "o", "--no-rerun", "--no-plots")
    t = pq.read_table(tmp_path / "o" / "signals" / "BENCH_SPEED.parquet").to_pydict()
    rows = (tmp_path / "o" / "signals" / "BENCH_SPEED.csv").read_text().splitlines()[1:]
    assert len(t["PsSpeed"]) == len(rows) == 1200
    for j in (0, 599, 1199):
        rec, _, d, c, *vals = rows[j].split(",")
        assert (t["record"][j], t["dir"][j], t["counter"][j]) == (int(rec), d, int(c))
        assert [t[s][j] for s in ("PsSpeed", "Clutch2Speed", "WheelSpeed")] == pytest.approx([float(v) for v in vals], abs=1e-12)


def test_progress_bar_only_when_asked(tmp_path, capsys, short_msgs) -> None:
    log = write(tmp_path / "r.blf", short_msgs)
    run_replay(ReplayOptions(log=log, rerun=False, progress=True))
    assert "replay 100.0%" in capsys.readouterr().err
    run_replay(ReplayOptions(log=log, rerun=False))  # stderr is not a terminal here
    assert capsys.readouterr().err == ""


# -- onto the bus ----------------------------------------------------------------------------------


def _collect(channel: str):
    bus = can.Bus(interface="virtual", channel=channel)
    return bus


def _drain(bus) -> list[can.Message]:
    out = []
    while (m := bus.recv(0.05)) is not None:
        out.append(m)
    return out


def test_onto_bus_withholds_commands_unless_allowed(tmp_path, capsys, short_msgs, codec) -> None:
    msgs = short_msgs[:400]
    log = write(tmp_path / "r.blf", msgs)
    chan = f"replay-{time.monotonic_ns()}"
    rx = _collect(chan)
    try:
        code, out, _ = replay(capsys, log, "--onto-bus", f"virtual:{chan}", "--speed", "0", "--out", tmp_path / "o")
        got = _drain(rx)
        cmd_id = codec.frame_id("CTRL_CMD")
        want = [m for m in msgs if m.arbitration_id != cmd_id]
        assert code == 0 and "withheld" in out
        assert [(m.arbitration_id, bytes(m.data)) for m in got] == [(m.arbitration_id, bytes(m.data)) for m in want]
        s = summary(tmp_path / "o")
        assert s["onto_bus"]["sent"] == len(want) and s["onto_bus"]["commands_withheld"] == len(msgs) - len(want)
        assert s["rerun"] is None

        code, _, err = replay(capsys, log, "--onto-bus", f"virtual:{chan}", "--filter", "CTRL_CMD")
        assert code == 2 and "--allow-commands" in err
        assert _drain(rx) == []

        code, _, _ = replay(capsys, log, "--onto-bus", f"virtual:{chan}", "--speed", "0", "--allow-commands",
                            "--filter", "CTRL_CMD", "--filter", "BENCH_TORQUE")
        got = _drain(rx)
        keep = {cmd_id, codec.frame_id("BENCH_TORQUE")}
        assert code == 0
        assert [bytes(m.data) for m in got] == [bytes(m.data) for m in msgs if m.arbitration_id in keep]
    finally:
        rx.shutdown()


def _replay_onto(capsys, tmp_path: Path, msgs: list[can.Message], *args) -> tuple[int, str, list[can.Message]]:
    """Write ``msgs`` as BLF, replay them ``--onto-bus`` a fresh virtual channel at full speed; (code, stdout, received)."""
    log = write(tmp_path / "r.blf", msgs)
    chan = f"onto-{time.monotonic_ns()}"
    rx = _collect(chan)
    try:
        code, out, _ = replay(capsys, log, "--onto-bus", f"virtual:{chan}", "--speed", "0", *args)
        return code, out, _drain(rx)
    finally:
        rx.shutdown()


def _key(m: can.Message) -> tuple:
    return (m.arbitration_id, m.is_extended_id, m.is_fd, m.is_remote_frame, bytes(m.data) if not m.is_remote_frame else b"")


def _aliases(codec: BusCodec, fid: int, data: bytes, t: float) -> list[can.Message]:
    """Frames with ID number ``fid`` that are not its 11-bit data frame: 29-bit, CAN FD, remote."""
    return [
        can.Message(timestamp=t, arbitration_id=fid, is_extended_id=True, data=data, is_rx=False, channel=0),
        can.Message(timestamp=t + 1e-6, arbitration_id=fid, is_extended_id=False, is_fd=True, data=data, is_rx=False, channel=0),
        can.Message(timestamp=t + 2e-6, arbitration_id=fid, is_extended_id=False, is_remote_frame=True, dlc=len(data),
                    is_rx=False, channel=0),
    ]


def test_issue9_onto_bus_withholds_ctrl_cmd_and_frames_with_its_id_number(tmp_path, capsys, short_msgs, codec) -> None:
    cmd_id = codec.frame_id("CTRL_CMD")
    msgs = list(short_msgs[:400])
    t = msgs[200].timestamp
    last_cmd = bytes(next(m for m in reversed(msgs) if m.arbitration_id == cmd_id).data)
    extra = [*_aliases(codec, cmd_id, last_cmd, t),  # a logged 29-bit 0x00000100 with a valid CTRL_CMD, ...
             can.Message(timestamp=t, arbitration_id=codec.frame_id("BENCH_SPEED"), is_extended_id=True, data=bytes(8), channel=0)]
    msgs[200:200] = extra
    code, out, got = _replay_onto(capsys, tmp_path, msgs, "--out", tmp_path / "o")
    assert code == 0
    assert [_key(m) for m in got] == [_key(m) for m in msgs if m.arbitration_id != cmd_id]  # 29-bit 0x110 forwarded
    ob = summary(tmp_path / "o")["onto_bus"]
    n_cmd = sum(1 for m in short_msgs[:400] if m.arbitration_id == cmd_id)
    assert (ob["commands_withheld"], ob["command_aliases_withheld"]) == (n_cmd, 3)
    assert "+3 other frames with its ID number" in out
    code, _, got = _replay_onto(capsys, tmp_path, msgs, "--allow-commands")
    assert code == 0 and [_key(m) for m in got] == [_key(m) for m in msgs]


def test_issue9_onto_bus_withholds_a_29bit_ctrl_cmd_of_the_dbc(tmp_path, capsys, short_msgs, codec, monkeypatch) -> None:
    """Where the DBC gives CTRL_CMD a 29-bit ID, its 29-bit frames are the commands (and the 11-bit one an alias).

    The shipped contract fixes CTRL_CMD at 11-bit 0x100; this test runs under a contract that
    moves it to 29-bit (a bench with other IDs ships its own contract)."""
    import dataclasses
    import re

    from brdct_hil.bus import contract

    ext_contract = dict(contract.REQUIRED, CTRL_CMD=dataclasses.replace(contract.REQUIRED["CTRL_CMD"], extended=True))
    monkeypatch.setattr(contract, "REQUIRED", ext_contract)

    dbc = tmp_path / "ext.dbc"
    dbc.write_text(re.sub(r"\b(BO_|SG_|VAL_) 256\b", r"\1 2147483904", codec.path.read_text(encoding="utf-8")), encoding="utf-8")
    ext = BusCodec(dbc)
    assert ext.message("CTRL_CMD").is_extended_frame and ext.frame_id("CTRL_CMD") == 0x100
    cmd_id = 0x100
    msgs = []
    for m in short_msgs[:300]:
        msgs.append(m)
        if m.arbitration_id == cmd_id:
            msgs.append(can.Message(timestamp=m.timestamp + 1e-6, arbitration_id=cmd_id, is_extended_id=True, data=m.data,
                                    is_rx=False, channel=0))
    n = sum(1 for m in short_msgs[:300] if m.arbitration_id == cmd_id)
    code, _, got = _replay_onto(capsys, tmp_path, msgs, "--dbc", dbc, "--out", tmp_path / "o")
    s = summary(tmp_path / "o")
    assert code == 0 and all(m.arbitration_id != cmd_id for m in got) and len(got) == len(msgs) - 2 * n
    assert (s["onto_bus"]["commands_withheld"], s["onto_bus"]["command_aliases_withheld"]) == (n, n)
    assert s["messages"]["CTRL_CMD"]["id"] == "0x00000100" and s["messages"]["CTRL_CMD"]["ok"] == n
    assert s["unknown_ids"] == {"0x100": n}


def test_issue9_replay_decodes_by_id_format_and_never_remote_fd_or_error_frames(tmp_path, capsys, short_msgs, codec) -> None:
    """Aliases of CTRL_CMD and BENCH_SPEED with altered payloads change neither decoding nor the re-run; 29-bit IDs
    print with 8 hex digits."""
    cmd_id, speed_id = codec.frame_id("CTRL_CMD"), codec.frame_id("BENCH_SPEED")
    msgs = list(short_msgs)
    i_cmd = [i for i, m in enumerate(msgs) if m.arbitration_id == cmd_id][700]
    dec = codec.decode(cmd_id, msgs[i_cmd].data)
    fake_cmd = codec.encode("CTRL_CMD", {**dec.signals, "Act2ForceCmd": dec.signals["Act2ForceCmd"] + 0.25}, dec.counter)
    i_speed = [i for i, m in enumerate(msgs) if m.arbitration_id == speed_id][500]
    sp = codec.decode(speed_id, msgs[i_speed].data)
    fake_speed = codec.encode("BENCH_SPEED", {**sp.signals, "PsSpeed": sp.signals["PsSpeed"] + 30.0}, sp.counter)
    t_cmd, t_speed = msgs[i_cmd].timestamp - 1e-5, msgs[i_speed].timestamp - 1e-5
    msgs[i_cmd:i_cmd] = [*_aliases(codec, cmd_id, fake_cmd, t_cmd),
                         can.Message(timestamp=t_cmd + 3e-6, arbitration_id=cmd_id, is_error_frame=True, data=fake_cmd, channel=0)]
    msgs[i_speed:i_speed] = _aliases(codec, speed_id, fake_speed, t_speed)[:2]
    code, _, err = replay(capsys, write(tmp_path / "run.blf", msgs), "--out", tmp_path / "o", "--no-plots")
    s = summary(tmp_path / "o")
    assert code == 0
    assert_bit_identical(s, 1200)  # the re-run saw only the real frames
    assert s["decoded"] == len(short_msgs)
    assert s["unknown_ids"] == {"0x00000100": 1, "0x00000110": 1}
    assert s["rejected"] == {"unknown_id": 2, "fd_mismatch": 2, "remote_frame": 1, "error_frame": 1}
    cmd, speed = s["messages"]["CTRL_CMD"], s["messages"]["BENCH_SPEED"]
    assert (cmd["ok"], cmd["fd_mismatch_frames"], cmd["remote_frames"], cmd["id"]) == (1200, 1, 1, "0x100")
    assert (speed["ok"], speed["fd_mismatch_frames"], speed["crc_failures"], speed["dlc_failures"]) == (1200, 1, 0, 0)
    assert "id=0x00000100" in err and "id=0x00000110" in err and "id=0x100" not in err and "id=0x110" not in err
    rows = (tmp_path / "o" / "signals" / "BENCH_SPEED.csv").read_text().splitlines()
    assert len(rows) == 1 + 1200


def test_onto_bus_keeps_the_timing(tmp_path, capsys) -> None:
    msgs = [can.Message(timestamp=T0 + 0.004 * i, arbitration_id=0x7A0, data=bytes([i]), is_extended_id=False)
            for i in range(51)]  # 0.2 s
    log = write(tmp_path / "t.log", msgs)
    chan = f"timing-{time.monotonic_ns()}"
    rx = _collect(chan)
    try:
        for speed, span in (("1", 0.2), ("4", 0.05)):
            t = time.perf_counter()
            code, _, _ = replay(capsys, log, "--onto-bus", f"virtual:{chan}", "--speed", speed)
            elapsed = time.perf_counter() - t
            got = _drain(rx)
            assert code == 0 and len(got) == 51
            gaps = np.diff([m.timestamp for m in got])
            assert got[-1].timestamp - got[0].timestamp == pytest.approx(span, abs=0.015)
            # absolute schedule: a late frame is followed by a short gap, the median stays on time
            assert float(np.median(gaps)) == pytest.approx(0.004 / float(speed), rel=0.15)
            assert elapsed < span + 2.0
    finally:
        rx.shutdown()


def test_onto_bus_bad_spec(tmp_path, capsys) -> None:
    (tmp_path / "e.log").write_text("")
    code, _, err = replay(capsys, tmp_path / "e.log", "--onto-bus", "nocolon")
    assert code == 2 and "INTERFACE:CHANNEL" in err
    code, _, err = replay(capsys, tmp_path / "e.log", "--onto-bus", "no_such_interface:x")
    assert code == 2 and "no_such_interface" in err


# -- the shared Measurement mapping ----------------------------------------------------------------


def test_measurement_from_frames_mapping() -> None:
    values = {
        "BENCH_SPEED": {"PsSpeed": 1.0, "Clutch2Speed": 2.0, "WheelSpeed": 3.0},
        "BENCH_ACTUATOR": {"Act1Angle": 0.01, "Act2Angle": 0.02, "Act1Force": 10.0, "Act2Force": 20.0},
        "BENCH_TORQUE": {"PsTorque": 17.0, "DriveTorque": 200.0},
        "BENCH_STATUS": {"Clutch1Speed": 4.0, "BenchState": 0},
    }
    m = measurement_from_frames(values, 0.5)
    assert (m.t_s, m.w_ps_rad_s, m.w_c1_rad_s, m.w_c2_rad_s, m.w_v_rad_s) == (0.5, 1.0, 4.0, 2.0, 3.0)
    assert (m.theta1_rad, m.force1_n, m.theta2_rad, m.force2_n, m.t_ps_nm, m.t_d_nm) == (0.01, 10.0, 0.02, 20.0, 17.0, 200.0)
    b = MeasurementBuilder(1.5)
    b.accept("BENCH_STATUS", values["BENCH_STATUS"])
    b.accept("BENCH_SPEED", {"Clutch2Speed": 1.0})
    b.accept("BENCH_SPEED", {"Clutch2Speed": 1.8})  # only the first speed after a status is the reference
    assert b.measurement(values, 0.5).w_c1_rad_s == 4.0 + 1.5 * (2.0 - 1.0)
    with pytest.raises(KeyError, match="BENCH_STATUS"):
        measurement_from_frames({k: v for k, v in values.items() if k != "BENCH_STATUS"}, 0.0)
    with pytest.raises(KeyError, match="PsTorque"):
        measurement_from_frames({**values, "BENCH_TORQUE": {"DriveTorque": 1.0}}, 0.0)
    assert sensor_set_time_s(509, 0.001) == 509 * 0.001
    assert math.isclose(sensor_set_time_s(3, 0.001), 0.003)


def test_mf4_without_asammdf_is_a_clear_error(tmp_path, capsys) -> None:
    try:
        import asammdf  # noqa: F401
    except ImportError:
        pass
    else:
        pytest.skip("asammdf is installed")
    (tmp_path / "x.mf4").write_bytes(b"MDF     ")
    code, _, err = replay(capsys, tmp_path / "x.mf4")
    assert code == 2 and "asammdf" in err


def test_node_config_and_law_select_the_rerun_controller(tmp_path, capsys, short_msgs) -> None:
    log = write(tmp_path / "r.blf", short_msgs)
    node = Path(cli.__file__).resolve().parents[1] / "config" / "softhil.yaml"
    if node.is_file():
        code, _, _ = replay(capsys, log, "--config", node, "--out", tmp_path / "a", "--no-plots")
        assert code == 0
        assert_bit_identical(summary(tmp_path / "a"), 1200)
    code, _, _ = replay(capsys, log, "--law", "none", "--out", tmp_path / "b", "--no-plots")
    s = summary(tmp_path / "b")
    assert code == 0 and s["rerun"]["diverged"] > 0 and s["first_divergence_s"] is not None


# -- hostile review of the issue-9 fixes ----------------------------------------------------------

_BAD_IDS = [(0x880, False), (0x20000080, False), (0x40000080, False), (0x20000080, True), (0x40000100, True)]


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log", ".csv", ".trc"])
def test_issue9_review_ids_out_of_range_are_garbled_never_masked(tmp_path, capsys, short_msgs, codec, suffix) -> None:
    """An ID above 0x7FF (11-bit) or 0x1FFFFFFF (29-bit) is garbled, not masked into a valid frame of the DBC."""
    sup = next(m for m in short_msgs if m.arbitration_id == codec.frame_id("SUPERVISOR_REQ"))
    msgs = list(short_msgs)
    for k, (ident, ext) in enumerate(_BAD_IDS):
        msgs.insert(50 + k, can.Message(timestamp=msgs[50].timestamp, arbitration_id=ident, is_extended_id=ext,
                                        data=sup.data, channel=0, check=False))
    code, _, _ = replay(capsys, write(tmp_path / f"run{suffix}", msgs), "--out", tmp_path / "o", "--no-plots", "--no-rerun")
    s = summary(tmp_path / "o")
    n_sup = sum(m.arbitration_id == sup.arbitration_id for m in short_msgs)
    assert code == 0 and s["decoded"] == len(short_msgs)
    assert s["messages"]["SUPERVISOR_REQ"]["count"] == n_sup
    # candump -L has no 29-bit ID with bit 29 set: that bit is CAN_ERR_FLAG, an error frame (never decoded)
    expect = {"garbled": 3, "error_frame": 2} if suffix == ".log" else {"garbled": len(_BAD_IDS)}
    assert s["rejected"] == expect and not s["unknown_ids"]


def test_issue9_review_csv_ids_beyond_32_bits_are_garbled(tmp_path, capsys, short_msgs) -> None:
    lines = write(tmp_path / "ok.csv", short_msgs).read_text().splitlines()
    row = next(x for x in lines[1:] if x.split(",")[1] in ("0x80", "0x080"))
    t, _, _, *rest = row.split(",")
    bad = [",".join([t, ident, ext, *rest]) for ident, ext in
           [("0x20000080", "0"), ("0x80000080", "0"), ("0x100000080", "0"), ("0x40000080", "0"), ("0x100000080", "1")]]
    log = tmp_path / "bad.csv"
    log.write_text("\n".join(lines[:60] + bad + lines[60:]) + "\n")
    code, _, _ = replay(capsys, log, "--out", tmp_path / "o", "--no-plots", "--no-rerun")
    s = summary(tmp_path / "o")
    assert code == 0 and s["decoded"] == len(short_msgs) and s["rejected"] == {"garbled": len(bad)}
    assert {p["line"] for p in s["problems"]["first"] if p["reason"] == "garbled"} == set(range(61, 61 + len(bad)))


@pytest.mark.parametrize("ident", ["+80", "80", "-80", "0080", "0x080", "-0000080", "000000080", "_80"])
def test_issue9_review_candump_ids_are_3_or_8_hex_digits(tmp_path, capsys, short_msgs, ident) -> None:
    lines = write(tmp_path / "ok.log", short_msgs).read_text().splitlines()
    ts, iface, frame = lines[5].split()[:3]
    lines.insert(6, f"{ts} {iface} {ident}#{frame.partition('#')[2]}")
    log = tmp_path / "bad.log"
    log.write_text("\n".join(lines) + "\n")
    code, _, _ = replay(capsys, log, "--out", tmp_path / "o", "--no-plots", "--no-rerun")
    s = summary(tmp_path / "o")
    assert code == 0 and s["decoded"] == len(short_msgs) and s["rejected"] == {"garbled": 1}
    assert [p["line"] for p in s["problems"]["first"] if p["reason"] == "garbled"] == [7]


def test_issue9_review_csv_flag_columns_other_than_0_or_1_are_garbled(tmp_path, capsys, short_msgs) -> None:
    lines = write(tmp_path / "ok.csv", short_msgs).read_text().splitlines()
    t, ident, _, _, _, *rest = lines[1].split(",")
    variants = [("true", "0", "0"), ("True", "0", "0"), ("2", "0", "0"), ("x", "0", "0"), (" 1", "0", "0"),
                ("", "0", "0"), ("0", "yes", "0"), ("0", "0", "E"), ("0", "00", "0")]
    bad = [",".join([t, ident, e, r, x, *rest]) for e, r, x in variants]
    log = tmp_path / "bad.csv"
    log.write_text("\n".join(lines[:30] + bad + lines[30:]) + "\n")
    code, _, _ = replay(capsys, log, "--out", tmp_path / "o", "--no-plots", "--no-rerun")
    s = summary(tmp_path / "o")
    assert code == 0 and s["decoded"] == len(short_msgs) and s["rejected"] == {"garbled": len(bad)}
    assert {p["line"] for p in s["problems"]["first"] if p["reason"] == "garbled"} == set(range(31, 31 + len(bad)))


def _set_obj_size(data: bytearray, at: int, size: int) -> None:
    import struct

    struct.pack_into("<L", data, at + 8, size)


def _blf_replay(capsys, tmp_path: Path, data: bytes) -> tuple[int, dict, str]:
    bad = tmp_path / "bad.blf"
    bad.write_bytes(bytes(data))
    code, _, err = replay(capsys, bad, "--out", tmp_path / "o", "--no-plots", "--no-rerun")
    return code, summary(tmp_path / "o"), err


def test_issue9_review_blf_container_swallowing_the_next_keeps_its_frames(tmp_path, capsys, shift_msgs) -> None:
    data = bytearray(write(tmp_path / "full.blf", shift_msgs).read_bytes())
    offs = _blf_containers(bytes(data))
    k = len(offs) // 2
    _set_obj_size(data, offs[k], offs[k + 2] - offs[k])  # container k's size reaches over container k+1
    code, s, err = _blf_replay(capsys, tmp_path, data)
    assert code == 1 and s["complete"] is False and s["truncated"] is False and "corrupt" in s["error"]
    assert s["frames"] == s["decoded"] == len(shift_msgs)  # the swallowed container's frames are read
    assert s["problems"]["counts"]["corrupt_header"] == 1 and "corrupt_header" in err


def test_issue9_review_blf_huge_object_size_resyncs_and_exits_1(tmp_path, capsys, shift_msgs) -> None:
    data = bytearray(write(tmp_path / "full.blf", shift_msgs).read_bytes())
    offs = _blf_containers(bytes(data))
    _set_obj_size(data, offs[1], 0xFFFFFF00)
    code, s, _ = _blf_replay(capsys, tmp_path, data)
    assert code == 1 and s["truncated"] is False and "corrupt" in s["error"]
    assert s["frames"] == s["decoded"] == len(shift_msgs)


def test_issue9_review_blf_nul_bytes_inserted_resync_on_the_next_container(tmp_path, capsys, shift_msgs) -> None:
    data = write(tmp_path / "full.blf", shift_msgs).read_bytes()
    offs = _blf_containers(data)
    mid = (offs[1] + offs[2]) // 2  # inside the body of container 2
    (tmp_path / "a.blf").write_bytes(data[: offs[1]])
    (tmp_path / "b.blf").write_bytes(data[: offs[2]])
    before = _python_can_count(tmp_path / "a.blf")
    in_c2 = _python_can_count(tmp_path / "b.blf") - before
    code, s, _ = _blf_replay(capsys, tmp_path, data[:mid] + b"\0" * 4096 + data[mid:])
    assert code == 1 and s["truncated"] is False and "corrupt" in s["error"]
    assert s["decoded"] >= len(shift_msgs) - in_c2 - 2  # the containers after the damage are read
    assert s["decoded"] < len(shift_msgs)
    assert s["problems"]["counts"]["corrupt_header"] >= 1


def test_issue9_review_blf_cut_after_its_file_header_exits_3(tmp_path, capsys, shift_msgs) -> None:
    data = write(tmp_path / "full.blf", shift_msgs).read_bytes()
    code, s, err = _blf_replay(capsys, tmp_path, data[:144])
    assert code == EXIT_TRUNCATED and s["truncated"] is True and s["frames"] == 0
    assert "truncated" in err


def _timing_is_sane(s: dict) -> None:
    assert s["duration_s"] == pytest.approx(1.2, abs=0.01)
    for name, m in s["messages"].items():
        ia = m["inter_arrival_s"]
        assert ia["negative"] == 0 and 0 <= ia["min"] <= ia["max"] <= 0.11, name
        assert m["rate_hz"] == pytest.approx(1.0 / m["cycle_time_s"], rel=0.02), name


def test_issue9_review_a_run_of_zero_timestamps_is_counted_per_frame(tmp_path, capsys, short_msgs) -> None:
    lines = write(tmp_path / "ok.log", short_msgs).read_text().splitlines()
    lines[1000:1020] = [_set_time(x, "0.000000") for x in lines[1000:1020]]
    log = tmp_path / "zeros.log"
    log.write_text("\n".join(lines) + "\n")
    code, _, _ = replay(capsys, log, "--out", tmp_path / "o", "--no-plots")
    s = summary(tmp_path / "o")
    assert code == 0 and s["decoded"] == len(short_msgs)
    assert {k: v for k, v in s["problems"]["counts"].items() if k.startswith("timestamp")} == {"timestamp_outlier": 20}
    _timing_is_sane(s)


def test_issue9_review_a_clock_jump_forward_is_counted(tmp_path, capsys, short_msgs) -> None:
    lines = write(tmp_path / "ok.log", short_msgs).read_text().splitlines()
    half = len(lines) // 2
    lines[half:] = [_shift_time(x, 3600.0) for x in lines[half:]]
    log = tmp_path / "jump.log"
    log.write_text("\n".join(lines) + "\n")
    code, _, err = replay(capsys, log, "--out", tmp_path / "o", "--no-plots")
    s = summary(tmp_path / "o")
    assert code == 0 and s["decoded"] == len(short_msgs)
    assert {k: v for k, v in s["problems"]["counts"].items() if k.startswith("timestamp")} == {"timestamp_jump": 1}
    assert ("timestamp_jump", half + 1) in {(p["reason"], p.get("line")) for p in s["problems"]["first"]}
    assert "timestamp_jump 1" in err
    _timing_is_sane(s)
    assert s["rerun"]["diverged"] == 0


def test_issue9_review_remote_and_fd_frames_are_not_in_the_message_figures(tmp_path, capsys, short_msgs, codec) -> None:
    cmd_id = codec.frame_id("CTRL_CMD")
    msgs = list(short_msgs)
    real = [i for i, m in enumerate(msgs) if m.arbitration_id == cmd_id]
    for i in reversed(real[100:110]):
        t = msgs[i].timestamp - 1e-5
        msgs.insert(i, can.Message(timestamp=t, arbitration_id=cmd_id, is_remote_frame=True, dlc=8, channel=0, is_extended_id=False))
        msgs.insert(i, can.Message(timestamp=t, arbitration_id=cmd_id, is_fd=True, data=msgs[i].data, channel=0, is_extended_id=False))
    code, _, _ = replay(capsys, write(tmp_path / "run.blf", msgs), "--out", tmp_path / "o", "--no-plots", "--no-rerun")
    s = summary(tmp_path / "o")
    cmd = s["messages"]["CTRL_CMD"]
    assert code == 0 and s["rejected"] == {"remote_frame": 10, "fd_mismatch": 10}
    assert (cmd["count"], cmd["ok"], cmd["remote_frames"], cmd["fd_mismatch_frames"]) == (len(real), len(real), 10, 10)
    ia = cmd["inter_arrival_s"]
    assert ia["min"] > 0.5 * cmd["cycle_time_s"] and ia["zero"] == 0  # no 10 us step to a rejected frame
    assert cmd["rate_hz"] == pytest.approx(1.0 / cmd["cycle_time_s"], rel=0.02)


def test_issue9_review_console_prints_uncompared_cycles(tmp_path, capsys, short_msgs, codec) -> None:
    cmd_id = codec.frame_id("CTRL_CMD")
    real = [i for i, m in enumerate(short_msgs) if m.arbitration_id == cmd_id]
    drop = set(real[300:305])
    msgs = [m for i, m in enumerate(short_msgs) if i not in drop]
    code, out, _ = replay(capsys, write(tmp_path / "run.blf", msgs), "--out", tmp_path / "o", "--no-plots")
    rr = summary(tmp_path / "o")["rerun"]
    assert rr["missing_command"] == 5
    assert f"not compared: {rr['missing_command']:,} sensor sets without a recorded CTRL_CMD, " \
           f"{rr['unmatched_commands']:,} recorded CTRL_CMD without a matching sensor set" in out


# -- the re-run goes through the service's RX checks ------------------------------------------------


def _softhil(tmp_path: Path, *inject: str) -> Path:
    from brdct_hil.softhil import run_softhil

    out = tmp_path / "sh"
    run_softhil(out_dir=out, plot=False, inject=list(inject), mode="lockstep")
    assert (out / "softhil_config.yaml").is_file()  # the run's resolved node config, for the re-run
    return out


@pytest.mark.parametrize("spec", [
    "noise:BENCH_SPEED.PsSpeed:sigma=2.0@0.3s+0.2s",   # gradient rule
    "out_of_range:BENCH_ACTUATOR.Act1Angle@0.3s+0.2s",  # range rule
    "stuck:BENCH_ACTUATOR.Act2Force:value=50@0.2s+0.5s",  # stuck-at (excited by the force command)
    "babble:0x001:rate_hz=5000@0.3s+0.2s",              # unknown-ID level
], ids=["gradient", "range", "stuck", "babble"])  # fmt: skip
def test_rerun_finds_the_services_trip_with_the_same_rx_checks(tmp_path, capsys, spec) -> None:
    """Implausible frames the service held and then tripped on: the re-run judges the same frames with
    the same RX checks, so it uses the same held values (no divergence before the trip), finds the trip
    at the service's cycle with its reason, compares nothing of the fault ramp, and ends with the same
    RX statistics. (A re-run with a bare E2E monitor stepped on the implausible values: 23 of 1024
    commands diverged on the gradient case.)"""
    out = _softhil(tmp_path, spec)
    stats = json.loads((out / "rx_stats.json").read_text())["safety"]
    trip = stats["transitions"][1]
    assert trip["to"] == "fault"
    code, _, err = replay(capsys, out / "runlog.blf", "--config", out / "softhil_config.yaml", "--out", tmp_path / "o", "--no-plots")
    assert code == 0, err
    s = summary(tmp_path / "o")
    rr = s["rerun"]
    assert rr["rx_faults"] == 1 and rr["service_faults"] == 0 and rr["rx_verdict_mismatch"] == 0
    first = rr["first_rx_fault"]
    assert first["t_ctrl_s"] == pytest.approx(trip["t_s"], abs=1e-9) and first["reason"] == trip["reason"]
    assert first["fault_bits"] == trip["bits"]
    assert rr["fault_ramp_cycles"] > 0
    assert_bit_identical(s, rr["steps"])
    assert rr["steps"] == round(trip["t_s"] / 1e-3)  # every armed cycle before the trip was re-run
    assert rr["rx_checks"] == stats["rx"]  # the same checks saw the same frames


def test_rerun_with_other_rx_rules_says_so(tmp_path, capsys) -> None:
    """A safety file that differs from the run's: a fault only the re-run sees is an RX-verdict mismatch
    (a divergence, the service's CTRL_STATUS stayed armed); a fault only the service saw shows as its
    CTRL_STATUS going unarmed (service_faults) and the re-run stops stepping there too."""
    from brdct_hil.params import CONFIG_DIR

    text = (CONFIG_DIR / "safety.yaml").read_text()
    assert "BENCH_SPEED.PsSpeed: 1.0 " in text
    tight, loose = tmp_path / "tight.yaml", tmp_path / "loose.yaml"
    tight.write_text(text.replace("BENCH_SPEED.PsSpeed: 1.0 ", "BENCH_SPEED.PsSpeed: 0.02 "))
    loose.write_text(text.replace("BENCH_SPEED.PsSpeed: 1.0 ", "BENCH_SPEED.PsSpeed: 50.0 "))
    out = _softhil(tmp_path, "noise:BENCH_SPEED.PsSpeed:sigma=2.0@0.3s+0.2s")
    cfg = out / "softhil_config.yaml"
    code, text_out, _ = replay(capsys, out / "runlog.blf", "--config", cfg, "--safety", tight, "--out", tmp_path / "t", "--no-plots")
    rr = summary(tmp_path / "t")["rerun"]
    assert code == 0 and rr["rx_verdict_mismatch"] == 1 and rr["diverged"] >= 1
    assert "rx_verdict_mismatch" in rr["first_divergence"] and "RX verdict mismatch" in text_out
    assert rr["first_rx_fault"]["t_ctrl_s"] < 0.3  # the noise-free PsSpeed already changes by > 0.02 per frame
    # the service's core kept stepping while the re-run's did not: no common state, the re-run stops comparing
    # (the armed cycles after it are not re-run, not "fault ramp")
    assert "stayed armed" in rr["stopped"] and rr["not_rerun_after_error"] > 100 and rr["fault_ramp_cycles"] <= 10
    code, _, _ = replay(capsys, out / "runlog.blf", "--config", cfg, "--safety", loose, "--out", tmp_path / "l", "--no-plots")
    rr = summary(tmp_path / "l")["rerun"]
    assert code == 0 and rr["rx_faults"] == 0 and rr["service_faults"] == 1 and rr["fault_ramp_cycles"] > 0
    trip_s = json.loads((out / "rx_stats.json").read_text())["safety"]["transitions"][1]["t_s"]
    # stepped up to the service's trip, and at most until its next CTRL_STATUS (10 ms) after it; the
    # cycles in between (the ramp against the law) count as diverged, not as equal
    assert round(trip_s / 1e-3) <= rr["steps"] <= round(trip_s / 1e-3) + 10
    assert rr["equal"] == round(trip_s / 1e-3) and rr["diverged"] == rr["steps"] - rr["equal"]


def test_rerun_reproduces_the_services_tx_gate(tmp_path, capsys) -> None:
    """The TX gate is the service's too: a tie-up trip (a stricter torque-phase rule in the run's own
    safety file) is found at the service's cycle and the ramp after it is not compared; with the
    shipped rules a rate-limit clamp at the IP start is reproduced (the re-run without the gate
    compared the unclamped command: one false divergence with --law none)."""
    import yaml

    from brdct_hil.bus.interfaces import load_node_config
    from brdct_hil.params import CONFIG_DIR
    from brdct_hil.softhil import run_softhil

    text = (CONFIG_DIR / "safety.yaml").read_text()
    assert "tp_gain: 2.0 " in text and "tp_margin_nm: 10.0" in text
    strict = tmp_path / "safety_tie.yaml"
    strict.write_text(text.replace("tp_gain: 2.0 ", "tp_gain: 0.5 ").replace("tp_margin_nm: 10.0", "tp_margin_nm: 0.0"))
    node = dataclasses.replace(load_node_config(), safety=str(strict))
    out = tmp_path / "tie"
    run_softhil(node, out_dir=out, plot=False)
    stats = json.loads((out / "rx_stats.json").read_text())["safety"]
    trip = stats["transitions"][1]
    assert trip["to"] == "fault" and "TIE_UP" in trip["reason"]
    # the run folder keeps a copy of the rules it ran (run_safety.yaml): editing the file afterwards changes no replay
    kept = out / "run_safety.yaml"
    assert yaml.safe_load((out / "softhil_config.yaml").read_text())["safety"] == str(kept.resolve())
    assert kept.read_bytes() == strict.read_bytes()
    strict.write_text(text)  # the file the run was given now holds the shipped rules, which do not trip
    code, _, _ = replay(capsys, out / "runlog.blf", "--config", out / "softhil_config.yaml", "--out", tmp_path / "o", "--no-plots")
    s = summary(tmp_path / "o")
    rr = s["rerun"]
    assert code == 0 and rr["gate_faults"] == 1 and rr["rx_faults"] == 0
    assert rr["first_rx_fault"]["t_ctrl_s"] == pytest.approx(trip["t_s"], abs=1e-9) and rr["first_rx_fault"]["reason"] == "TX gate: TIE_UP"
    assert_bit_identical(s, rr["compared"])
    assert rr["compared"] == round(trip["t_s"] / 1e-3) and rr["config"]["safety"] == str(kept.resolve())
    assert all((out / f).is_file() for f in ("run_controller.yaml", "run_plant.yaml", "run_bench.dbc"))

    out2 = tmp_path / "none"
    run_softhil(out_dir=out2, plot=False, law="none")
    gate = json.loads((out2 / "rx_stats.json").read_text())["safety"]["gate"]
    code, _, _ = replay(capsys, out2 / "runlog.blf", "--config", out2 / "softhil_config.yaml", "--out", tmp_path / "o2", "--no-plots")
    s2 = summary(tmp_path / "o2")
    assert code == 0 and s2["rerun"]["gate_clamped_cycles"] >= 1
    assert gate["violations"].get("rate_limit", 0) >= 1  # the service's gate clamped too
    assert_bit_identical(s2, s2["rerun"]["steps"])


def test_rerun_with_a_stricter_tx_gate_says_so(tmp_path, capsys) -> None:
    """A gate trip only the re-run sees (a stricter tie-up rule given to the replay than the run had) is
    an RX-verdict mismatch once the service's next CTRL_STATUS still says armed, and the comparison
    stops there (before, the cycles after it were counted as fault ramp and nothing was reported)."""
    from brdct_hil.params import CONFIG_DIR
    from brdct_hil.softhil import run_softhil

    text = (CONFIG_DIR / "safety.yaml").read_text()
    strict = tmp_path / "safety_tie.yaml"
    strict.write_text(text.replace("tp_gain: 2.0 ", "tp_gain: 0.5 ").replace("tp_margin_nm: 10.0", "tp_margin_nm: 0.0"))
    out = tmp_path / "run"
    run_softhil(out_dir=out, plot=False)  # the shipped rules: no trip
    transitions = json.loads((out / "rx_stats.json").read_text())["safety"]["transitions"]
    assert [t["reason"] for t in transitions if t["to"] == "fault"] == ["supervisor stop"]  # the end of the run only
    code, text_out, _ = replay(capsys, out / "runlog.blf", "--config", out / "softhil_config.yaml", "--safety", strict,
                               "--out", tmp_path / "o", "--no-plots")  # fmt: skip
    rr = summary(tmp_path / "o")["rerun"]
    assert code == 0 and rr["gate_faults"] == 1 and rr["rx_faults"] == 0
    assert rr["first_rx_fault"]["reason"] == "TX gate: TIE_UP"
    assert rr["rx_verdict_mismatch"] == 1 and "stayed armed" in rr["stopped"] and "RX verdict mismatch" in text_out
    assert rr["fault_ramp_cycles"] <= 10 and rr["not_rerun_after_error"] > 100


def test_a_gate_trip_in_a_ctrl_status_cycle_is_the_reruns_to_reproduce(tmp_path, capsys) -> None:
    """CTRL_STATUS goes every 10th cycle after the gate, before that cycle's CTRL_CMD: a service gate trip in
    such a cycle was taken from the status as a fault the re-run did not see, before the re-run's own gate
    had judged the cycle (a replay with looser rules gave the same summary). Now the gate decides first."""
    import yaml

    from brdct_hil.bus.interfaces import load_node_config
    from brdct_hil.params import CONFIG_DIR
    from brdct_hil.softhil import run_softhil

    text = (CONFIG_DIR / "safety.yaml").read_text()
    strict = tmp_path / "safety_tie.yaml"
    strict.write_text(text.replace("tp_gain: 2.0 ", "tp_gain: 0.5 ").replace("tp_margin_nm: 10.0", "tp_margin_nm: 0.0"))
    node = dataclasses.replace(load_node_config(), safety=str(strict))
    out = tmp_path / "run"
    run_softhil(node, out_dir=out, plot=False, scenario=CONFIG_DIR / "scenarios" / "tps_25.yaml")
    trip = next(t for t in json.loads((out / "rx_stats.json").read_text())["safety"]["transitions"] if t["to"] == "fault")
    k_trip = round(trip["t_s"] / 1e-3)
    assert "TIE_UP" in trip["reason"] and k_trip % 10 == 0, trip  # a CTRL_STATUS cycle (the case of this test)
    assert (out / "run_safety.yaml").read_bytes() == strict.read_bytes()  # the run's copy of its rules
    assert yaml.safe_load((out / "softhil_config.yaml").read_text())["safety"] == str((out / "run_safety.yaml").resolve())
    replay(capsys, out / "runlog.blf", "--config", out / "softhil_config.yaml", "--out", tmp_path / "same", "--no-plots")
    rr = summary(tmp_path / "same")["rerun"]
    assert rr["gate_faults"] == 1 and rr["service_faults"] == 0 and rr["diverged"] == 0, rr
    assert round(rr["first_rx_fault"]["t_ctrl_s"] / 1e-3) == k_trip and rr["first_rx_fault"]["reason"] == "TX gate: TIE_UP"
    replay(capsys, out / "runlog.blf", "--config", out / "softhil_config.yaml", "--safety", CONFIG_DIR / "safety.yaml",
           "--out", tmp_path / "loose", "--no-plots")  # fmt: skip
    rr = summary(tmp_path / "loose")["rerun"]
    assert rr["gate_faults"] == 0 and rr["service_faults"] == 1, rr  # the shipped rules do not trip: the service's own


def test_realtime_log_is_not_paired_and_says_why(tmp_path, capsys) -> None:
    """A realtime run (two processes, the service on its own clock): CTRL_CMD counters answer no sensor
    set, so nothing is compared (before, coincidentally equal counters were compared: 138 'divergences'
    on a run with a dropped frame), the summary says it is a realtime log, and the service's trip is
    taken from its own CTRL_STATUS."""
    from brdct_hil.softhil import run_softhil

    out = tmp_path / "rt"
    res = run_softhil(out_dir=out, plot=False, inject=["drop:BENCH_SPEED:rate=1.0@1.2s+0.05s"])
    assert res.mode == "realtime"  # the drop breaks lockstep sets: switched (the summary line said "lockstep")
    stats = json.loads((out / "rx_stats.json").read_text())["safety"]
    code, text, _ = replay(capsys, out / "runlog.blf", "--config", out / "softhil_config.yaml", "--out", tmp_path / "o", "--no-plots")
    s = summary(tmp_path / "o")
    rr = s["rerun"]
    arm = next((t["t_s"] for t in stats["transitions"] if t["to"] == "armed"), None)
    trip = next((t for t in stats["transitions"] if t["to"] == "fault" and t["from"] == "armed"), None)
    assert code == 0 and rr["realtime_log"] is True
    assert rr["compared"] == 0 and rr["diverged"] == 0 and rr["steps"] <= rr["sets"]
    assert (rr["steps"] > 0) == (arm is not None), (arm, rr["steps"])  # stepped while armed (internals), only then
    assert any("realtime log" in n for n in s["notes"])
    if arm is not None:  # armed on a held INIT sample (the bench starts on the first armed CTRL_CMD): as the service
        assert json.loads((out / "ctrl_result.json").read_text())["bench_init_cycles"] >= 1
    if arm is not None and trip is not None and trip["t_s"] - arm > 0.05:  # armed long enough for a CTRL_STATUS Armed 1
        assert rr["service_first_trip"] is not None and rr["service_first_trip"]["fault_bits"] & trip["bits"] == trip["bits"]
        assert "the service tripped" in text


def test_the_node_configs_dbc_is_the_replays_default(tmp_path, capsys, short_msgs) -> None:  # type: ignore[no-untyped-def]
    """A review: ``replay DIR/runlog.blf --config DIR/softhil_config.yaml`` decoded with the shipped DBC, not the
    run's copy the config names (a run on an edited DBC: every frame a bad CRC, no re-run). ``--dbc`` still wins."""
    import yaml

    from brdct_hil.bus.codec import default_dbc_path
    from brdct_hil.params import CONFIG_DIR

    log = write(tmp_path / "run.log", short_msgs)
    own = tmp_path / "own.dbc"
    own.write_bytes(default_dbc_path().read_bytes())
    data = yaml.safe_load((CONFIG_DIR / "softhil.yaml").read_text(encoding="utf-8"))
    for k in ("controller", "plant", "safety"):
        data[k] = str(CONFIG_DIR / data[k])
    data["dbc"] = str(own)
    node = tmp_path / "node.yaml"
    node.write_text(yaml.safe_dump(data), encoding="utf-8")
    code, _, err = replay(capsys, log, "--config", node, "--out", tmp_path / "a", "--no-plots", "--no-rerun")
    assert code == 0, err
    assert summary(tmp_path / "a")["dbc"] == str(own)
    code, _, err = replay(capsys, log, "--config", node, "--dbc", default_dbc_path(), "--out", tmp_path / "b", "--no-plots", "--no-rerun")
    assert code == 0 and summary(tmp_path / "b")["dbc"] == str(default_dbc_path()), err
    code, _, err = replay(capsys, log, "--out", tmp_path / "c", "--no-plots", "--no-rerun")  # no config: the shipped DBC
    assert code == 0 and summary(tmp_path / "c")["dbc"] == str(default_dbc_path()), err


def test_a_candump_log_cut_inside_its_last_line_is_truncated(tmp_path, capsys, short_msgs) -> None:  # type: ignore[no-untyped-def]
    """A review: a .log cut mid-line was one 'garbled' line, exit 0, where BLF and ASC logs cut short exit 3."""
    text = write(tmp_path / "full.log", short_msgs).read_bytes()
    cut = tmp_path / "cut.log"
    cut.write_bytes(text[: text.rfind(b"\n", 0, len(text) - 1) + 13])  # the last line's first 12 bytes
    code, _, err = replay(capsys, cut, "--out", tmp_path / "o", "--no-plots", "--no-rerun")
    s = summary(tmp_path / "o")
    assert code == 3 and s["truncated"] and "the log ends inside a line that does not parse" in s["error"], (code, err)
    assert s["frames"] == len(short_msgs) - 1 and "garbled" not in s["problems"]["counts"]
    whole = tmp_path / "no_newline.log"  # a complete last line without its newline is no truncation
    whole.write_bytes(text.rstrip(b"\n"))
    code, _, err = replay(capsys, whole, "--out", tmp_path / "w", "--no-plots", "--no-rerun")
    assert code == 0 and summary(tmp_path / "w")["frames"] == len(short_msgs), err


def test_a_filter_on_an_id_no_dbc_frame_has_says_so(tmp_path, capsys, short_msgs) -> None:  # type: ignore[no-untyped-def]
    log = write(tmp_path / "run.log", short_msgs)
    code, _, err = replay(capsys, log, "--filter", "0x999", "--out", tmp_path / "o", "--no-plots", "--no-rerun")
    assert code == 0 and "--filter 0x999: no DBC frame has ID 0x999" in err, err


def test_an_asc_line_with_more_data_bytes_than_its_dlc_is_garbled(tmp_path, capsys, short_msgs) -> None:  # type: ignore[no-untyped-def]
    """A review: ``... d 8 <9 bytes>`` was decoded with the ninth byte dropped and nothing counted."""
    lines = write(tmp_path / "ok.asc", short_msgs[:300]).read_text().splitlines()
    i = next(k for k, line in enumerate(lines) if " d 8 " in line)
    lines[i] = lines[i].replace(" d 8 ", " d 8 AA ", 1)  # nine data bytes
    bad = tmp_path / "bad.asc"
    bad.write_text("\n".join(lines) + "\n")
    code, _, err = replay(capsys, bad, "--out", tmp_path / "o", "--no-plots", "--no-rerun")
    s = summary(tmp_path / "o")
    assert code == 0 and s["problems"]["counts"] == {"garbled": 1}, s["problems"]
    assert s["problems"]["first"][0]["line"] == i + 1 and "ASC line has 9 data bytes, its DLC says 8" in err
    assert s["decoded"] == 299

"""Run log: python-can writers (BLF/ASC/candump .log) read back with python-can, decoded CSV,
bad frames kept raw, closed on exceptions and on SIGTERM."""

from __future__ import annotations

import csv
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest
import yaml

from brdct_hil.bus.codec import BusCodec
from brdct_hil.bus.e2e import counter_of
from brdct_hil.bus.runlog import RunLog, count_frames, read_frames
from brdct_hil.errors import UserError
from brdct_hil.params import CONFIG_DIR

REPO = Path(__file__).resolve().parents[1]


def _frames(codec: BusCodec) -> tuple[list[can.Message], list[can.Message]]:
    """(received, sent): good sensor frames plus an unknown ID, a wrong DLC and a bad CRC."""
    t = 1_700_000_000.0
    rx, tx = [], []
    for k in range(20):
        data = codec.encode("BENCH_SPEED", {"PsSpeed": 100.0 + k, "Clutch2Speed": 50.0, "WheelSpeed": 12.5}, counter_of(k))
        rx.append(can.Message(timestamp=t + k * 1e-3, arbitration_id=0x110, data=data, is_extended_id=False))
        cmd = codec.encode("CTRL_CMD", {"PmsmTorqueCmd": 17.0, "Act1ForceCmd": 250.0, "Act2ForceCmd": 0.0, "CtrlMode": 2}, counter_of(k))
        tx.append(can.Message(timestamp=t + k * 1e-3 + 2e-4, arbitration_id=0x100, data=cmd, is_extended_id=False))
    good = bytearray(rx[0].data)
    good[7] ^= 0xFF
    rx += [
        can.Message(timestamp=t + 0.05, arbitration_id=0x7AB, data=b"\x01\x02", is_extended_id=False),  # unknown ID
        can.Message(timestamp=t + 0.051, arbitration_id=0x110, data=b"\x00" * 5, is_extended_id=False),  # wrong DLC
        can.Message(timestamp=t + 0.052, arbitration_id=0x110, data=bytes(good), is_extended_id=False),  # bad CRC
    ]
    return rx, tx


@pytest.mark.parametrize("fmt", ["blf", "log"])
def test_issue9_decoded_csv_keys_frames_by_id_and_id_format(tmp_path: Path, codec: BusCodec, fmt: str) -> None:
    """A 29-bit frame with a DBC frame's ID number and a valid payload is not that frame; IDs print by format."""
    t = 1_700_000_000.0
    stop = codec.encode("SUPERVISOR_REQ", {"ShiftRequest": 0, "ModeRequest": 0, "ResetRequest": 0}, 0)
    speed = codec.encode("BENCH_SPEED", {"PsSpeed": 100.0, "Clutch2Speed": 50.0, "WheelSpeed": 12.5}, 0)
    frames = [
        can.Message(timestamp=t, arbitration_id=0x080, data=stop, is_extended_id=True),
        can.Message(timestamp=t + 1e-3, arbitration_id=0x080, data=stop, is_extended_id=False),
        can.Message(timestamp=t + 2e-3, arbitration_id=0x110, data=speed, is_extended_id=True),
        can.Message(timestamp=t + 3e-3, arbitration_id=0x110, data=speed, is_extended_id=False, is_fd=True),
        can.Message(timestamp=t + 4e-3, arbitration_id=0x110, is_extended_id=False, is_remote_frame=True, dlc=8),
    ]
    with RunLog(tmp_path, codec, fmt=fmt) as log:
        for m in frames:
            log.rx(m)
    rows = list(csv.DictReader(open(log.csv_path, encoding="utf-8")))
    got = [(r["id"], r["frame"], r["status"], r["ModeRequest"], r["PsSpeed"]) for r in rows]
    assert got == [
        ("0x00000080", "", "unknown_id", "", ""),
        ("0x080", "SUPERVISOR_REQ", "ok", "0", ""),
        ("0x00000110", "", "unknown_id", "", ""),
        ("0x110", "", "fd_mismatch", "", ""),
        ("0x110", "", "remote_frame", "", ""),
    ]
    assert log.counts["rx"] == {"ok": 1, "unknown_id": 2, "bad_dlc": 0, "bad_crc": 0, "fd_mismatch": 1, "remote_frame": 1}
    back = read_frames(log.path)  # the raw log keeps what the frames were
    assert [(m.arbitration_id, m.is_extended_id, m.is_fd, m.is_remote_frame) for m in back] == [
        (m.arbitration_id, m.is_extended_id, m.is_fd, m.is_remote_frame) for m in frames]


@pytest.mark.parametrize("fmt", ["blf", "asc", "log"])
def test_formats_read_back_with_python_can(tmp_path: Path, codec: BusCodec, fmt: str) -> None:
    rx, tx = _frames(codec)
    with RunLog(tmp_path, codec, fmt=fmt, channel="vcan0") as log:
        for a, b in zip(rx, tx):
            log.rx(a)
            log.tx(b)
        for m in rx[len(tx):]:
            log.rx(m)
    assert log.closed
    assert log.counts["rx"] == {"ok": 20, "unknown_id": 1, "bad_dlc": 1, "bad_crc": 1}
    assert log.counts["tx"]["ok"] == 20
    back = read_frames(log.path)
    assert len(back) == len(rx) + len(tx) == log.frames
    assert count_frames(log.path) == {"rx": len(rx), "tx": len(tx), "total": len(rx) + len(tx)}
    ordered = [m for pair in zip(rx, tx) for m in pair] + rx[len(tx):]
    for orig, got in zip(ordered, back):
        assert got.arbitration_id == orig.arbitration_id and bytes(got.data) == bytes(orig.data)
        assert got.is_rx == (orig in rx)
        if fmt != "asc":  # ASC stores times relative to its header; BLF and candump keep absolute stamps
            assert got.timestamp == pytest.approx(orig.timestamp, abs=2e-6)
    # decoded CSV: one row per frame, bad frames with their status and raw bytes
    rows = list(csv.DictReader(open(log.csv_path, encoding="utf-8")))
    assert len(rows) == len(back)
    assert rows[0]["frame"] == "BENCH_SPEED" and float(rows[0]["PsSpeed"]) == pytest.approx(100.0)
    assert rows[0]["direction"] == "rx" and rows[1]["direction"] == "tx" and rows[1]["frame"] == "CTRL_CMD"
    assert float(rows[1]["PmsmTorqueCmd"]) == pytest.approx(17.0) and rows[1]["counter"] == "0"
    assert [r["status"] for r in rows[-3:]] == ["unknown_id", "bad_dlc", "bad_crc"]
    assert rows[-3]["data"] == "0102" and rows[-1]["PsSpeed"] == ""


def test_closed_on_exception(tmp_path: Path, codec: BusCodec) -> None:
    rx, _ = _frames(codec)
    with pytest.raises(RuntimeError):
        with RunLog(tmp_path, codec, fmt="blf") as log:
            for m in rx:
                log.rx(m)
            raise RuntimeError("fault in the loop")
    assert log.closed and len(read_frames(log.path)) == len(rx)
    log.close()  # idempotent
    log.rx(rx[0])  # ignored after close, no error


def test_bad_format_and_unreadable_log(tmp_path: Path, codec: BusCodec) -> None:
    with pytest.raises(UserError, match="run log format 'pcap'"):
        RunLog(tmp_path, codec, fmt="pcap")
    with pytest.raises(UserError, match="log file not found"):
        read_frames(tmp_path / "none.blf")


@pytest.mark.parametrize("fmt", ["blf", "log"])
def test_service_log_closed_on_sigterm(tmp_path: Path, fmt: str) -> None:
    """`brdct-hil run` (lockstep, no bench yet: it sends its 10 ms heartbeat) stops cleanly on
    SIGTERM: exit 143 (128 + SIGTERM), the run log readable with every frame it sent, rx_stats.json written."""
    data = yaml.safe_load((CONFIG_DIR / "softhil.yaml").read_text())
    data["controller"] = str(CONFIG_DIR / "controller.yaml")
    data["plant"] = str(CONFIG_DIR / "plant.yaml")
    data["safety"] = str(CONFIG_DIR / "safety.yaml")
    data["bus"]["channel"] = f"sigterm-{time.time_ns()}"
    data["runlog"]["format"] = fmt
    cfg = tmp_path / "node.yaml"
    cfg.write_text(yaml.safe_dump(data), encoding="utf-8")
    out = tmp_path / "out"
    p = subprocess.Popen([sys.executable, "-m", "brdct_hil", "run", "--config", str(cfg), "--out", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    deadline = time.monotonic() + 30
    log_path = out / f"runlog.{fmt}"
    while not log_path.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)
    p.send_signal(signal.SIGTERM)
    stdout, stderr = p.communicate(timeout=30)
    assert p.returncode == 143, stderr
    assert "stopped by SIGTERM" in stdout and "Traceback" not in stderr
    stats = json.loads((out / "rx_stats.json").read_text())
    counted = count_frames(log_path)
    assert counted["tx"] == stats["frames_sent"] >= 20 and counted["rx"] == stats["frames_received"] == 0
    rows = list(csv.DictReader(open(out / "runlog_decoded.csv", encoding="utf-8")))
    assert len(rows) == counted["total"] and {r["frame"] for r in rows} <= {"CTRL_STATUS", "CTRL_CMD"}


_KILLED_WRITER = """
import sys, time
from brdct_hil.bus.codec import BusCodec
from brdct_hil.bus.runlog import RunLog
from brdct_hil.replay.synth import synthetic_messages
codec = BusCodec.default()
log = RunLog(sys.argv[1], codec)
t0 = time.monotonic()
for n, msg in enumerate(synthetic_messages(codec, 10**6, t0=time.time()), 1):
    msg.timestamp = time.time()
    (log.rx if msg.is_rx else log.tx)(msg)
    if n % 20 == 0:
        print(n, flush=True)
    time.sleep(max(0.0, t0 + n / 2000.0 - time.monotonic()))  # realtime, 2000 frames/s
"""


def test_issue9_8_sigkill_loses_at_most_the_flush_window(tmp_path: Path, capsys) -> None:
    """A process writing the run log at 2000 frames/s is SIGKILLed 1.5 s in: the BLF and the
    decoded CSV hold every frame but those of the last 0.1 s (200 frames; 400 allowed for
    scheduling), and replay says the log is truncated (exit 3, ``truncated`` true)."""
    from brdct_hil import cli

    out = tmp_path / "run"
    p = subprocess.Popen([sys.executable, "-c", _KILLED_WRITER, str(out)], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, cwd=REPO)
    logged = 0
    deadline = time.monotonic() + 60
    try:
        assert p.stdout is not None
        while logged < 3000 and time.monotonic() < deadline:
            line = p.stdout.readline()
            if not line:
                break
            logged = int(line)
        p.send_signal(signal.SIGKILL)
    finally:
        p.kill()
        p.wait(timeout=30)
    assert p.returncode == -signal.SIGKILL and logged >= 3000, p.stderr.read() if p.stderr else ""
    code = cli.main(["replay", str(out / "runlog.blf"), "--out", str(tmp_path / "o"), "--no-rerun", "--no-plots"])
    capsys.readouterr()
    s = json.loads((tmp_path / "o" / "replay_summary.json").read_text())
    assert logged - 400 <= s["frames"] == s["decoded"] <= logged + 200
    rows = list(csv.DictReader(open(out / "runlog_decoded.csv", encoding="utf-8")))
    assert logged - 400 <= len(rows) <= logged + 200
    assert code == 3 and s["truncated"] is True and "never completed" in s["error"]


@pytest.mark.parametrize("fmt", ["blf", "asc", "log"])
def test_decode_at_close_writes_the_same_decoded_csv(tmp_path: Path, codec: BusCodec, fmt: str) -> None:
    """Realtime nodes decode the raw log when it closes (the loop's writer packs raw frames only):
    every row, direction, status, counter and signal equal to the inline CSV (times to 1 us)."""
    rx, tx = _frames(codec)
    logs = {}
    for mode, deferred in (("inline", False), ("deferred", True)):
        with RunLog(tmp_path / mode, codec, fmt=fmt, decode_at_close=deferred) as log:
            if deferred:
                assert not log.csv_path.exists()  # nothing decoded while the run goes on
            for a, b in zip(rx, tx):
                log.rx(can.Message(timestamp=a.timestamp, arbitration_id=a.arbitration_id, data=a.data, is_extended_id=False))
                log.tx(can.Message(timestamp=b.timestamp, arbitration_id=b.arbitration_id, data=b.data, is_extended_id=False))
            for a in rx[len(tx):]:
                log.rx(can.Message(timestamp=a.timestamp, arbitration_id=a.arbitration_id, data=a.data, is_extended_id=False))
        logs[mode] = list(csv.DictReader(open(log.csv_path, encoding="utf-8")))
        assert log.counts["rx"]["bad_crc"] == 1 and log.counts["tx"]["ok"] == 20
    a, b = logs["inline"], logs["deferred"]
    assert len(a) == len(b) == 43
    for ra, rb in zip(a, b):
        assert float(ra.pop("time_s")) == pytest.approx(float(rb.pop("time_s")), abs=1e-6)
        assert ra == rb

"""RxMonitor: freshness, E2E counter, leaky window and statistics; time is passed in."""

from __future__ import annotations

import json

import pytest

from brdct_hil.bus import contract
from brdct_hil.bus.codec import BusCodec, DecodedFrame
from brdct_hil.bus.e2e import counter_of
from brdct_hil.bus.freshness import RxMonitor
from brdct_hil.errors import DbcError

MS = 1e-3
SPEED = {"PsSpeed": 100.0, "Clutch2Speed": 40.0, "WheelSpeed": 10.0}


def speed(codec: BusCodec, counter: int, ps: float = 100.0) -> DecodedFrame:
    return codec.decode(0x110, codec.encode("BENCH_SPEED", {**SPEED, "PsSpeed": ps}, counter_of(counter)))


def test_valid_fresh_then_timeout_and_recovery(codec: BusCodec) -> None:
    rx = RxMonitor(codec, ["BENCH_SPEED"], timeout_factor=3.0)
    assert not rx.valid("BENCH_SPEED", 0.0)
    assert rx.values("BENCH_SPEED") == {}
    assert rx.update(speed(codec, 0), 0.0)
    assert rx.valid("BENCH_SPEED", 3 * MS)  # age == 3 cycles: still fresh
    assert rx.values("BENCH_SPEED")["PsSpeed"] == 100.0
    assert not rx.valid("BENCH_SPEED", 3.1 * MS)
    assert rx.reason("BENCH_SPEED", 3.1 * MS).startswith("timeout (age 3.1 ms > 3.0 ms)")
    assert not rx.valid("BENCH_SPEED", 50 * MS)
    assert rx.stats().messages["BENCH_SPEED"].timeouts == 1  # one transition, counted once
    # after a gap any counter restarts the sequence (INITIAL), no bad-counter penalty
    assert rx.update(speed(codec, 9, ps=7.0), 60 * MS)
    assert rx.valid("BENCH_SPEED", 60 * MS) and rx.values("BENCH_SPEED")["PsSpeed"] == 7.0
    s = rx.stats().messages["BENCH_SPEED"]
    assert (s.received, s.ok, s.bad_counter, s.timeouts) == (2, 2, 0, 1)


def test_never_received_counts_one_timeout(codec: BusCodec) -> None:
    rx = RxMonitor(codec, ["BENCH_SPEED", "BENCH_STATUS"], t0_s=0.0)
    assert rx.invalid(0.0) == {"BENCH_SPEED": "never received", "BENCH_STATUS": "never received"}
    rx.all_valid(5 * MS)
    rx.all_valid(40 * MS)
    stats = rx.stats().messages
    assert stats["BENCH_SPEED"].timeouts == 1 and stats["BENCH_STATUS"].timeouts == 1


def test_timeout_uses_each_cycle_time(codec: BusCodec) -> None:
    rx = RxMonitor(codec, ["BENCH_SPEED", "BENCH_STATUS"], timeout_factor=2.5)
    status = codec.encode(
        "BENCH_STATUS",
        {"Clutch1Speed": 31.4, "BenchState": 0, "CtrlHeartbeatLost": 0, "Clutch1Temp": 300.0, "Clutch2Temp": 310.0},
        0,
    )
    rx.update(codec.decode(0x180, status), 0.0)
    rx.update(speed(codec, 0), 0.0)
    assert rx.all_valid(2.5 * MS)
    assert rx.invalid(3 * MS) == {"BENCH_SPEED": "timeout (age 3.0 ms > 2.5 ms)"}
    assert rx.valid("BENCH_STATUS", 25 * MS) and not rx.valid("BENCH_STATUS", 26 * MS)


def test_bad_crc_and_dlc_never_update_values(codec: BusCodec) -> None:
    rx = RxMonitor(codec, ["BENCH_SPEED"], bad_counter_limit=3)
    rx.update(speed(codec, 0, ps=1.0), 0.0)
    raw = bytearray(codec.encode("BENCH_SPEED", {**SPEED, "PsSpeed": 2.0}, 1))
    raw[0] ^= 0x01
    assert not rx.update(codec.decode(0x110, bytes(raw)), 1 * MS)
    assert not rx.update(codec.decode(0x110, bytes(raw[:5])), 1.5 * MS)
    assert rx.values("BENCH_SPEED")["PsSpeed"] == 1.0
    assert rx.valid("BENCH_SPEED", 2 * MS)  # window level 2 < 3
    s = rx.stats().messages["BENCH_SPEED"]
    assert (s.received, s.ok, s.bad_crc, s.bad_dlc) == (3, 1, 1, 1)
    assert rx.update(speed(codec, 1, ps=3.0), 2 * MS)  # sequence continues from counter 0
    assert rx.values("BENCH_SPEED")["PsSpeed"] == 3.0


def test_repeated_and_jumping_counters(codec: BusCodec) -> None:
    rx = RxMonitor(codec, ["BENCH_SPEED"], max_delta_counter=2)
    assert rx.update(speed(codec, 5, ps=5.0), 0.0)
    assert not rx.update(speed(codec, 5, ps=6.0), 1 * MS)  # REPEATED: rejected
    assert rx.values("BENCH_SPEED")["PsSpeed"] == 5.0
    assert rx.update(speed(codec, 7, ps=7.0), 2 * MS)  # one frame lost: accepted
    assert not rx.update(speed(codec, 12, ps=12.0), 3 * MS)  # WRONG_SEQUENCE: rejected, resync
    assert rx.update(speed(codec, 13, ps=13.0), 4 * MS)
    assert rx.counter("BENCH_SPEED") == 13
    s = rx.stats().messages["BENCH_SPEED"]
    assert (s.ok, s.bad_counter, s.lost) == (3, 2, 1)


def test_counter_wrap_is_ok(codec: BusCodec) -> None:
    rx = RxMonitor(codec, ["BENCH_SPEED"], max_delta_counter=1)
    for k in range(40):
        assert rx.update(speed(codec, k), k * MS)
    assert rx.stats().messages["BENCH_SPEED"].bad_counter == 0


def test_leaky_window_invalidates_and_recovers(codec: BusCodec) -> None:
    rx = RxMonitor(codec, ["BENCH_SPEED"], bad_counter_limit=3)
    t = 0.0
    rx.update(speed(codec, 0), t)
    for _ in range(3):  # the same frame three times: stuck sender
        t += MS
        rx.update(speed(codec, 0), t)
    assert rx.reason("BENCH_SPEED", t) == "bad-frame window (level 3/3)"
    # good frames update values but the message stays invalid until the window is empty
    for k, expect_valid in ((1, False), (2, False), (3, True)):
        t += MS
        assert rx.update(speed(codec, k, ps=float(k)), t)
        assert rx.valid("BENCH_SPEED", t) is expect_valid
    assert rx.values("BENCH_SPEED")["PsSpeed"] == 3.0


def test_unknown_and_unmonitored_ids(codec: BusCodec) -> None:
    rx = RxMonitor(codec, ["BENCH_SPEED"])
    assert not rx.update(codec.decode(0x7FF, b"\x00"), 0.0)
    assert not rx.update(codec.decode(0x7FF, b"\x00"), 0.0)
    assert not rx.update(codec.decode(0x123, b""), 0.0)
    cmd = codec.encode("CTRL_CMD", {"PmsmTorqueCmd": 0, "Act1ForceCmd": 0, "Act2ForceCmd": 0, "CtrlMode": 0}, 0)
    assert not rx.update(codec.decode(0x100, cmd), 0.0)  # known, not watched: ignored
    stats = rx.stats()
    assert dict(stats.unknown_ids) == {0x7FF: 2, 0x123: 1}
    doc = json.loads(json.dumps(stats.as_dict()))
    assert doc["unknown_ids"] == {"0x123": 1, "0x7FF": 2}
    assert doc["messages"]["BENCH_SPEED"]["received"] == 0


def test_lockstep_sensor_set_matching(codec: BusCodec) -> None:
    rx = RxMonitor(codec, contract.SENSOR_SET)
    k = 21
    act = {"Act1Angle": 0.01, "Act2Angle": 0.02, "Act1Force": 100.0, "Act2Force": -3.5}
    rx.update(speed(codec, k), 0.0)
    rx.update(codec.decode(0x111, codec.encode("BENCH_ACTUATOR", act, counter_of(k))), 0.0)
    assert rx.common_counter(contract.SENSOR_SET) is None  # torque of cycle k still missing
    rx.update(codec.decode(0x112, codec.encode("BENCH_TORQUE", {"PsTorque": 17.0, "DriveTorque": 0.0}, counter_of(k))), 0.0)
    assert rx.common_counter(contract.SENSOR_SET) == counter_of(k)


def test_constructor_errors(codec: BusCodec) -> None:
    with pytest.raises(DbcError, match="NOPE"):
        RxMonitor(codec, ["NOPE"])
    with pytest.raises(ValueError):
        RxMonitor(codec, ["BENCH_SPEED"], timeout_factor=0)
    rx = RxMonitor(codec, ["BENCH_SPEED"])
    with pytest.raises(KeyError, match="not monitored"):
        rx.valid("CTRL_CMD", 0.0)

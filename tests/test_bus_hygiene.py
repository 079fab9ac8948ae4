"""Receive-side hygiene: kernel filters to the node's own frames (SocketCAN), a large receive buffer
and the kernel's drop count (queue overflow) reported; a flood of foreign IDs that fits beside the
node's own frames does not abort a shift; in lockstep a lost frame is reported with its cause."""

from __future__ import annotations

import hashlib
import re
import socket
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import can
import pytest

from brdct_hil.bus import interfaces
from brdct_hil.bus.codec import BusCodec
from brdct_hil.bus.contract import FaultBit
from brdct_hil.bus.interfaces import load_node_config, open_bus
from brdct_hil.bus.rxqueue import RxQueue, bus_socket, kernel_filters
from brdct_hil.service import ControllerService
from brdct_hil.softhil import run_softhil
from tests.test_service import SAFETY, Bench


def test_issue13_kernel_filters_pass_exactly_the_frames_read(monkeypatch, tmp_path: Path, ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    assert kernel_filters([(0x110, False), (0x80, True), (0x110, False)]) == [
        {"can_id": 0x80, "can_mask": 0x1FFFFFFF, "extended": True}, {"can_id": 0x110, "can_mask": 0x7FF, "extended": False}]
    seen: dict = {}
    monkeypatch.setattr(interfaces, "make_bus", lambda iface, channel, **kw: seen.update(kw) or object())
    node = load_node_config()
    setup = ControllerService.setup(node, ctrl_cfg=ctrl_cfg)  # what the service reads, known before its bus opens
    open_bus(replace(node.bus, interface="socketcan", channel="can0"), setup.reads())
    codec = BusCodec.default()
    want = {codec.frame_id(n) for n in ("BENCH_SPEED", "BENCH_ACTUATOR", "BENCH_TORQUE", "BENCH_STATUS", "SUPERVISOR_REQ")}
    assert {f["can_id"] for f in seen["can_filters"]} == want and not any(f["extended"] for f in seen["can_filters"])
    seen.clear()
    open_bus(replace(node.bus, interface="socketcan", channel="can0", kernel_filters=False), setup.reads())
    assert "can_filters" not in seen


def test_issue13_receive_buffer_set_and_overflow_counted() -> None:
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        rx.bind(("127.0.0.1", 0))
        big = RxQueue(rx, 4 * 1024 * 1024)
        assert big.buffer_bytes is not None and big.buffer_bytes >= 4 * 1024 * 1024  # granted (Linux doubles it)
        small = RxQueue(rx, 4096)
        assert small.stats()["detect"] and small.poll() == 0
        for _ in range(2000):  # never read: the queue overflows
            tx.sendto(b"x" * 64, rx.getsockname())
        time.sleep(0.05)
        dropped = small.poll()
        assert dropped > 0 and small.drops == dropped and small.poll() == 0
    finally:
        rx.close()
        tx.close()
    assert RxQueue(None).poll() == 0 and bus_socket(object()) is None


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


@pytest.mark.slow
def test_issue13_flood_of_foreign_ids_that_fits_does_not_abort_the_shift(tmp_path: Path) -> None:
    """A third node floods two foreign IDs every cycle (2 kHz: 270 kbit/s beside our 556 kbit/s, fits a
    1 Mbit/s bus): counted and reported, never a fault; the shift is the clean run bit for bit."""
    clean = run_softhil(out_dir=tmp_path / "clean", plot=False)

    def flood(bus: can.BusABC, k: int) -> None:
        for fid in (0x333, 0x7E0):
            bus.send(can.Message(arbitration_id=fid, data=bytes(8), is_extended_id=False))

    res = run_softhil(out_dir=tmp_path / "flood", plot=False, injector=flood)
    stats = res.controller["rx_stats"]
    assert sum(stats["unknown_ids"].values()) >= 2 * 2600 and set(stats["unknown_ids"]) == {"0x333", "0x7E0"}
    assert res.controller["fault_bits"] & ~FaultBit.SUPERVISOR_STOP == 0 and res.controller["failure"] is None
    assert _sha(res.files["trace"]) == _sha(clean.files["trace"])


def _node_pair(name: str, **timeouts: float):  # type: ignore[no-untyped-def]
    """A lockstep node config on a fresh virtual channel with ``timeouts``; (node, the service's bus, a peer bus)."""
    node = load_node_config()
    node = replace(node, bus=replace(node.bus, channel=f"{name}-{uuid.uuid4()}"), timeouts=replace(node.timeouts, **timeouts))
    return node, open_bus(node.bus), open_bus(node.bus)


def _five_sets_and_speed_5(bench: Bench) -> None:
    """Five complete lockstep sets, a BENCH_STATUS, then set 5's BENCH_SPEED alone."""
    for k in range(5):
        bench.cycle(k)
    bench.status()
    w = bench.w
    bench.send("BENCH_SPEED", {"PsSpeed": w, "Clutch2Speed": w * 8.34 / 15.4, "WheelSpeed": w / 15.4}, 5)


def _run_under_flood(svc: ControllerService, peer: can.BusABC, frame: Callable[[], can.Message], flood_s: float):  # type: ignore[no-untyped-def]
    """``svc.run()`` while a thread sends ``frame()`` every 1 ms for at most ``flood_s`` (stopped when run ends);
    ``(the result, or the ServiceError it raised; seconds run() took)``."""
    from brdct_hil.service import ServiceError

    stop = threading.Event()

    def flood() -> None:
        end = time.monotonic() + flood_s
        while time.monotonic() < end and not stop.is_set():
            peer.send(frame())
            time.sleep(0.001)

    flooder = threading.Thread(target=flood, daemon=True)
    flooder.start()
    t = time.monotonic()
    try:
        res: Any = svc.run()
    except ServiceError as exc:
        res = exc
    finally:
        waited = time.monotonic() - t
        stop.set()
        flooder.join()
    return res, waited


def _set_5_incomplete(tmp_path: Path, ctrl_cfg, torque_frame: can.Message | None = None, flood_s: float = 0.0):  # type: ignore[no-untyped-def]
    """Lockstep, 5 complete sensor sets, then BENCH_SPEED and BENCH_ACTUATOR of cycle 5 and instead of its
    BENCH_TORQUE ``torque_frame`` (None: nothing); with ``flood_s`` a foreign frame every 1 ms for that long
    while the service waits; ``(result, seconds run() waited)``."""
    codec = BusCodec.default()
    node, bus, peer = _node_pair("lost", lockstep_reply_s=0.2, idle_s=5.0)
    bench = Bench(codec, peer)
    try:
        with ControllerService(node, bus, tmp_path, ctrl_cfg=ctrl_cfg, codec=codec, safety=SAFETY) as svc:
            _five_sets_and_speed_5(bench)
            bench.send("BENCH_ACTUATOR", {"Act1Angle": 0.05, "Act2Angle": 0.0, "Act1Force": 250.0, "Act2Force": 0.0}, 5)
            if torque_frame is not None:
                peer.send(torque_frame)
            res, waited = _run_under_flood(svc, peer, lambda: can.Message(arbitration_id=0x333, data=bytes(8), is_extended_id=False), flood_s)
            assert not isinstance(res, Exception), res
            return res, waited
    finally:
        bus.shutdown()
        peer.shutdown()


def test_issue13_lockstep_lost_frame_is_reported_with_its_cause(tmp_path: Path, ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    res, waited = _set_5_incomplete(tmp_path, ctrl_cfg)  # BENCH_TORQUE of cycle 5 never comes
    assert res.cycles == 5 and waited < 2.0  # detected after lockstep_reply_s, long before idle_s
    assert "sensor set of cycle 5 incomplete" in res.end_reason and "BENCH_TORQUE lost" in res.end_reason
    assert "cause: never received" in res.end_reason
    assert res.fault_bits & FaultBit.RX_TIMEOUT
    assert res.rx_stats["rx_queue"]["lost_frame"] == res.end_reason


def test_lockstep_lost_frame_is_found_under_a_flood_of_foreign_frames(tmp_path: Path, ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    """Foreign frames every 1 ms keep the receive call from ever timing out: the lost-frame check ran only after
    an empty wait, and the controller waited as long as the flood lasted (a cangen flood on vcan: 15 min). Now it
    runs every 50 ms whatever arrives: found after lockstep_reply_s, while the 4 s flood still goes on."""
    res, waited = _set_5_incomplete(tmp_path, ctrl_cfg, flood_s=4.0)
    assert res.cycles == 5 and waited < 2.0, waited
    assert "sensor set of cycle 5 incomplete" in res.end_reason and "BENCH_TORQUE lost" in res.end_reason
    assert sum(res.rx_stats["unknown_ids"].values()) > 50  # the flood did arrive while it waited


def test_a_flood_on_the_bench_ids_is_no_sign_of_life(tmp_path: Path, ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    """The bench stops after 5 complete sets; frames with its IDs and random payloads go on (an ID
    collision): they fail E2E, so the bench counts as silent and the service ends after idle_s instead of
    waiting for the flood to end. (The completed last set is not a pending one: it was reported as
    "sensor set incomplete: lost" with no frame named.)"""
    import random

    codec = BusCodec.default()
    node, bus, peer = _node_pair("silent", lockstep_reply_s=0.2, idle_s=0.5)
    bench, rng = Bench(codec, peer), random.Random(5)
    ids = [codec.frame_id(n) for n in ("BENCH_SPEED", "BENCH_TORQUE", "BENCH_ACTUATOR", "BENCH_STATUS")]
    try:
        with ControllerService(node, bus, tmp_path, ctrl_cfg=ctrl_cfg, codec=codec, safety=SAFETY) as svc:
            for k in range(5):
                bench.cycle(k)
            bench.status()
            res, waited = _run_under_flood(
                svc, peer, lambda: can.Message(arbitration_id=rng.choice(ids), data=rng.randbytes(8), is_extended_id=False), 5.0)
            reason = str(res) if isinstance(res, Exception) else res.end_reason
    finally:
        bus.shutdown()
        peer.shutdown()
    assert waited < 3.0, (waited, reason)  # idle_s after the last valid frame, while the 5 s flood still went on
    # silent (no valid frame), or a colliding frame that passed CRC8 by chance started a set the flood
    # could not complete: a lost set whose cause names the E2E refusals -- never a set without a name
    assert "went silent" in reason or "refused by the E2E checks" in reason, reason


def test_lockstep_set_lost_to_an_e2e_failure_names_it(tmp_path: Path, ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    """The frame of the incomplete set came but failed E2E (here a bad CRC; on vcan an ID collision: a
    foreign frame took its counter and the genuine one failed the counter check): the cause says so."""
    codec = BusCodec.default()
    data = bytearray(codec.encode("BENCH_TORQUE", {"PsTorque": 17.0, "DriveTorque": 150.0}, 5))
    data[-1] ^= 0xFF
    res, _ = _set_5_incomplete(tmp_path, ctrl_cfg, can.Message(arbitration_id=codec.frame_id("BENCH_TORQUE"), data=bytes(data), is_extended_id=False))
    assert res.cycles == 5 and "BENCH_TORQUE lost" in res.end_reason
    assert "cause: received but refused by the E2E checks (so far: BENCH_TORQUE 1 bad CRC, 0 bad counter, 0 bad DLC)" in res.end_reason
    assert res.fault_bits & FaultBit.RX_TIMEOUT


def test_a_set_behind_a_backlog_is_not_called_lost(tmp_path: Path, ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    """The controller is held up (0.3 s > lockstep_reply_s) on a foreign frame that came between set 5's
    first frame and the other two, which are queued behind it: the check judges on when frames arrived,
    not when they were read, so set 5 completes (it was reported "BENCH_ACTUATOR, BENCH_TORQUE lost;
    cause: never received" while both sat in the queue); then the bench's silence ends the run."""
    from brdct_hil.service import ServiceError

    codec = BusCodec.default()
    node, bus, peer = _node_pair("backlog", lockstep_reply_s=0.2, idle_s=1.0)
    bench = Bench(codec, peer)
    try:
        with ControllerService(node, bus, tmp_path, ctrl_cfg=ctrl_cfg, codec=codec, safety=SAFETY) as svc:
            orig = svc.receive

            def held_up(msg: can.Message, t_s: float) -> None:
                if msg.arbitration_id == 0x333:
                    time.sleep(0.3)  # descheduled, or busy, while the rest of set 5 is queued
                orig(msg, t_s)

            svc.receive = held_up  # type: ignore[method-assign]
            _five_sets_and_speed_5(bench)
            peer.send(can.Message(arbitration_id=0x333, data=bytes(8), is_extended_id=False))
            bench.send("BENCH_ACTUATOR", {"Act1Angle": 0.05, "Act2Angle": 0.0, "Act1Force": 250.0, "Act2Force": 0.0}, 5)
            bench.send("BENCH_TORQUE", {"PsTorque": 17.0, "DriveTorque": 250.0}, 5)
            with pytest.raises(ServiceError, match="went silent") as err:
                svc.run()
            assert svc.k == 5 and svc.lost_frame is None, (svc.k, svc.lost_frame, err.value)
    finally:
        bus.shutdown()
        peer.shutdown()


def test_a_bench_sending_only_invalid_frames_is_not_waited_for(tmp_path: Path, ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    """Only bad-CRC BENCH_STATUS frames (a wrong CRC or data ID on the bench): they are no sign of life at
    start either -- the service ends after start_s naming the E2E refusals, not after the flood."""
    from brdct_hil.service import ServiceError

    codec = BusCodec.default()
    node, bus, peer = _node_pair("nostart", start_s=0.5, lockstep_reply_s=0.2, idle_s=0.5)
    fid = codec.frame_id("BENCH_STATUS")
    try:
        with ControllerService(node, bus, tmp_path, ctrl_cfg=ctrl_cfg, codec=codec, safety=SAFETY) as svc:
            res, waited = _run_under_flood(  # CRC8 of zeros is not 0: every frame fails E2E
                svc, peer, lambda: can.Message(arbitration_id=fid, data=bytes(8), is_extended_id=False), 4.0)
    finally:
        bus.shutdown()
        peer.shutdown()
    assert isinstance(res, ServiceError), res
    assert re.search(r"no valid frames from the bench within 0.5 s .*refused by the E2E", str(res)), res
    assert waited < 2.0, waited


def test_a_continuous_overflow_is_said_once_a_second(tmp_path: Path, ctrl_cfg, caplog) -> None:  # type: ignore[no-untyped-def]
    """The peer check runs every 50 ms under a flood: a receive queue that keeps overflowing is a BUS_ERROR
    event every time, but one warning line a second (with the running total), not twenty."""
    import logging

    class Overflowing:
        buffer_bytes = 4096
        drops = 0

        def poll(self) -> int:
            self.drops += 5
            return 5

        def stats(self) -> dict:  # type: ignore[type-arg]
            return {"overflow_drops": self.drops}

    codec = BusCodec.default()
    node, bus, peer = _node_pair("overflow")
    try:
        with ControllerService(node, bus, tmp_path, ctrl_cfg=ctrl_cfg, codec=codec, safety=SAFETY) as svc:
            svc.rxq = Overflowing()  # type: ignore[assignment]
            with caplog.at_level(logging.WARNING, logger="brdct_hil.service"):
                for _ in range(20):
                    svc.events = 0
                    svc._check_peer()
                    assert svc.events & FaultBit.BUS_ERROR
            lines = [r for r in caplog.records if "receive queue overflow" in r.getMessage()]
            assert len(lines) == 1 and "5 frames dropped by the kernel so far" in lines[0].getMessage()
    finally:
        bus.shutdown()
        peer.shutdown()

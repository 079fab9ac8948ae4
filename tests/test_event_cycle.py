"""Event-triggered realtime cycle: a cycle starts when the sensor set is complete with new counters,
with a deadline fallback (last values held) when it is not; rx -> tx latency and cycle work reported."""

from __future__ import annotations

import threading
import time
import uuid
from dataclasses import replace
from pathlib import Path

import pytest

from brdct_hil.bus.codec import BusCodec
from brdct_hil.bus.interfaces import load_node_config, open_bus
from brdct_hil.bus.timing import DeadlineTicker
from brdct_hil.errors import ConfigError
from brdct_hil.params import from_mapping
from brdct_hil.service import ControllerService
from tests.test_service import SAFETY, Bench, FakeClock


def test_issue13_trigger_reanchors_the_fallback_deadline() -> None:
    clk = FakeClock()
    tk = DeadlineTicker(0.001, clock=clk)
    tk.start()
    clk.t = 100.00042
    assert tk.trigger(100.0004, 0.0005) == 0  # the set arrived 0.4 ms into the grid; the cycle starts 20 us later
    assert tk.deadline == pytest.approx(100.0004 + 0.001 + 0.0005, abs=1e-12)  # the fallback if no set comes
    clk.t = 100.0006
    assert not tk.end_cycle()
    clk.t = 100.00142
    assert tk.trigger(100.0014, 0.0005) == 1 and tk.deadline == pytest.approx(100.0029, abs=1e-12)
    clk.t = 100.0029  # no set this time: the deadline fallback
    assert tk.tick() == 2
    clk.t = 100.5  # a set that waited 0.5 s in the socket (a backlog): the fallback is not in the past
    assert tk.trigger(100.0, 0.0005) == 3 and tk.deadline == pytest.approx(100.5005, abs=1e-12)
    clk.t = 100.5001
    assert tk.end_cycle() is False and tk.tick() == 4 and tk.skipped == 0  # no bogus "skipped" deadlines
    st = tk.stats()
    assert st.triggered == 3 and st.ticks == 5 and st.skipped == 0
    assert st.wake_lateness_us["p50"] == pytest.approx(20.0) and set(st.wake_lateness_us) == {"p50", "p99", "p99.9", "max"}
    assert st.work_us["max"] == pytest.approx(180.0)


def test_issue13_bad_trigger_is_a_config_error() -> None:
    from brdct_hil.bus.interfaces import TimingConfig

    with pytest.raises(ConfigError, match="trigger"):
        from_mapping(TimingConfig, {"mode": "realtime", "trigger": "sometimes"}, "node.yaml: timing")


def _service_with_bench(tmp_path: Path, ctrl_cfg, trigger: str, sets: int):  # type: ignore[no-untyped-def]
    codec = BusCodec.default()
    node = load_node_config()
    node = replace(node, bus=replace(node.bus, channel=f"ev-{uuid.uuid4()}"),
                   timing=replace(node.timing, mode="realtime", trigger=trigger, fallback_s=0.0005),
                   service=replace(node.service, max_duration_s=0.25 + sets * 0.001))  # fmt: skip
    bus, peer = open_bus(node.bus), open_bus(node.bus)
    bench = Bench(codec, peer)
    started = threading.Event()

    def publish() -> None:
        started.wait(5.0)
        t = time.monotonic()
        for k in range(sets):
            bench.cycle(k)
            t += 0.001
            time.sleep(max(0.0, t - time.monotonic()))

    th = threading.Thread(target=publish, daemon=True)
    th.start()
    try:
        with ControllerService(node, bus, tmp_path, ctrl_cfg=ctrl_cfg, codec=codec, safety=SAFETY) as svc:
            started.set()
            res = svc.run()
    finally:
        th.join(5.0)
        bus.shutdown()
        peer.shutdown()
    return res


def test_issue13_cycles_follow_the_sensor_set_and_fall_back_on_the_deadline(tmp_path: Path, ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    res = _service_with_bench(tmp_path, ctrl_cfg, "sensor_set", 150)
    t = res.timing
    assert t is not None and t["trigger"] == "sensor_set"
    # the bench published 150 sets: (nearly) each started one cycle; after it stopped the cycles ran on deadlines
    assert 75 <= t["triggered"] <= 150 and t["fallbacks"] >= 1
    assert t["triggered"] + t["fallbacks"] == t["ticks"] - 1  # every cycle but the very first is one or the other
    assert t["rx_tx_us"]["p50"] is not None and t["rx_tx_us"]["p50"] < 1000.0  # set received -> CTRL_CMD sent, well inside a period
    assert t["rx_tx_kernel_us"]["p50"] is not None  # python-can's receive timestamp of the last frame of the set
    assert set(t["work_us"]) == {"p50", "p99", "p99.9", "max"}


def test_issue13_deadline_trigger_ignores_the_set(tmp_path: Path, ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    res = _service_with_bench(tmp_path, ctrl_cfg, "deadline", 100)
    assert res.timing["triggered"] == 0 and res.timing["fallbacks"] == 0
    assert res.timing["rx_tx_us"]["p50"] is not None  # still measured: the set waits for the next tick

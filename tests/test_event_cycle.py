"""Event-triggered realtime cycle: a cycle starts when the sensor set is complete with new counters,
with a deadline fallback (last values held) when it is not; rx -> tx latency and cycle work reported."""

from __future__ import annotations

import threading
import time
import uuid
from dataclasses import replace
from pathlib import Path

import can
import pytest

from brdct_hil.bus.codec import BusCodec
from brdct_hil.bus.contract import SENSOR_SET
from brdct_hil.bus.e2e import next_counter
from brdct_hil.bus.interfaces import load_node_config, open_bus
from brdct_hil.bus.timing import DeadlineTicker
from brdct_hil.errors import ConfigError
from brdct_hil.params import from_mapping
from brdct_hil.service import ControllerService
from tests.realtime_helpers import frozen_gc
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
    for bad in (-0.1, 11.0, float("nan")):
        with pytest.raises(ConfigError, match="arm_settle_s"):
            from_mapping(TimingConfig, {"mode": "realtime", "arm_settle_s": bad}, "node.yaml: timing")


def _service_with_bench(tmp_path: Path, ctrl_cfg, trigger: str, sets: int, sent: list[float] | None = None):  # type: ignore[no-untyped-def]
    """The service in realtime against a publisher thread; ``sent`` gets the monotonic time each set was sent."""
    codec = BusCodec.default()
    node = load_node_config()
    node = replace(node, bus=replace(node.bus, channel=f"ev-{uuid.uuid4()}"),
                   timing=replace(node.timing, mode="realtime", trigger=trigger, fallback_s=0.0005),
                   service=replace(node.service, max_duration_s=0.25 + sets * 0.001))  # fmt: skip
    bus, peer = open_bus(node.bus), open_bus(node.bus)
    bench = Bench(codec, peer)
    started = threading.Event()
    sent = [] if sent is None else sent  # when each set went out (the host may have held the publisher up)
    sent.clear()

    def publish() -> None:  # a set per 1 ms tick; a tick it missed is skipped, as a bench ECU does (never sent early)
        started.wait(5.0)
        t = time.monotonic()
        for k in range(sets):
            bench.cycle(k)
            sent.append(time.monotonic())
            t += 0.001
            behind = time.monotonic() - t
            if behind > 0.0:
                t += 0.001 * int(behind // 0.001 + 1)
            time.sleep(max(0.0, t - time.monotonic()))

    th = threading.Thread(target=publish, daemon=True)
    with frozen_gc():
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
    """Real threads: the publisher and the service share one interpreter lock, so on a loaded or slow
    host the publisher sends sets late; a set more than the fallback slack (0.5 ms) late gets its fallback
    cycle and is then a late value, rightly. A run with fewer than half its sets triggered is repeated, at
    most twice, when >= 30 of the publisher's 149 gaps exceeded 1.4 ms (the host did not run a 1 kHz thread;
    all three so: skipped with the figures); one whose publisher kept time and still did not trigger fails
    (2026-12-16, CI: 69 triggered, the publisher on time -- the service, held up, had not read the waiting
    sets; tests below). The logic itself is checked deterministically below (scripted bus, fake clock)."""
    stalls = []
    for attempt in range(3):
        (tmp_path / f"run{attempt}").mkdir()
        sent: list[float] = []
        res = _service_with_bench(tmp_path / f"run{attempt}", ctrl_cfg, "sensor_set", 150, sent)
        t = res.timing
        assert t is not None and t["trigger"] == "sensor_set" and len(sent) == 150
        late = sum(b - a > 0.0014 for a, b in zip(sent, sent[1:]))  # sets sent past the fallback slack
        if t["triggered"] >= 75:
            break
        stalls.append((t["triggered"], late))
        if late < 30:  # the publisher kept time and still the sets did not trigger: a fault
            break
    else:  # every run: >= 30 of the publisher's sets late (a 1 kHz thread the host did not run on time)
        pytest.skip(f"host too slow for a 1 kHz publisher thread: (triggered, sets sent late) per run {stalls}")
    # the bench published 150 sets: (nearly) each started one cycle; after it stopped the cycles ran on deadlines
    assert 75 <= t["triggered"] <= 150 and t["fallbacks"] >= 1, (t["triggered"], late, stalls)
    # every cycle but the very first is one or the other; the first (k = -1) is never a fallback, and it is triggered
    # when the publisher's first set came before the loop's first tick (a clean-clone CI run on 8de5667: 150 triggered
    # + 251 fallbacks = 401 ticks, every one of the 150 sets a trigger; 96fb71b: the set-up's CPU still leaves the count)
    assert t["ticks"] - 1 <= t["triggered"] + t["fallbacks"] <= t["ticks"], (t["triggered"], t["fallbacks"], t["ticks"])
    assert t["rx_tx_us"]["p50"] is not None and t["rx_tx_us"]["p50"] < 1000.0  # set received -> CTRL_CMD sent, well inside a period
    assert t["rx_tx_kernel_us"]["p50"] is not None  # python-can's receive timestamp of the last frame of the set
    assert set(t["work_us"]) == {"p50", "p99", "p99.9", "max"}


def test_issue13_deadline_trigger_ignores_the_set(tmp_path: Path, ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    res = _service_with_bench(tmp_path, ctrl_cfg, "deadline", 100)
    assert res.timing["triggered"] == 0 and res.timing["fallbacks"] == 0
    assert res.timing["rx_tx_us"]["p50"] is not None  # still measured: the set waits for the next tick


# -- one core step per bench period; freshness from the receive timestamp (scripted bus, fake clock) --


#: The scripted runs' wall clock is the fake monotonic clock shifted (receive stamps and the service agree).
_WALL_OFFSET_S = 1.7e9


class _ScriptBus:
    """A bus whose frames arrive at scripted times of a fake monotonic clock (deterministic realtime).

    ``recv(timeout)`` delivers the next frame when it is due within ``timeout`` (the clock jumps to
    it) or lets ``timeout`` pass. A frame's receive timestamp is the wall clock now minus ``age_s``
    (how long it waited in the socket before it could be read)."""

    def __init__(self, clock, script: list[tuple[float, can.Message]], age_s: float = 0.0) -> None:  # type: ignore[no-untyped-def]
        self.clock, self.script, self.age_s, self.sent = clock, sorted(script, key=lambda x: x[0]), age_s, []
        self.i = 0

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self.i < len(self.script) and self.script[self.i][0] <= self.clock.t + (timeout or 0.0):
            t, msg = self.script[self.i]
            self.i += 1
            self.clock.t = max(self.clock.t, t)
            msg.timestamp = self.clock.t + _WALL_OFFSET_S - self.age_s  # on the fake clock: deterministic under load
            return msg
        self.clock.t += max(timeout or 0.0, 1e-6)
        return None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append((self.clock.t, msg))

    def shutdown(self) -> None:
        pass


def _scripted_run(tmp_path: Path, ctrl_cfg, *, late_ms: dict[int, float], age_s: float = 0.0, sets: int = 300,  # type: ignore[no-untyped-def]
                  settle_s: float | None = None, fallback_s: float | None = None, lost: frozenset[int] = frozenset(),
                  spread_ms: float = 0.0, stalled: frozenset[int] = frozenset(), work_ms: float = 0.0,
                  drop: dict[int, set[str]] | None = None, jump: dict[int, int] | None = None,
                  slow: dict[int, float] | None = None):  # fmt: skip
    """The service in realtime on a scripted bench: set k due at 1 ms * k (+ ``late_ms[k]``; never for k in
    ``lost``), BENCH_STATUS every 10th, a RUN request first; ``fallback_s`` None: the shipped default. Returns
    the service after its run and the fake clock's elapsed time. ``spread_ms``: each frame that much after the
    one before it (a bench that sends its frames one by one). In the periods of ``stalled`` the bench sends
    nothing and its counters stay (a stalled bench: after it, its counters go on one per set sent). ``work_ms``:
    each cycle takes that long (the fake clock moves on); ``slow`` i -> the i-th cycle takes that many ms. ``drop`` k -> frames of set k lost on the way; ``jump``
    k -> offset added to the bench's counters from k on (a restart). (Also benchmarks/event_cycle.py's harness.)"""
    drop, jump = drop or {}, jump or {}
    codec = BusCodec.default()
    clk = FakeClock()
    frames: list[tuple[float, can.Message]] = []
    dropped: set[str] = set()

    class Rec:
        def send(self, msg: can.Message) -> None:
            if codec.decode(msg.arbitration_id, msg.data).name not in dropped:
                frames.append((rec_t[0], msg))
            rec_t[0] += spread_ms * 1e-3

    rec_t = [0.0]
    bench = Bench(codec, Rec())  # type: ignore[arg-type]
    t0 = clk.t + 0.0002
    rec_t[0] = t0
    bench.supervisor()
    j = off = 0  # the bench's own period count (its counters): it stays while the bench is stalled
    for k in range(sets):
        rec_t[0] = t0 + k * 0.001 + late_ms.get(k, 0.0) * 1e-3
        off += jump.get(k, 0)
        if k in stalled:
            continue
        j += 1
        if k not in lost:
            dropped.clear()
            dropped.update(drop.get(k, ()))
            bench.cycle(j - 1 + off)
            dropped.clear()
        else:
            for name in SENSOR_SET:  # sent by the bench, lost on the way: its counters moved on
                bench.counters[name] = next_counter(bench.counters.get(name, 0))
    node = load_node_config()
    settle = node.timing.arm_settle_s if settle_s is None else settle_s
    fallback = node.timing.fallback_s if fallback_s is None else fallback_s
    node = replace(node, timing=replace(node.timing, mode="realtime", trigger="sensor_set", fallback_s=fallback, arm_settle_s=settle),
                   service=replace(node.service, max_duration_s=(sets - 5) * 0.001, trace=True))  # fmt: skip
    bus = _ScriptBus(clk, frames, age_s)
    svc = ControllerService(node, bus, tmp_path, ctrl_cfg=ctrl_cfg, codec=codec, safety=SAFETY, clock=clk)  # type: ignore[arg-type]
    svc.wall_clock = lambda: clk.t + _WALL_OFFSET_S
    if work_ms or slow:
        run_cycle, calls = svc.cycle, [0]

        def working(*a, **kw):  # type: ignore[no-untyped-def]
            out = run_cycle(*a, **kw)
            clk.t += (slow or {}).get(calls[0], work_ms) * 1e-3
            calls[0] += 1
            return out

        svc.cycle = working  # type: ignore[method-assign]
    start = clk.t
    with svc:
        svc.run()
    return svc, clk.t - start


def test_a_late_set_after_its_fallback_is_no_second_cycle(tmp_path: Path, ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    """Every other set of 100-199 comes 0.7 ms late (past the 0.5 ms fallback slack): that period gets
    its fallback cycle, and the late set is then a value (and re-anchors the fallback deadline), not
    another trigger. Before, it started a second core step in the same bench period: 50 extra steps,
    the core's time (k * dt) ran ahead of the plant's (a two-process soft-HIL diverged so)."""
    from brdct_hil.bus.contract import FaultBit

    late = {k: 0.7 for k in range(100, 200, 2)}
    svc, elapsed_s = _scripted_run(tmp_path / "late", ctrl_cfg, late_ms=late, fallback_s=0.0005)
    t = svc.timing()
    assert t is not None and 45 <= t["fallbacks"] <= 60, t["fallbacks"]  # the late periods ran on their deadlines
    assert abs(svc.k - elapsed_s / 0.001) <= 3, (svc.k, elapsed_s)  # one core step per period of time
    assert svc.fault & ~FaultBit.SUPERVISOR_STOP == 0  # (the stop: the service closed at the end)
    steady, _ = _scripted_run(tmp_path / "phase", ctrl_cfg, late_ms={k: 0.7 for k in range(100, 300)}, fallback_s=0.0005)
    assert steady.timing()["fallbacks"] <= 3  # a lasting phase shift: one fallback, then triggered again
    on_time, _ = _scripted_run(tmp_path / "ok", ctrl_cfg, late_ms={})
    settle = on_time.node.timing.arm_settle_s  # the first arming waits for the loop to settle
    assert on_time.timing()["fallbacks"] <= 2 and on_time.fault & ~FaultBit.SUPERVISOR_STOP == 0
    assert on_time.armed_cycles > 250 - round(settle / 0.001)


def test_a_set_queued_while_a_cycle_overran_is_read_before_a_fallback(tmp_path: Path, ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    """Every 5th cycle takes 1.7 ms (a host that held the controller up), past the next fallback deadline; the next
    set arrived meanwhile and waits in the socket. It is read at the deadline and starts the cycle. Before, the loop
    received only while time was left: no time left, a fallback stood in for the waiting set every time (57 of 295
    cycles; in-process on a 2-core host with the cycle work near the period, every cycle: 13-106 of 150 sets
    triggered)."""
    from brdct_hil.bus.contract import FaultBit

    svc, elapsed_s = _scripted_run(tmp_path, ctrl_cfg, late_ms={}, slow={i: 1.7 for i in range(10, 300, 5)})
    t = svc.timing()
    assert t is not None and t["fallbacks"] <= 3 and t["triggered"] >= 280, (t["fallbacks"], t["triggered"])
    assert abs(svc.k - elapsed_s / 0.001) <= 1.5, (svc.k, elapsed_s)  # one core step per period of time
    assert svc.fault & ~FaultBit.SUPERVISOR_STOP == 0


@pytest.mark.parametrize("slow", [{150: 5.0}, {i: 5.5 for i in range(110, 290, 20)}], ids=["one 5 ms stall", "5.5 ms every 20"])
def test_after_a_controller_stall_the_core_keeps_one_step_per_period(tmp_path: Path, ctrl_cfg, slow: dict[int, float]) -> None:  # type: ignore[no-untyped-def]
    """A cycle that ran several periods long (the host held the controller up): the next deadline was missed by more
    than a period, its fallback's tick counts the missed deadlines, and the sets that queued meanwhile are that
    period's late values. The read of the waiting frames at the deadline skips this case: in its first form (a
    review) the first queued set triggered the cycle at once, whose tick counts no missed deadline -- the core fell
    3.2 steps behind the clock for good after one 5 ms stall, 31.7 and an RX_TIMEOUT fault with one every 20 cycles."""
    from brdct_hil.bus.contract import FaultBit

    svc, elapsed_s = _scripted_run(tmp_path, ctrl_cfg, late_ms={}, slow=slow)
    assert abs(svc.k - elapsed_s / 0.001) <= 1.5, (svc.k, elapsed_s)
    assert svc.fault & ~FaultBit.SUPERVISOR_STOP == 0


@pytest.mark.parametrize("fallback_s, late_ms", [(None, 0.7), (None, 0.3), (0.0009, 0.7)])
def test_late_sets_with_the_shipped_fallback(tmp_path: Path, ctrl_cfg, fallback_s, late_ms: float) -> None:  # type: ignore[no-untyped-def]
    """Every other set of 100-199 late by ``late_ms``: past the fallback slack it gets its fallback cycle, within it
    it is waited for; one core step per period either way, no fault."""
    from brdct_hil.bus.contract import FaultBit

    svc, elapsed_s = _scripted_run(tmp_path, ctrl_cfg, late_ms={k: late_ms for k in range(100, 200, 2)}, fallback_s=fallback_s)
    slack_ms = 1e3 * svc.node.timing.fallback_s
    t = svc.timing()
    assert t is not None and (45 <= t["fallbacks"] <= 60 if late_ms > slack_ms else t["fallbacks"] <= 2), (t["fallbacks"], slack_ms)
    assert abs(svc.k - elapsed_s / 0.001) <= 3, (svc.k, elapsed_s)
    assert svc.fault & ~FaultBit.SUPERVISOR_STOP == 0


@pytest.mark.parametrize("fallback_s, past_ms, spread_ms", [(None, 0.03, 0.03), (None, 0.05, 0.05), (0.0005, 0.03, 0.03)])
def test_a_fallback_inside_a_set_does_not_lock_onto_the_sets(tmp_path: Path, ctrl_cfg, fallback_s, past_ms: float,  # type: ignore[no-untyped-def]
                                                             spread_ms: float) -> None:  # fmt: skip
    """The bench sends a set's frames 30-50 us apart and from k = 100 on every set is late by just over the fallback
    slack: the fallback deadline falls between a set's first frame and its last (195 fallbacks in 200 periods). The frames before the fallback
    count towards that period's late set, which then re-anchors the deadline: one fallback, then triggered again.
    They were dropped, the late set was never complete, the deadline never moved: a fallback every period."""
    from brdct_hil.bus.contract import FaultBit

    slack_ms = 1e3 * (load_node_config().timing.fallback_s if fallback_s is None else fallback_s)
    late = {k: slack_ms + past_ms for k in range(100, 300)}  # the deadline falls among the set's frames
    svc, elapsed_s = _scripted_run(tmp_path, ctrl_cfg, late_ms=late, fallback_s=fallback_s, spread_ms=spread_ms)
    t = svc.timing()
    assert t is not None and t["fallbacks"] <= 3, t["fallbacks"]
    assert abs(svc.k - elapsed_s / 0.001) <= 3, (svc.k, elapsed_s)
    assert svc.fault & ~FaultBit.SUPERVISOR_STOP == 0


@pytest.mark.parametrize("fallback_s, late_ms", [(None, 0.6), (0.0009, 0.3)])
def test_a_set_lost_after_a_late_one_is_a_skipped_period(tmp_path: Path, ctrl_cfg, fallback_s, late_ms: float) -> None:  # type: ignore[no-untyped-def]
    """Set k late by more than 1 ms - fallback_s, set k + 1 lost: set k + 2 completes before period k + 1's fallback
    deadline, and one core step covered two periods: the core's time fell a period behind the plant's for good,
    uncounted (found by a review; a strict xfail until 2026-12-16). Now the period no cycle stood for is a skipped
    deadline (``lost_periods``), as after a late wake: no core step of its own. A catch-up (the lost periods' core
    steps first) was built and reverted before: it also stepped periods that never were (a bench counter jump)
    and let the TX gate's rate limit act several times in one period."""
    from brdct_hil.bus.contract import FaultBit

    events = range(103, 200, 10)  # never a BENCH_STATUS period (k % 10 == 0)
    late = {k: late_ms for k in events}
    svc, elapsed_s = _scripted_run(tmp_path, ctrl_cfg, late_ms=late, fallback_s=fallback_s, lost=frozenset(k + 1 for k in events))
    t = svc.timing()
    assert t is not None and t["lost_periods"] == svc.lost_periods == len(events)
    assert t["skipped"] >= len(events)
    sends = [ts for ts, m in svc.bus.sent if m.arbitration_id == svc.codec.frame_id("CTRL_CMD")]
    assert abs(len(sends) - (elapsed_s / 0.001 - len(events))) <= 3, len(sends)  # no core step for a lost period
    assert svc.fault & ~FaultBit.SUPERVISOR_STOP == 0
    assert abs(svc.k - elapsed_s / 0.001) <= 3, (svc.k, elapsed_s)  # one core step per period of time


_EVERY_10 = range(103, 200, 10)
_SKIP_CASES = {  # name: (_scripted_run arguments, lost periods expected)
    "a counter jump that lost no time (a restart)": (dict(jump={150: 5}), 0),
    "a jump of 15": (dict(jump={150: 15}), 0),
    "a +1 jump (E2E accepts it) of late sets": (dict(late_ms={149: 0.6, 150: 0.7}, jump={150: 1}), 0),
    "a +1 jump in a lasting 0.7 ms phase shift": (dict(late_ms={k: 0.7 for k in range(149, 300)}, jump={150: 1}), 0),
    "fallback 0.9 ms: a +4 jump, then a late set": (dict(fallback_s=0.0009, jump={150: 4}, late_ms={151: 0.6}), 0),
    "jitter up to 0.45 ms": (dict(late_ms={k: 0.45 * ((k * 7) % 3) / 2 for k in range(100, 300)}), 0),
    "a lost set after a late one, then a jump": (dict(late_ms={150: 0.6}, lost=frozenset({151}), jump={152: 4}), 1),
    "two lost after a late one (a fallback stood for one)": (dict(late_ms={150: 0.6}, lost=frozenset({151, 152})), 1),
    # the last triggered set late itself: measured from its arrival these were missed (a review)
    "fallback 0.9 ms: 0.6 ms late, the next lost, x10": (dict(fallback_s=0.0009, late_ms={k: 0.6 for k in _EVERY_10},
                                                              lost=frozenset(k + 1 for k in _EVERY_10)), 10),  # fmt: skip
    "fallback 0.9 ms: 0.8 ms late, the next lost, x10": (dict(fallback_s=0.0009, late_ms={k: 0.8 for k in _EVERY_10},
                                                              lost=frozenset(k + 1 for k in _EVERY_10)), 10),  # fmt: skip
    "0.45 then 0.6 ms late, the next lost, x10": (dict(late_ms={**{k - 1: 0.45 for k in _EVERY_10}, **{k: 0.6 for k in _EVERY_10}},
                                                       lost=frozenset(k + 1 for k in _EVERY_10)), 10),  # fmt: skip
    # a second review: the phase followed a lasting shift at 1e-3 of a period per cycle and an early set at once
    "a lasting 0.92 ms shift, a +1 jump 20 sets on": (dict(late_ms={k: 0.92 for k in range(150, 300)}, jump={170: 1}), 0),
    "a bench stall, a lasting 0.93 ms shift, a +1 jump": (dict(stalled=frozenset({103, 104}), late_ms={k: 0.93 for k in range(105, 300)},
                                                                jump={120: 1}), 0),  # fmt: skip
    "one set 0.3 ms early, then a +1 jump of late sets": (dict(late_ms={140: -0.3, 149: 0.6, 150: 0.7}, jump={150: 1}), 0),
    "never on time (0.6 ms late), a lost set after one 1.2 late": (dict(late_ms={**{k: 0.6 for k in range(0, 300)}, 200: 1.2},
                                                                        lost=frozenset({201})), 1),  # fmt: skip
}


@pytest.mark.parametrize("case", list(_SKIP_CASES))
def test_a_skipped_period_needs_both_the_counters_and_the_time(tmp_path: Path, ctrl_cfg, case: str) -> None:  # type: ignore[no-untyped-def]
    """Counted when the counters and the arrival time on the sets' on-time phase both say the period passed."""
    kw, expect = _SKIP_CASES[case]
    svc, elapsed_s = _scripted_run(tmp_path, ctrl_cfg, **{"late_ms": {}, **kw})  # type: ignore[arg-type]
    assert svc.lost_periods == expect
    assert abs(svc.k - elapsed_s / 0.001) <= 1.5, (svc.k, elapsed_s)


def test_a_skipped_index_skips_no_heartbeat(tmp_path: Path, ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    """A lost period skips a cycle index; when it is the 10th (CTRL_STATUS on k % 10 == 0) the heartbeat went
    missing: a late set and a lost one every 10 periods sent no CTRL_STATUS for 195 ms (the bench's heartbeat
    timeout is 50 ms; a review). The status goes out when k enters a new block of 10."""
    events = range(108, 290, 10)
    svc, _ = _scripted_run(tmp_path, ctrl_cfg, late_ms={k: 0.6 for k in events}, lost=frozenset(k + 1 for k in events))
    assert svc.lost_periods == len(events)
    ts = [t for t, m in svc.bus.sent if m.arbitration_id == svc.codec.frame_id("CTRL_STATUS")]
    assert max(b - a for a, b in zip(ts, ts[1:])) < 0.0115


_DISTURBED = {  # name: (_scripted_run arguments, most fallbacks expected, most core steps off the clock)
    **{f"stall{n}": (dict(stalled=frozenset(range(103, 103 + n))), n + 3, 1.5) for n in (1, 2, 3, 4)},
    "stall2 every 7": (dict(stalled=frozenset(x for s in range(103, 280, 7) for x in (s, s + 1))), 2 * 26 + 3, 1.5),
    "stall2, sets spread and late 0.53 ms": (dict(stalled=frozenset({103, 104}), spread_ms=0.1, late_ms={k: 0.53 for k in range(105, 300)}), 6, 1.5),
    "sets 2.6, 1.6, 0.6 ms late": (dict(late_ms={103: 2.6, 104: 1.6, 105: 0.6}), 5, 1.5),
    "every other set 0.7 ms late": (dict(late_ms={k: 0.7 for k in range(100, 200, 2)}), 53, 1.5),
    "pairs 0.8 / 0.1 ms late": (dict(late_ms={k: v for s in range(103, 260, 10) for k, v in ((s, 0.8), (s + 1, 0.1))}), 20, 1.5),
    "pairs 0.3 / 0.8 ms late": (dict(late_ms={k: v for s in range(103, 260, 10) for k, v in ((s, 0.3), (s + 1, 0.8))}), 20, 1.5),
    "a set lost, the next 0.6 ms late, every 10": (dict(lost=frozenset(range(103, 260, 10)), late_ms={k: 0.6 for k in range(104, 260, 10)}), 40, 1.5),
    "cycle work 0.3 ms, every other set 0.55 ms late": (dict(work_ms=0.3, late_ms={k: 0.55 for k in range(100, 250, 2)}), 80, 1.5),
    # the same arrivals as a bench resuming after a 2-period stall until the third set; one step more until 2026-12-16
    # (2.5 off), when the 0.7 ms late set ran a second cycle in the period its predecessor's had (below)
    "two sets 1.6 ms late, the next 0.7": (dict(late_ms={103: 1.6, 104: 1.6, 105: 0.7}), 5, 1.5),
}


@pytest.mark.parametrize("late", [{103: 1.2, 104: 0.3}, {103: 1.1, 104: 0.5}, {103: 1.55, 104: 1.55, 105: 0.7}])
def test_a_catching_up_set_is_no_second_cycle_in_its_period(tmp_path: Path, ctrl_cfg, late: dict[int, float]) -> None:  # type: ignore[no-untyped-def]
    """Set 103 comes 1.2 ms late: its period ran on the fallback, and it arrives after period 104 began, past the
    late window after that fallback, so it starts period 104's cycle. Set 104, 0.3 ms late, arrives 0.1 ms after it,
    in the same period of the sets' on-time phase: it is the latest values of the period that cycle ran for, not
    another trigger. Before (2026-12-16) it ran a second core step 0.1 ms after the first (one step ahead of the
    clock for good; the queued-behind window was 0.07 ms)."""
    from brdct_hil.bus.contract import FaultBit

    svc, elapsed_s = _scripted_run(tmp_path, ctrl_cfg, sets=300, late_ms=late)
    base, base_s = _scripted_run(tmp_path / "undisturbed", ctrl_cfg, sets=300, late_ms={})
    assert svc.k - elapsed_s / 0.001 == pytest.approx(base.k - base_s / 0.001, abs=0.35)  # as many steps as undisturbed
    sends = [ts for ts, m in svc.bus.sent if m.arbitration_id == svc.codec.frame_id("CTRL_CMD") and 100.09 < ts < 100.28]
    assert min(b - a for a, b in zip(sends, sends[1:])) >= 4e-4  # (0.1-0.4 ms before)
    assert svc.timing()["late_sets"] >= 1 and svc.timing()["lost_periods"] == 0
    assert svc.fault & ~FaultBit.SUPERVISOR_STOP == 0


_SHIFT_ENDS = {  # a lasting later shift of the bench's phase that ends (a review of the rule's first form: -0.2 to -1.2)
    "0.7 ms for 50 sets": dict(late_ms={k: 0.7 for k in range(100, 150)}),
    "0.7 ms for 15 sets": dict(late_ms={k: 0.7 for k in range(100, 115)}),
    "0.92 ms for 50 sets": dict(late_ms={k: 0.92 for k in range(100, 150)}),
    "0.7 ms four times": dict(late_ms={k: 0.7 for s in (100, 140, 180, 220) for k in range(s, s + 25)}),
    "bench 1 % slow, then back": dict(late_ms={k: round(0.01 * (k - 100), 3) for k in range(100, 170)}),
    "0.3 ms, then jitter": dict(late_ms={**{k: 0.3 for k in range(100, 150)}, 151: 0.1, 152: 0.58}),
    "0.3 ms at fallback_s 0.1 ms": dict(late_ms={k: 0.3 for k in range(100, 150)}, fallback_s=0.0001),
    "a ramp of lateness": dict(late_ms={102: 0.3, 103: 0.7, 104: 1.1, 105: 0.2}),
}


@pytest.mark.parametrize("case", list(_SHIFT_ENDS))
def test_the_end_of_a_phase_shift_costs_no_step(tmp_path: Path, ctrl_cfg, case: str) -> None:  # type: ignore[no-untyped-def]
    """When a lasting later shift of the sets' phase ends, the on-time phase has crept after it and the first on-time
    set falls into its predecessor's period: it is a new period's set all the same (the catch-up rule above applies
    only behind a set fallbacks had stood in for). The rule's first form lost a step for good here, or counted a
    false lost period."""
    svc, elapsed_s = _scripted_run(tmp_path, ctrl_cfg, sets=300, **_SHIFT_ENDS[case])  # type: ignore[arg-type]
    base, base_s = _scripted_run(tmp_path / "undisturbed", ctrl_cfg, sets=300, late_ms={})
    assert svc.k - elapsed_s / 0.001 == pytest.approx(base.k - base_s / 0.001, abs=0.35)
    assert svc.timing()["lost_periods"] == 0


def test_a_late_triggered_set_leaves_the_next_period_its_own_cycle(tmp_path: Path, ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    """The converse, found by the random runs of benchmarks/event_cycle.py against a first form of the rule above (any
    set within the late window of the last triggered one is its period's values): set 102 0.2 ms late re-anchors the
    fallback deadline, set 103 0.62 ms late comes before it and triggers period 103's cycle, and set 104 on time comes
    0.38 ms after it -- in the next period, so it starts that period's cycle (the first form lost that step)."""
    svc, elapsed_s = _scripted_run(tmp_path, ctrl_cfg, sets=300, late_ms={k: v for s in range(102, 280, 6) for k, v in ((s, 0.2), (s + 1, 0.62))})
    base, base_s = _scripted_run(tmp_path / "undisturbed", ctrl_cfg, sets=300, late_ms={})
    assert svc.k - elapsed_s / 0.001 == pytest.approx(base.k - base_s / 0.001, abs=0.35)
    assert svc.timing()["fallbacks"] <= 3 and svc.timing()["late_sets"] == 0


@pytest.mark.parametrize("case", list(_DISTURBED))
def test_disturbed_sets_give_one_cycle_per_period(tmp_path: Path, ctrl_cfg, case: str) -> None:  # type: ignore[no-untyped-def]
    """Bench stalls (nothing sent, then its counters go on one per set sent: the virtual bench does, a restart can land
    there too), late sets, bursts: the core steps once per period of time (its count follows the clock) and a burst of
    sets starts no cycles back to back. The cycle used to be decided on the counter the next cycle expected, which
    every fallback advanced: after a 2-period stall the sets were two behind it for good, no set triggered again
    (192 fallbacks in 195 periods); sets three behind started cycles 0.0-0.05 ms apart. A rule on time alone ran
    three cycles in one period for the pairs."""
    from brdct_hil.bus.contract import FaultBit

    kw, most, off = _DISTURBED[case]
    svc, elapsed_s = _scripted_run(tmp_path, ctrl_cfg, sets=300, **{"late_ms": {}, **kw})  # type: ignore[arg-type]
    t = svc.timing()
    assert t is not None and t["fallbacks"] <= most, (t["fallbacks"], most)
    assert abs(svc.k - elapsed_s / 0.001) <= off, (svc.k, elapsed_s)  # one core step per period of time
    assert t["lost_periods"] == 0  # a fallback or a late set stood for every period
    sends = [ts for ts, m in svc.bus.sent if m.arbitration_id == svc.codec.frame_id("CTRL_CMD") and 100.09 < ts < 100.28]  # FakeClock starts at 100 s
    gaps = [b - a for a, b in zip(sends, sends[1:])]
    assert min(gaps) >= 5e-5, [(round(a, 5), round(b - a, 5)) for a, b in zip(sends, sends[1:]) if b - a < 5e-5]  # (0.0-0.05 ms before)
    assert svc.fault & ~FaultBit.SUPERVISOR_STOP == 0


@pytest.mark.parametrize("settle_s", [0.0, 0.1, 0.2])
def test_the_first_realtime_arming_waits_timing_arm_settle_s(tmp_path: Path, ctrl_cfg, settle_s: float) -> None:  # type: ignore[no-untyped-def]
    """``timing.arm_settle_s``: no first arming before the loop ran that long; then it arms at once."""
    svc, _ = _scripted_run(tmp_path, ctrl_cfg, late_ms={}, settle_s=settle_s)
    arm = next(t for t in svc.safety.stats()["transitions"] if t["to"] == "armed")
    assert settle_s <= arm["t_s"] <= settle_s + 0.005, arm
    # (the first cycle starts on the loop's first deadline, the first set 0.2 ms later is its value: one cycle in the
    # first period -- there were two, and the run's 295 cycles ended a period earlier)
    assert 296 - round(settle_s / 0.001) - 5 <= svc.armed_cycles <= 296 - round(settle_s / 0.001), svc.armed_cycles


def test_freshness_counts_the_time_a_frame_waited_in_the_socket(tmp_path: Path, ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    """Every frame read 30 ms after it reached the host (a controller that fell behind): the 10 ms
    freshness bound must trip, as it would have to on the bench. Judged at reading time, it never did."""
    from brdct_hil.bus.contract import FaultBit

    svc, _ = _scripted_run(tmp_path / "old", ctrl_cfg, late_ms={}, age_s=0.030)
    # stale by their receive time: a trip, or (the first arming waits for the loop to settle) no arming at all,
    # refused for the timeout
    refused = svc.safety.arm_refused_reason or ""
    assert (svc.fault & FaultBit.RX_TIMEOUT or "timeout" in refused) and not svc.armed and svc.armed_cycles == 0, refused
    fresh, _ = _scripted_run(tmp_path / "new", ctrl_cfg, late_ms={}, age_s=0.002)  # 2 ms in the socket: fine
    assert fresh.fault & ~FaultBit.SUPERVISOR_STOP == 0 and fresh.armed_cycles > 250 - round(fresh.node.timing.arm_settle_s / 0.001)


def _lockstep_after_foreign_traffic(tmp_path: Path, ctrl_cfg, rate_hz: float, wait_s: float = 1.5):  # type: ignore[no-untyped-def]
    """Lockstep: a foreign node sends unknown IDs at ``rate_hz`` (wall clock) while the controller
    waits ``wait_s`` for the bench; then the bench runs 100 cycles."""
    codec = BusCodec.default()
    clk = FakeClock()
    frames: list[tuple[float, can.Message]] = []
    n = int(rate_hz * wait_s)
    for i in range(n):
        frames.append((clk.t + i / rate_hz, can.Message(arbitration_id=0x7F0, data=bytes(8), is_extended_id=False)))
    now = [clk.t + wait_s]

    class Rec:
        def send(self, msg: can.Message) -> None:
            frames.append((now[0], msg))

    bench = Bench(codec, Rec())  # type: ignore[arg-type]
    bench.supervisor()
    for k in range(100):
        now[0] = clk.t + wait_s + 0.001 * (k + 1)
        bench.cycle(k)
    node = load_node_config()
    node = replace(node, timing=replace(node.timing, mode="lockstep"), service=replace(node.service, max_duration_s=0.095))
    svc = ControllerService(node, _ScriptBus(clk, frames), tmp_path, ctrl_cfg=ctrl_cfg, codec=codec, safety=SAFETY, clock=clk)  # type: ignore[arg-type]
    svc.wall_clock = lambda: clk.t + _WALL_OFFSET_S
    with svc:
        svc.run()
    return svc


def test_foreign_frames_while_waiting_for_the_bench_leak_on_wall_time(tmp_path: Path, ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    """Before the first lockstep set the cycle clock stands still. 1000 foreign frames/s (below the
    2000/s leak) during a 1.5 s wait piled up at t = 0 (level 1500 against a limit of 15, draining 2
    per cycle): the controller never armed, and no fault said why (the vcan flood test, after the
    bench's start-up grew to ~40 s in the TCG VM). They now leak on wall time; a babbling node
    (5000/s) still keeps it from arming."""
    quiet = _lockstep_after_foreign_traffic(tmp_path / "a", ctrl_cfg, 1000.0)
    assert quiet.armed_cycles >= 90 and quiet.monitor.stats().as_dict()["unknown_ids"]
    babble = _lockstep_after_foreign_traffic(tmp_path / "b", ctrl_cfg, 5000.0)
    assert babble.armed_cycles < 50


def test_a_controller_that_cannot_arm_says_why(tmp_path: Path, ctrl_cfg, caplog) -> None:  # type: ignore[no-untyped-def]
    """Run requested, inputs never usable (a babbling node), no fault latched: rx_stats and the log
    name the reason (the vcan flood run sat disarmed for 2600 cycles and nothing said why)."""
    import logging

    with caplog.at_level(logging.WARNING, logger="brdct_hil.safety"):
        babble = _lockstep_after_foreign_traffic(tmp_path, ctrl_cfg, 5000.0, wait_s=1.5)
    ref = babble.safety.stats()["arm_refused"]
    assert ref["cycles"] > 0 and "unknown-ID frame level" in ref["reason"]
    stats = babble.rx_stats()["safety"]["arm_refused"]
    assert stats == ref


def test_the_timing_line_names_lost_periods_only_when_there_are_some() -> None:
    from brdct_hil.run_cli import format_timing

    t = {"ticks": 10, "period_s": 0.001, "overruns": 0, "skipped": 1, "jitter_us": {"p50": 1, "p99": 2, "max": 3},
         "lateness_us": {"p50": 1, "p99": 2}, "rx_tx_us": {"p50": 1, "p99": 2}, "work_us": {"p50": 1, "p99": 2},
         "trigger": "sensor_set", "triggered": 9, "fallbacks": 1, "lost_periods": 2}  # fmt: skip
    assert "(9 by the set, 1 deadline fallbacks, 2 lost periods)" in format_timing("controller", t)  # type: ignore[operator]
    assert "(9 by the set, 1 deadline fallbacks)" in format_timing("controller", {**t, "lost_periods": 0})  # type: ignore[operator]

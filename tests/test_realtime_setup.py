"""Realtime set-up of a node process: errors, refusal without CAP_SYS_NICE, runaway guards.

Everything that raises the priority is bounded in time (the loops below end after at most 2 s)
and runs at the lowest FIFO priority, so it cannot starve the machine.
"""

from __future__ import annotations

import gc
import os
import shutil
import struct
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from brdct_hil.errors import ConfigError, UserError
from brdct_hil.nodes.realtime import CPU_DMA_LATENCY, RealtimeConfig, apply_realtime, lockstep_config
from brdct_hil.params import from_mapping

REPO = Path(__file__).resolve().parents[1]


def _can_fifo() -> bool:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except OSError:
        return False
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return True


needs_rt = pytest.mark.skipif(not _can_fifo(), reason="this process may not use SCHED_FIFO")


@pytest.mark.parametrize(
    "data, needle",
    [
        ({"policy": "deadline"}, "policy"),
        ({"priority": 0}, "priority"),
        ({"priority": 100}, "priority"),
        ({"gc": "sometimes"}, "gc"),
        ({"cpus": [-1]}, "cpus"),
        ({"runaway_ms": 0.0}, "runaway_ms"),
        ({"cpu_dma_latency_us": -1}, "cpu_dma_latency_us"),
        ({"cpu_dma_latency_us": 200_000}, "cpu_dma_latency_us"),
        ({"cpu_dma_latency_us": True}, "cpu_dma_latency_us"),
        ({"bogus": 1}, "bogus"),
    ],
)
def test_bad_realtime_section_is_a_config_error(data, needle):
    with pytest.raises(ConfigError, match=needle):
        from_mapping(RealtimeConfig, data, "node.yaml: realtime")


def test_disabled_changes_nothing():
    before = (os.sched_getscheduler(0), os.sched_getaffinity(0), gc.isenabled())
    with apply_realtime(RealtimeConfig(enabled=False)) as rt:
        assert rt.report.applied == [] and not rt.rt_active
    assert (os.sched_getscheduler(0), os.sched_getaffinity(0), gc.isenabled()) == before


def test_lockstep_applies_no_priority_no_mlockall_no_pm_qos_and_the_normal_gc(caplog):
    """A lockstep pair runs flat out, blocking between frames (RLIMIT_RTTIME never fires): at SCHED_FIFO it
    would take both CPUs. The same full config as realtime applies none of the deadline parts, says so once."""
    cfg = RealtimeConfig(enabled=True, policy="fifo", priority=1, mlockall=True, gc="freeze", cpu_dma_latency_us=0, required=True)
    assert lockstep_config(cfg) == RealtimeConfig(enabled=True, policy="other", priority=1, mlockall=False, gc="normal",
                                                  cpu_dma_latency_us=None, required=True)  # fmt: skip
    before = (os.sched_getscheduler(0), gc.isenabled(), gc.get_freeze_count())
    with caplog.at_level("INFO", logger="brdct_hil.nodes.realtime"):
        with apply_realtime(cfg, timing_mode="lockstep") as session:
            assert os.sched_getscheduler(0) == os.SCHED_OTHER and not session.rt_active
            assert (gc.isenabled(), gc.get_freeze_count()) == before[1:]
            assert session.report.applied == [] and session.report.problems == []
    lines = [r.getMessage() for r in caplog.records if r.name == "brdct_hil.nodes.realtime"]
    assert len(lines) == 1 and lines[0].startswith("realtime: lockstep timing: a realtime priority, mlockall, cpu_dma_latency")
    assert (os.sched_getscheduler(0), gc.isenabled(), gc.get_freeze_count()) == before
    caplog.clear()
    with caplog.at_level("INFO", logger="brdct_hil.nodes.realtime"):  # the line names only what the config had
        apply_realtime(RealtimeConfig(enabled=True, policy="fifo", mlockall=False, gc="normal"), timing_mode="lockstep").close()
    assert [r.getMessage() for r in caplog.records][0].startswith("realtime: lockstep timing: a realtime priority not applied")


def test_lockstep_still_refuses_a_missing_cpu_when_required():
    cfg = RealtimeConfig(enabled=True, policy="fifo", cpus=[4096], required=True)
    with pytest.raises(UserError, match=r"CPU \[4096\] not available"):
        apply_realtime(cfg, timing_mode="lockstep")


def test_no_such_cpu_is_one_line_or_an_error_when_required(caplog):
    cfg = RealtimeConfig(enabled=True, policy="other", cpus=[4096], mlockall=False, gc="normal")
    with apply_realtime(cfg) as rt:
        assert len(rt.report.problems) == 1 and "CPU [4096] not available" in rt.report.problems[0]
    assert "CPU [4096] not available" in caplog.text
    with pytest.raises(UserError, match=r"realtime \(required\): CPU \[4096\]"):
        apply_realtime(RealtimeConfig(enabled=True, policy="other", cpus=[4096], mlockall=False, gc="normal", required=True))


def _child(code: str, *prefix: str, timeout: float = 30) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([*prefix, sys.executable, "-c", textwrap.dedent(code)], env=env, capture_output=True, text=True, timeout=timeout)


@pytest.mark.skipif(shutil.which("setpriv") is None, reason="needs setpriv (util-linux)")
def test_fifo_without_cap_sys_nice_is_refused_clearly():
    code = """
        import os, sys
        from brdct_hil.errors import UserError
        from brdct_hil.nodes.realtime import RealtimeConfig, apply_realtime
        rt = apply_realtime(RealtimeConfig(enabled=True, priority=10, mlockall=False, gc="normal"))
        print("problems", rt.report.problems, "sched", os.sched_getscheduler(0))
        try:
            apply_realtime(RealtimeConfig(enabled=True, priority=10, mlockall=False, gc="normal", required=True))
        except UserError as exc:
            print("required:", exc)
    """
    res = _child(code, "setpriv", "--bounding-set=-sys_nice")
    assert res.returncode == 0, res.stderr
    assert "SCHED_FIFO 10 not permitted (needs root or CAP_SYS_NICE)" in res.stdout
    assert f"sched {os.SCHED_OTHER}" in res.stdout
    assert "required: realtime (required): SCHED_FIFO 10 not permitted" in res.stdout


@needs_rt
def test_fifo_applied_and_released():
    cfg = RealtimeConfig(enabled=True, policy="fifo", priority=1, cpus=sorted(os.sched_getaffinity(0))[-1:], mlockall=True, gc="freeze")
    affinity = os.sched_getaffinity(0)
    try:
        with apply_realtime(cfg) as rt:
            assert os.sched_getscheduler(0) == os.SCHED_FIFO and rt.rt_active
            assert not gc.isenabled() and gc.get_freeze_count() > 0
            assert {"SCHED_FIFO 1", "mlockall", "gc freeze"} <= set(rt.report.applied)
            assert rt.safe_point(slack_s=1e-3) and not rt.safe_point(slack_s=1e-5)
            assert os.sched_getaffinity(0) == set(cfg.cpus)
        # the pinning is undone too: a pinned thread pins every process it starts (the soft-HIL's two nodes
        # later shared one CPU in the test suite: overruns and RX timeouts)
        assert os.sched_getaffinity(0) == affinity
        assert os.sched_getscheduler(0) == os.SCHED_OTHER and gc.isenabled() and gc.get_freeze_count() == 0
    finally:
        os.sched_setaffinity(0, affinity)


@needs_rt
def test_a_cycle_that_runs_away_drops_to_sched_other_with_a_fault():
    # gc freeze (collected before the priority is raised), never "normal" at FIFO in this process: an automatic
    # collection of the full suite's heap at FIFO ran past RLIMIT_RTTIME's hard limit (80 ms) before the SIGXCPU
    # handler could run, and the kernel SIGKILLed pytest (a CI run, 2026-12-16, during the next test)
    with apply_realtime(RealtimeConfig(enabled=True, priority=1, mlockall=False, gc="freeze", runaway_ms=20)) as rt:
        assert rt.end_cycle(0.005)
        assert not rt.end_cycle(0.030)
        assert "cycle work 30.0 ms > runaway_ms 20 ms" in rt.runaway
        assert os.sched_getscheduler(0) == os.SCHED_OTHER


@needs_rt
def test_kernel_rttime_guard_stops_a_spinning_fifo_loop():
    code = """
        import os, time
        from brdct_hil.nodes.realtime import RealtimeConfig, apply_realtime
        rt = apply_realtime(RealtimeConfig(enabled=True, priority=1, mlockall=False, gc="normal", runaway_ms=20))
        t0 = time.monotonic()
        while rt.runaway is None and time.monotonic() - t0 < 2.0:  # spin: never blocks
            pass
        print("runaway", rt.runaway, "after_ms", round((time.monotonic() - t0) * 1e3), "sched", os.sched_getscheduler(0))
    """
    res = _child(code)
    assert res.returncode == 0, res.stderr
    assert "runaway RLIMIT_RTTIME exceeded" in res.stdout, res.stdout
    assert "gc normal at SCHED_FIFO" in res.stderr  # the warning: a full collection at FIFO can be SIGKILLed
    after_ms = int(res.stdout.split("after_ms ")[1].split()[0])
    assert after_ms < 1000
    assert f"sched {os.SCHED_OTHER}" in res.stdout


@needs_rt
def test_the_loop_starts_with_a_fresh_rttime_count():
    """The set-up blocks once at FIFO; a node then builds its outputs, collects the heap and reads what is queued
    without blocking. 15 ms of that and 15 ms of loop against runaway_ms 20: SIGXCPU without ``enter_loop`` (a CI
    run's realtime soft-HIL aborted so at cycle 6), none with it."""
    code = """
        import os, time
        from brdct_hil.nodes.realtime import RealtimeConfig, apply_realtime
        def spin(ms):
            t0 = time.thread_time()
            while time.thread_time() - t0 < ms / 1e3:
                pass
        for enter in (False, True):
            rt = apply_realtime(RealtimeConfig(enabled=True, priority=1, mlockall=False, gc="freeze", runaway_ms=20))
            spin(15)  # the node's set-up after apply_realtime
            if enter:
                rt.enter_loop()
            spin(15)  # the loop's first, non-blocking cycles
            print("enter", enter, "runaway", rt.runaway is not None)
            rt.close()
            time.sleep(0.01)
    """
    res = _child(code)
    assert res.returncode == 0, res.stderr
    assert "enter False runaway True" in res.stdout and "enter True runaway False" in res.stdout, res.stdout


@needs_rt
def test_a_second_session_starts_with_a_fresh_rttime_count():
    """The kernel's RLIMIT_RTTIME count of a thread is reset only when it wakes at an RT policy, so a
    thread that left an earlier session while running (12 ms without blocking) kept that count through
    SCHED_OTHER and a new session's first 12 ms took it past the 20 ms limit: a false runaway (the CI
    flake of test_close_restores_every_thread_and_the_rttime_limit, 10 in 10 before apply_realtime
    blocked once after raising the priority). Each spin is bounded (12 ms) at the lowest priority."""
    code = """
        import os, time
        from brdct_hil.nodes.realtime import RealtimeConfig, apply_realtime
        cfg = RealtimeConfig(enabled=True, priority=1, mlockall=False, gc="normal", runaway_ms=20)
        def spin(s):
            t0 = time.monotonic()
            while time.monotonic() - t0 < s:
                pass
        runaways = []
        for _ in range(2):
            with apply_realtime(cfg) as rt:
                assert rt.rt_active, rt.report.problems
                spin(0.012)
                time.sleep(0)  # a pending SIGXCPU runs its handler here
                runaways.append(rt.runaway)
        print("runaways", runaways)
    """
    res = _child(code)
    assert res.returncode == 0, res.stderr
    assert "runaways [None, None]" in res.stdout, res.stdout + res.stderr


@needs_rt
def test_close_restores_every_thread_and_the_rttime_limit():
    """A session leaves nothing behind that could later SIGKILL this process (RLIMIT_RTTIME's hard
    limit) or keep a thread at SCHED_FIFO: threads started while realtime inherit the policy."""
    import resource
    import threading

    before = resource.getrlimit(resource.RLIMIT_RTTIME)
    if before[1] != resource.RLIM_INFINITY and before[0] > before[1]:  # the kernel raised the soft limit past the hard one
        before = (before[1], before[1])
    gate = threading.Event()
    # a SIGXCPU here once in a few CI runs dropped the thread to SCHED_OTHER and the worker inherited that: first
    # read as an automatic collection of the whole test process at FIFO (hence gc freeze, kept: it is collected
    # before the priority is raised), then found to be an RLIMIT_RTTIME count left from an earlier test's session
    # (test_a_second_session_starts_with_a_fresh_rttime_count; apply_realtime now blocks once after raising)
    with apply_realtime(RealtimeConfig(enabled=True, priority=1, mlockall=False, gc="freeze", runaway_ms=20)) as rt:
        assert rt.rt_active and resource.getrlimit(resource.RLIMIT_RTTIME) == (20_000, 80_000)
        worker = threading.Thread(target=gate.wait, daemon=True)
        worker.start()  # inherits SCHED_FIFO
        assert os.sched_getscheduler(worker.native_id) == os.SCHED_FIFO
    try:
        assert os.sched_getscheduler(worker.native_id) == os.SCHED_OTHER
        assert resource.getrlimit(resource.RLIMIT_RTTIME) == before
    finally:
        gate.set()
        worker.join()


@needs_rt
def test_leave_loop_drops_only_the_calling_thread():
    """After its loop a node's thread leaves SCHED_FIFO (the shutdown's slow work -- writer drain, run-log
    decode -- ran into RLIMIT_RTTIME at FIFO); another node's loop thread in the process keeps it."""
    import threading

    seen: dict[str, int] = {}
    go, done = threading.Event(), threading.Event()

    def other_loop() -> None:
        go.wait(5)
        seen["other"] = os.sched_getscheduler(0)
        done.set()

    with apply_realtime(RealtimeConfig(enabled=True, priority=1, mlockall=False, gc="freeze")) as rt:  # (not "normal": above)
        assert rt.rt_active and os.sched_getscheduler(0) == os.SCHED_FIFO, rt.report
        th = threading.Thread(target=other_loop)
        th.start()  # inherits SCHED_FIFO
        rt.leave_loop()
        assert os.sched_getscheduler(0) == os.SCHED_OTHER and rt.runaway is None
        go.set()
        assert done.wait(5)
        th.join(5)
        assert seen["other"] == os.SCHED_FIFO
        rt.leave_loop()  # idempotent
    assert os.sched_getscheduler(0) == os.SCHED_OTHER


def _qos_now() -> int | None:
    """The machine's current PM QoS CPU latency bound [us] (reading the device gives the aggregate)."""
    try:
        with open(CPU_DMA_LATENCY, "rb") as f:
            return int(struct.unpack("i", f.read(4))[0])
    except OSError:
        return None


@pytest.mark.skipif(_qos_now() is None, reason=f"{CPU_DMA_LATENCY} not readable here")
def test_cpu_dma_latency_is_held_while_the_session_lasts():
    """``cpu_dma_latency_us: 0``: the request stands while the session is open (the aggregate reads 0) and
    is withdrawn when it closes; None leaves the machine alone."""
    before = _qos_now()
    assert before != 0, "another process holds a 0 us request: cannot tell this session's apart"
    with apply_realtime(RealtimeConfig(enabled=True, policy="other", mlockall=False, gc="normal", cpu_dma_latency_us=0)) as rt:
        assert "cpu_dma_latency 0 us" in rt.report.applied and _qos_now() == 0
    assert _qos_now() == before
    with apply_realtime(RealtimeConfig(enabled=True, policy="other", mlockall=False, gc="normal")) as rt:
        assert not any("cpu_dma_latency" in a for a in rt.report.applied) and _qos_now() == before


def test_cpu_dma_latency_refused_is_one_line_or_an_error_when_required(caplog, tmp_path):
    """No PM QoS device (a container) or no permission (not root): one line, the session goes on;
    ``required: true``: the error."""
    from brdct_hil.nodes.realtime import RealtimeReport, _cpu_dma_latency

    missing = str(tmp_path / "no_such_device")
    report = RealtimeReport()
    cfg = RealtimeConfig(enabled=True, cpu_dma_latency_us=0)
    assert _cpu_dma_latency(cfg, report, missing) is None
    assert len(report.problems) == 1 and "cpu_dma_latency 0 us refused" in report.problems[0] and "needs root" in report.problems[0]
    assert "cpu_dma_latency 0 us refused" in caplog.text
    with pytest.raises(UserError, match=r"realtime \(required\): cpu_dma_latency 0 us refused"):
        _cpu_dma_latency(RealtimeConfig(enabled=True, cpu_dma_latency_us=0, required=True), RealtimeReport(), missing)


def test_rttime_guard_keeps_sigxcpu_before_sigkill_under_a_lower_hard_limit():
    """A hard RLIMIT_RTTIME an earlier session lowered cannot be raised again without CAP_SYS_RESOURCE: the
    guard stays within it with the soft limit at most half of it (SIGXCPU, the drop to SCHED_OTHER, comes
    before SIGKILL; soft == hard killed a spinning loop with no safe command); too low: refused. In a child:
    the limits it lowers stay lowered."""
    code = """
        import resource
        from brdct_hil.nodes.realtime import _rttime_guard
        print("free", _rttime_guard(50000))
        resource.setrlimit(resource.RLIMIT_RTTIME, (30000, 30000))
        print("lower", _rttime_guard(50000), resource.getrlimit(resource.RLIMIT_RTTIME))
        resource.setrlimit(resource.RLIMIT_RTTIME, (1000, 1000))
        try:
            _rttime_guard(50000)
        except ValueError:
            print("refused")
    """
    res = _child(code)
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    # the first: (50000, 200000), or within the hard limit the child inherited (earlier in-process sessions lowered it)
    assert lines[0].startswith("free (") and lines[1] == "lower (15000, 30000) (15000, 30000)" and lines[2] == "refused", res.stdout

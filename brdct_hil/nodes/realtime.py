"""Realtime set-up of a node process: scheduling, CPU affinity, memory locking, garbage collector.

Configured by the ``realtime:`` section of a node config (:class:`RealtimeConfig`) and applied
once at start by :func:`apply_realtime`, which returns a :class:`RealtimeSession`. What cannot be
applied (no ``CAP_SYS_NICE``, no such CPU, ``mlockall`` refused) is one clear line on the log;
with ``required: true`` it is a :class:`~brdct_hil.errors.UserError` instead (exit 2), before any
frame is sent.

A SCHED_FIFO loop must never starve the machine. Three guards, from the outside in:

1. the kernel's RT throttling (``/proc/sys/kernel/sched_rt_runtime_us``, 95 % by default) leaves
   the other tasks their share whatever the loop does;
2. ``RLIMIT_RTTIME``: a realtime thread that runs longer than ``runaway_ms`` without blocking gets
   ``SIGXCPU`` from the kernel; the handler drops the process to SCHED_OTHER and records a
   runaway fault (and the hard limit, 4x, kills it should even that fail);
3. :meth:`RealtimeSession.end_cycle`: a cycle whose work exceeded ``runaway_ms`` drops the process
   to SCHED_OTHER and records the fault; the node reports it and goes to its safe state.

The loop never busy-waits: it sleeps until its deadline (a spin for the last 200 us
measured worse on these machines). Sleeping has a cost of its own: a CPU that goes idle between
cycles runs the next cycle from cold (on these VMs the vCPU halts; the same service cycle took
p50 103-176 us after a 0.8 ms sleep, 72-78 us without). ``cpu_dma_latency_us: 0`` holds the PM QoS
request of ``/dev/cpu_dma_latency`` for the session (as ``cyclictest`` does): the idle CPU polls
instead of entering a state with a wake-up latency (after a sleep then 86-96 us,
``benchmarks/host_effect.py``; the realtime benchmark's wake lateness and cycle work p99 drop by
about 35-50 %, README). It is system-wide and costs power; the request ends when the session
closes or the process dies (a child forked without exec keeps it until it exits).

Lockstep nodes (``timing.mode: lockstep``) apply only the affinity (:func:`lockstep_config`): a
lockstep pair has no deadline and runs flat out, which at SCHED_FIFO
would take both CPUs of a 2-CPU machine.

The garbage collector: ``freeze`` moves everything allocated at start-up out of the collector's
reach (``gc.freeze``) and disables automatic collection inside the loop;
:meth:`RealtimeSession.safe_point` collects the youngest generation when a cycle has slack.
"""

from __future__ import annotations

import gc
import logging
import os
import resource
import signal
import struct
import threading
import time
from dataclasses import dataclass, field, replace
from typing import Any

from brdct_hil.errors import UserError

LOG = logging.getLogger(__name__)

from brdct_hil.bus.realtime_config import GC_MODES, POLICIES, RealtimeConfig  # noqa: E402 (the node config's section)

__all__ = ["GC_MODES", "LOCKSTEP_SKIPS", "POLICIES", "RealtimeConfig", "RealtimeReport", "RealtimeSession", "apply_realtime", "lockstep_config"]


@dataclass
class RealtimeReport:
    """What :func:`apply_realtime` did: ``applied`` items, ``problems`` (one line each)."""

    applied: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return {"applied": list(self.applied), "problems": list(self.problems)}


class RealtimeSession:
    """The applied set-up: the per-cycle runaway check, GC safe points, and the way back."""

    def __init__(self, cfg: RealtimeConfig, report: RealtimeReport, *, rt_active: bool) -> None:
        self.cfg = cfg
        self.report = report
        self.rt_active = rt_active
        self.runaway: str | None = None  # reason, once a runaway dropped the process to SCHED_OTHER
        self.gc_collections = 0
        self._runaway_s = cfg.runaway_ms / 1e3
        self._gc_was_enabled = gc.isenabled()
        self._locked = "mlockall" in report.applied
        self._rttime: tuple[int, int] | None = None  # RLIMIT_RTTIME before apply_realtime, restored by close()
        self._affinity: set[int] | None = None  # the CPUs before apply_realtime pinned the thread, restored by close()
        self._qos_fd: int | None = None  # /dev/cpu_dma_latency, held open while the request stands

    # ---------------------------------------------------------------- in the loop
    def end_cycle(self, work_s: float) -> bool:
        """Per-cycle self-check; False (and SCHED_OTHER + a recorded fault) when the cycle ran away."""
        if work_s > self._runaway_s and self.runaway is None:
            self.drop(f"cycle work {work_s * 1e3:.1f} ms > runaway_ms {self.cfg.runaway_ms:g} ms")
        return self.runaway is None

    def safe_point(self, slack_s: float, *, need_s: float = 0.3e-3) -> bool:
        """Collect the youngest GC generation when the cycle has ``need_s`` of slack left."""
        if self.cfg.gc == "normal" or slack_s < need_s:
            return False
        gc.collect(0)
        self.gc_collections += 1
        return True

    def drop(self, reason: str) -> None:
        """Leave realtime scheduling now (runaway): SCHED_OTHER for every thread, fault recorded."""
        self.runaway = self.runaway or reason
        if self.rt_active:
            for tid in _thread_ids():
                try:
                    os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
                except OSError:
                    pass
            self.rt_active = False
        LOG.error("realtime: %s; dropped to SCHED_OTHER", reason)

    # ---------------------------------------------------------------- at the end
    def enter_loop(self) -> None:
        """The calling thread's loop starts now: a fresh RLIMIT_RTTIME count (one short blocking sleep).

        The count runs from the thread's last blocking call at the RT policy; between the set-up (which
        blocks once, :func:`_fresh_rttime_count`) and the loop, the node builds its outputs and collects and
        freezes the heap -- none of it blocks, and on a slow start it took the count past ``runaway_ms``
        before the loop's first cycle: a false runaway, the shift aborted (one CI run of the realtime
        soft-HIL, 2026-12-16). Called before the loop's ticker starts; after it the loop reads what is
        queued (at most 50 ms) and then blocks every period."""
        if self.rt_active and self.runaway is None:
            _fresh_rttime_count()

    def leave_loop(self) -> None:
        """The calling thread's loop is over: it goes back to SCHED_OTHER before the shutdown's slow work
        (draining the writer, decoding the run log at close, the statistics: up to seconds of CPU after a
        long run, which at SCHED_FIFO ran into RLIMIT_RTTIME and printed a false runaway error). Only this
        thread: another node's loop in the same process (the in-process soft-HIL) keeps its priority."""
        if not self.rt_active:
            return
        try:
            if os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR):
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except OSError as exc:
            LOG.debug("realtime: could not leave SCHED_FIFO after the loop (%s)", exc)

    def close(self) -> None:
        """Back to normal scheduling and garbage collection (the process may go on, e.g. tests)."""
        if self._qos_fd is not None:  # closing the file withdraws the PM QoS request
            try:
                os.close(self._qos_fd)
            except OSError:
                pass
            self._qos_fd = None
        if self.rt_active:
            for tid in _thread_ids():  # threads started while realtime inherited the policy
                try:
                    os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
                except OSError:
                    pass
            self.rt_active = False
        if self._rttime is not None:  # a stale RLIMIT_RTTIME would SIGKILL a later realtime thread of this process
            try:
                resource.setrlimit(resource.RLIMIT_RTTIME, self._rttime)
            except (OSError, ValueError):
                pass
            self._rttime = None
        if self._affinity is not None:  # a pinned thread pins every process it starts (the two soft-HIL nodes
            try:  # shared one CPU after an in-process realtime run in the test suite: overruns, RX timeouts)
                os.sched_setaffinity(0, self._affinity)
            except OSError:
                pass
            self._affinity = None
        if self._locked:
            _libc().munlockall()
            self._locked = False
        if self.cfg.gc != "normal":
            gc.unfreeze()
            if self._gc_was_enabled:
                gc.enable()
        _SESSIONS.discard(self)

    def __enter__(self) -> RealtimeSession:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


_SESSIONS: set[RealtimeSession] = set()


def _thread_ids() -> list[int]:
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return [0]


def _on_sigxcpu(_signum: int, _frame: object) -> None:
    for session in list(_SESSIONS):
        session.drop("RLIMIT_RTTIME exceeded: the realtime loop ran without blocking")


def _problem(report: RealtimeReport, cfg: RealtimeConfig, text: str) -> None:
    if cfg.required:
        raise UserError(f"realtime (required): {text}")
    report.problems.append(text)
    LOG.warning("realtime: %s; continuing without it", text)


#: The PM QoS device: an int32 written to it is a CPU wake-up latency bound [us] while the file is open.
CPU_DMA_LATENCY = "/dev/cpu_dma_latency"


def _cpu_dma_latency(cfg: RealtimeConfig, report: RealtimeReport, device: str = CPU_DMA_LATENCY) -> int | None:
    """Hold the PM QoS request ``cfg.cpu_dma_latency_us`` (the open file descriptor), or None."""
    if cfg.cpu_dma_latency_us is None:
        return None
    try:
        fd = os.open(device, os.O_WRONLY | os.O_CLOEXEC)
    except OSError as exc:
        _problem(report, cfg, f"cpu_dma_latency {cfg.cpu_dma_latency_us} us refused: {device}: {exc.strerror or exc}"
                              " (needs root; CPU idle states left as they are)")  # fmt: skip
        return None
    try:
        os.write(fd, struct.pack("i", cfg.cpu_dma_latency_us))
    except (OSError, struct.error, OverflowError) as exc:  # struct.error: a value no config check limited
        os.close(fd)
        _problem(report, cfg, f"cpu_dma_latency {cfg.cpu_dma_latency_us} us refused: {device}: {getattr(exc, 'strerror', None) or exc}")
        return None
    report.applied.append(f"cpu_dma_latency {cfg.cpu_dma_latency_us} us")
    return fd


def _rttime_guard(limit_us: int) -> tuple[int, int]:
    """Set ``RLIMIT_RTTIME`` to ``(limit_us, 4 limit_us)``: SIGXCPU (the drop to SCHED_OTHER) at the limit,
    SIGKILL only at 4x. A hard limit that cannot be raised (an earlier session lowered it and there is no
    CAP_SYS_RESOURCE to restore it) is kept with the soft limit at most half of it, so SIGXCPU still comes
    first; below 2 ms of hard limit there is no room for that: ValueError (the priority is not raised)."""
    want = (limit_us, 4 * limit_us)
    try:
        resource.setrlimit(resource.RLIMIT_RTTIME, want)
        return want
    except ValueError:  # "not allowed to raise maximum limit"
        hard = resource.getrlimit(resource.RLIMIT_RTTIME)[1]
        if hard == resource.RLIM_INFINITY or hard < 2000:
            raise
    got = (min(limit_us, hard // 2), hard)
    resource.setrlimit(resource.RLIMIT_RTTIME, got)
    return got


def _fresh_rttime_count() -> None:
    """Block once, now at the RT policy: the kernel resets a thread's RLIMIT_RTTIME count only when it
    wakes at an RT policy (``enqueue_task_rt`` with ``ENQUEUE_WAKEUP``), not when the policy is set. A
    thread that left an earlier session while running kept that session's count through SCHED_OTHER,
    and the new session's first milliseconds took it past the limit: a false runaway (SIGXCPU, the drop
    to SCHED_OTHER; 12 ms + 12 ms against 20 ms tripped 10 in 10, test_realtime_setup). A sleep the
    timer ends before the thread is switched out does not count (50 us did not, 6 in 10 on these VMs):
    it sleeps 0.2 ms until the thread's voluntary context switches show it was (at most 5 tries)."""
    for _ in range(5):
        before = resource.getrusage(resource.RUSAGE_THREAD).ru_nvcsw
        time.sleep(200e-6)
        if resource.getrusage(resource.RUSAGE_THREAD).ru_nvcsw > before:
            return
    LOG.debug("realtime: no voluntary context switch in 5 sleeps; the RLIMIT_RTTIME count may be stale")


#: What a lockstep node leaves out of its set-up: the parts that serve deadlines (see :func:`apply_realtime`).
LOCKSTEP_SKIPS = ("a realtime priority", "mlockall", "cpu_dma_latency", "the frozen garbage collector")
_LOCKSTEP_FIELDS = ("policy", "mlockall", "cpu_dma_latency_us", "gc")  # the RealtimeConfig field of each


def lockstep_config(cfg: RealtimeConfig) -> RealtimeConfig:
    """``cfg`` as a lockstep node applies it: SCHED_OTHER, no ``mlockall``, no PM QoS request, the normal GC.

    Lockstep has no deadline to meet: a node waits for its peer's frame and answers at once, so
    the pair takes a whole CPU each for as long as the run lasts, blocking between every frame --
    at SCHED_FIFO, which RLIMIT_RTTIME never stops (it counts only time without blocking), two
    such nodes would leave the rest of a 2-CPU machine the kernel's 5 % RT throttling share.
    The frozen collector collects only at the realtime loop's safe points, which a lockstep loop
    has not (its cyclic garbage would grow for as long as it runs). The affinity still applies
    (harmless, and a refused CPU is still an error with ``required: true``)."""
    return replace(cfg, policy="other", mlockall=False, cpu_dma_latency_us=None, gc="normal")


def apply_realtime(cfg: RealtimeConfig, *, timing_mode: str = "realtime") -> RealtimeSession:
    """Apply ``cfg`` to this process; UserError when ``required`` and a part is refused.

    ``timing_mode`` is the node's ``timing.mode``: ``lockstep`` applies :func:`lockstep_config`
    (one info line when that leaves something out)."""
    report = RealtimeReport()
    if not cfg.enabled:
        return RealtimeSession(cfg, report, rt_active=False)
    if timing_mode == "lockstep":
        reduced = lockstep_config(cfg)
        left_out = [what for what, name in zip(LOCKSTEP_SKIPS, _LOCKSTEP_FIELDS) if getattr(cfg, name) != getattr(reduced, name)]
        if left_out:
            LOG.info("realtime: lockstep timing: %s not applied (no deadlines; a lockstep pair runs flat out)", ", ".join(left_out))
        cfg = reduced
    affinity_before: set[int] | None = None
    if cfg.cpus:
        available = os.sched_getaffinity(0)
        missing = sorted(set(cfg.cpus) - set(range(os.cpu_count() or 0)))
        if missing or not set(cfg.cpus) & available:
            _problem(report, cfg, f"CPU {missing or cfg.cpus} not available (this process may use {sorted(available)})")
        else:
            try:
                os.sched_setaffinity(0, cfg.cpus)
                affinity_before = set(available)
                report.applied.append(f"affinity {cfg.cpus}")
            except OSError as exc:
                _problem(report, cfg, f"CPU affinity {cfg.cpus} refused: {exc.strerror}")
    # the slow parts first (locking every page, a full collection: up to 100s of ms of CPU), then the
    # priority: at SCHED_FIFO they would count against RLIMIT_RTTIME (SIGXCPU, SIGKILL at 4x)
    if cfg.mlockall:
        try:
            _mlockall()
            report.applied.append("mlockall")
        except OSError as exc:
            _problem(report, cfg, f"mlockall refused: {exc.strerror or exc} (needs CAP_IPC_LOCK or a higher RLIMIT_MEMLOCK)")
    gc_was_enabled = gc.isenabled()
    if cfg.gc == "normal" and cfg.policy != "other":
        LOG.warning("realtime: gc normal at SCHED_%s: an automatic full collection runs inside the loop (tens of ms on "
                    "a large heap) and can trip the runaway guard, or RLIMIT_RTTIME's SIGKILL at 4x runaway_ms; "
                    "use gc: freeze", cfg.policy.upper())  # fmt: skip
    if cfg.gc != "normal":
        gc.collect()
        gc.freeze()
        gc.disable()
        report.applied.append(f"gc {cfg.gc}")
    qos_fd = _cpu_dma_latency(cfg, report)  # before the priority: a required refusal leaves no SCHED_FIFO behind
    rt_active = False
    rttime_before = resource.getrlimit(resource.RLIMIT_RTTIME)
    if rttime_before[1] != resource.RLIM_INFINITY and not 0 <= rttime_before[0] <= rttime_before[1]:
        # after a SIGXCPU the kernel raises the soft limit by 1 s, past the hard one: not restorable as is
        rttime_before = (rttime_before[1], rttime_before[1])
    try:
        if cfg.policy != "other":
            try:
                # kernel guard first: an RT thread that never blocks gets SIGXCPU, then SIGKILL at 4x
                _rttime_guard(int(cfg.runaway_ms * 1e3))
                if threading.current_thread() is threading.main_thread():
                    signal.signal(signal.SIGXCPU, _on_sigxcpu)
            except (OSError, ValueError) as exc:
                _problem(report, cfg, f"RLIMIT_RTTIME refused ({exc}); not raising the priority without it")
            else:
                try:
                    os.sched_setscheduler(0, POLICIES[cfg.policy], os.sched_param(cfg.priority))
                    rt_active = True
                    _fresh_rttime_count()
                    report.applied.append(f"SCHED_{cfg.policy.upper()} {cfg.priority}")
                except PermissionError:
                    _problem(report, cfg, f"SCHED_{cfg.policy.upper()} {cfg.priority} not permitted (needs root or CAP_SYS_NICE)")
                except OSError as exc:
                    _problem(report, cfg, f"SCHED_{cfg.policy.upper()} {cfg.priority} refused: {exc.strerror}")
    except UserError:  # required and refused: the PM QoS request goes with the failed set-up
        if qos_fd is not None:
            os.close(qos_fd)
        raise
    session = RealtimeSession(cfg, report, rt_active=rt_active)
    session._qos_fd = qos_fd
    if resource.getrlimit(resource.RLIMIT_RTTIME) != rttime_before:
        session._rttime = rttime_before
    session._gc_was_enabled = gc_was_enabled
    session._affinity = affinity_before
    _SESSIONS.add(session)
    return session


def _libc() -> Any:
    import ctypes
    import ctypes.util

    return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)


def _mlockall() -> None:
    import ctypes

    mcl_current, mcl_future = 1, 2
    if _libc().mlockall(mcl_current | mcl_future) != 0:
        err = ctypes.get_errno()
        raise OSError(err, os.strerror(err))

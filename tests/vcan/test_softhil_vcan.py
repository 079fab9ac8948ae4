"""Soft-HIL on real SocketCAN (issue 4 item 3): controller and bench ECU as separate OS
processes on ``vcan0`` (python-can ``socketcan``), lockstep, plus can-utils interoperability.

Scenarios (all with ``config/vcan.yaml``: socketcan/vcan0, lockstep, VM-scaled time-outs):

1. ``brdct-hil sim-ecu`` and ``brdct-hil run`` as two processes run the default up-shift; its
   metrics match the in-process soft-HIL (``run_softhil`` on python-can's ``virtual`` bus, same
   config, same machine) within 10 %.
2. ``candump -L vcan0`` records that shift; every frame of the log decodes with our DBC (known
   ID, right DLC, valid CRC), it holds exactly the frames the controller logged itself, and
   ``brdct-hil replay`` reads it back and re-computes the recorded commands.
3. ``cansend`` injects the shift request (SUPERVISOR_REQ run + up-shift, counter and CRC from
   ``BusCodec.encode``) and a SUPERVISOR_REQ stop with a corrupted CRC, the ECU's own supervisor
   switched off: the controller arms and shifts on the first and rejects and counts the second
   (``rx_stats.json`` bad_crc), so the stop is not obeyed.
4. ``cangen`` floods random IDs during the shift: the controller keeps working, counts the
   unknown IDs, and the metrics stay within 10 % of the in-process run (or, if the safety layer
   trips, the abort is reported in the trace and the result).

Process start: scenario 1 always execs the ``brdct-hil`` console script (the contract). The
others start the same CLI entry point (``brdct_hil.cli.main``) in a child made by ``os.fork()``
of the test process when running in the VM: a fresh Python needs 40-150 s there just to import
numpy/scipy over 9p, a fork none. They are separate OS processes on their own sockets either way.
``BRDCT_VCAN_LAUNCH=exec|fork`` overrides (default: fork in the VM, exec elsewhere).

Every test is bounded (time-outs scaled by ``vcan_slowdown``), kills its processes on any
exit path and leaves its files in ``vcan_out_dir`` (``$VCAN_RUN_OUT/tests/<test>/`` through
scripts/vcan-run), including ``timings.json``.
"""

from __future__ import annotations

import collections
import importlib
import io
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import Any

import can
import pytest
import yaml

from brdct_hil.bus import contract
from brdct_hil.bus.codec import BusCodec, FrameStatus, default_dbc_path
from brdct_hil.bus.contract import CtrlMode, FaultBit, ModeRequest, ShiftRequest
from brdct_hil.bus.e2e import counter_of, next_counter
from brdct_hil.bus.interfaces import load_node_config, node_config_to_mapping
from brdct_hil.control.shift import Phase
from brdct_hil.metrics import METRIC_KEYS, compute_metrics
from brdct_hil.params import load_controller
from brdct_hil.softhil import join_traces, run_softhil

pytestmark = pytest.mark.vcan

REPO = Path(__file__).resolve().parents[2]
VCAN_CONFIG = REPO / "config" / "vcan.yaml"
REL_TOL = 0.10  # issue 4: metrics of the two-process run within 10 % of the in-process soft-HIL
MARKER_ID = 0x7EE  # candump sync frames (outside the DBC contract)
NUMERIC_METRICS = tuple(k for k in METRIC_KEYS if k not in ("law", "diverged"))


# --------------------------------------------------------------------------- helpers


def _need_tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        pytest.fail(f"{name} (can-utils) not found on PATH: apt-get install can-utils", pytrace=False)
    return path


def _in_vm() -> bool:
    return os.environ.get("VCAN_RUN_CONTEXT") == "vm"


def _launch_mode() -> str:
    mode = os.environ.get("BRDCT_VCAN_LAUNCH", "auto")
    if mode not in ("auto", "exec", "fork"):
        pytest.fail(f"BRDCT_VCAN_LAUNCH must be auto, exec or fork, got {mode!r}", pytrace=False)
    if mode == "auto":
        return "fork" if _in_vm() else "exec"
    return mode


def _cli_prefix() -> list[str]:
    exe = shutil.which("brdct-hil")
    return [exe] if exe else [sys.executable, "-m", "brdct_hil"]


def _fork_cli(argv: Sequence[str], stdout_path: Path, stderr_path: Path) -> int:
    """``brdct_hil.cli.main(argv)`` in a forked child (output to files); returns its pid."""
    from brdct_hil import cli

    for name in (*cli.SUBCOMMAND_MODULES, "brdct_hil.service", "sim_ecu.ecu"):
        importlib.import_module(name)  # once in this process: the children start without importing
    sys.stdout.flush()
    sys.stderr.flush()
    pid = os.fork()
    if pid:
        return pid
    rc = 70
    try:  # the child: never returns into pytest
        fo = os.open(stdout_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        fe = os.open(stderr_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        fi = os.open(os.devnull, os.O_RDONLY)
        os.dup2(fi, 0)
        os.dup2(fo, 1)
        os.dup2(fe, 2)
        sys.stdout = io.TextIOWrapper(io.FileIO(1, "w", closefd=False), line_buffering=True)
        sys.stderr = io.TextIOWrapper(io.FileIO(2, "w", closefd=False), line_buffering=True)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        os.chdir(REPO)
        from brdct_hil.cli import main

        rc = main(list(argv))
    except SystemExit as exc:
        rc = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except BaseException:  # noqa: BLE001 - report and exit the child
        traceback.print_exc()
        rc = 1
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(rc & 0xFF)


class Node:
    """One ``brdct-hil`` process (exec'd or forked); output in ``<out>/<name>.stdout/.stderr.txt``."""

    def __init__(self, name: str, argv: Sequence[str], out_dir: Path, mode: str) -> None:
        self.name, self.argv, self.mode = name, list(argv), mode
        self.stdout_path = out_dir / f"{name}.stdout.txt"
        self.stderr_path = out_dir / f"{name}.stderr.txt"
        self.returncode: int | None = None
        self.t_start = time.monotonic()
        self.t_end: float | None = None
        self._popen: subprocess.Popen[bytes] | None = None
        if mode == "exec":
            with self.stdout_path.open("wb") as fo, self.stderr_path.open("wb") as fe:
                self._popen = subprocess.Popen([*_cli_prefix(), *self.argv], cwd=REPO, stdin=subprocess.DEVNULL, stdout=fo, stderr=fe)
            self.pid = self._popen.pid
        else:
            self.pid = _fork_cli(self.argv, self.stdout_path, self.stderr_path)

    def poll(self) -> int | None:
        if self.returncode is None:
            if self._popen is not None:
                rc = self._popen.poll()
            else:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
                rc = None if pid == 0 else os.waitstatus_to_exitcode(status)
            if rc is not None:
                self.returncode = rc
                self.t_end = time.monotonic()
        return self.returncode

    def kill(self) -> None:
        if self.poll() is not None:
            return
        try:
            os.kill(self.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        if self._popen is not None:
            self._popen.wait()
        else:
            os.waitpid(self.pid, 0)
        self.returncode = -signal.SIGKILL
        self.t_end = time.monotonic()

    @property
    def wall_s(self) -> float | None:
        return None if self.t_end is None else self.t_end - self.t_start

    def tail(self, n: int = 15) -> str:
        parts = []
        for p in (self.stdout_path, self.stderr_path):
            try:
                lines = p.read_text(errors="replace").splitlines()[-n:]
            except OSError:
                lines = []
            parts.append(f"--- {p.name}:\n" + "\n".join(lines))
        return "\n".join(parts)


class Nodes:
    """The processes of one test: started, watched, and always killed at the end."""

    def __init__(self, out_dir: Path, mode: str) -> None:
        self.out_dir, self.mode = out_dir, mode
        self.nodes: dict[str, Node] = {}

    def start(self, name: str, argv: Sequence[str], mode: str | None = None) -> Node:
        node = Node(name, argv, self.out_dir, mode or self.mode)
        self.nodes[name] = node
        return node

    def check_alive(self, *names: str, ok: tuple[int, ...] = (0,)) -> None:
        """Fail at once when one of ``names`` (default all) exited with a code not in ``ok``
        (1: the run ended but the shift did not succeed, e.g. the safety layer tripped)."""
        for name in names or tuple(self.nodes):
            node = self.nodes[name]
            rc = node.poll()
            if rc is not None and rc not in ok:
                self.fail(f"brdct-hil {name} exited with {rc}")

    def wait(self, names: Sequence[str], timeout_s: float, what: str = "", ok: tuple[int, ...] = (0,)) -> None:
        deadline = time.monotonic() + timeout_s
        while any(self.nodes[n].poll() is None for n in names):
            self.check_alive(ok=ok)
            if time.monotonic() > deadline:
                self.fail(f"timed out after {timeout_s:.0f} s waiting for {', '.join(names)} {what}".rstrip())
            time.sleep(0.1)
        self.check_alive(ok=ok)

    def fail(self, why: str) -> None:
        self.kill_all()
        details = "\n".join(f"== {n} ({' '.join(node.argv[:1])}, rc {node.returncode}):\n{node.tail()}" for n, node in self.nodes.items())
        pytest.fail(f"{why}\n{details}", pytrace=False)

    def kill_all(self) -> None:
        for node in self.nodes.values():
            node.kill()

    def timings(self) -> dict[str, Any]:
        return {n: {"mode": node.mode, "wall_s": node.wall_s, "rc": node.returncode} for n, node in self.nodes.items()}


@contextmanager
def nodes_of(out_dir: Path, mode: str) -> Iterator[Nodes]:
    group = Nodes(out_dir, mode)
    try:
        yield group
    finally:
        group.kill_all()


def _session_out(tmp_path_factory: pytest.TempPathFactory, name: str) -> Path:
    root = os.environ.get("VCAN_RUN_OUT")
    if not root:
        return tmp_path_factory.mktemp(name)
    out = Path(root) / "tests" / name
    out.mkdir(parents=True, exist_ok=True)
    return out


@contextmanager
def workdir(out_dir: Path, name: str) -> Iterator[Path]:
    """A local folder for the nodes' outputs, copied into ``out_dir`` at the end (also on failure).

    In the VM ``out_dir`` is on the 9p share, mounted ``sync``: thousands of small writes there
    (run log, traces) cost tens of seconds, a bulk copy of the finished files about nothing. The
    VM's TMPDIR is a tmpfs. Without scripts/vcan-run, ``out_dir`` is already local: used as is.
    """
    if not os.environ.get("VCAN_RUN_OUT"):
        yield out_dir
        return
    work = Path(tempfile.mkdtemp(prefix=f"brdct-{name}-"))
    try:
        yield work
    finally:
        _publish(work, out_dir)


def _publish(work: Path, out_dir: Path, gzip_above: int = 128 * 1024) -> None:
    """Copy ``work`` into ``out_dir``; files above ``gzip_above`` bytes as ``<name>.gz`` (9p writes are
    slow: a few hundred kB/s; the logs and traces shrink 5-10x)."""
    import gzip

    for src in work.rglob("*"):
        if not src.is_file():
            continue
        dst = out_dir / src.relative_to(work)
        dst.parent.mkdir(parents=True, exist_ok=True)
        if src.stat().st_size > gzip_above:
            with src.open("rb") as fi, gzip.open(dst.with_name(dst.name + ".gz"), "wb", compresslevel=1) as fo:
                shutil.copyfileobj(fi, fo, 1 << 20)
        else:
            shutil.copyfile(src, dst)


def _node_config(out_dir: Path, channel: str, name: str = "node_config", **sections: dict[str, Any]) -> Path:
    """config/vcan.yaml itself when nothing changes, else a resolved copy with ``sections`` overridden."""
    if channel == load_node_config(VCAN_CONFIG).bus.channel and not sections:
        return VCAN_CONFIG
    data = node_config_to_mapping(load_node_config(VCAN_CONFIG))
    data["bus"]["channel"] = channel
    for sec, values in sections.items():
        data[sec].update(values)
    path = out_dir / f"{name}.yaml"
    path.write_text(f"# config/vcan.yaml with {sections or 'the channel'} overridden (paths resolved)\n"
                    + yaml.safe_dump(data, sort_keys=False), encoding="utf-8")  # fmt: skip
    return path


def _node_argv(cmd: str, config: Path, out: Path) -> list[str]:
    result = out / ("ecu_result.json" if cmd == "sim-ecu" else "ctrl_result.json")
    return [cmd, "--config", str(config), "--out", str(out), "--json-result", str(result)]


def _score(out: Path, config: Path, max_sensitivity_db: Any) -> dict[str, Any]:
    """metrics.json of a two-process run: the bench's truth joined with the controller's trace."""
    node = load_node_config(config)
    ctrl_cfg = load_controller(node.controller)
    if node.law is not None:
        ctrl_cfg = replace(ctrl_cfg, law=node.law)
    trace = join_traces(out / "ctrl_trace.csv", out / "ecu_truth.csv", ctrl_cfg, node.timing.mode)
    from brdct_hil.scenario import sensor_set_name
    from sim_ecu.plant_params import load_plant

    metrics = compute_metrics(trace.data, ctrl_cfg, ctrl_cfg.law, max_sensitivity_db=max_sensitivity_db,
                              sensor_set=sensor_set_name(load_plant(node.plant)))  # the label softhil gives it
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n", encoding="utf-8")
    return metrics


def _compare(metrics: dict[str, Any], ref: dict[str, Any]) -> dict[str, Any]:
    """Per metric: both values, relative difference, within REL_TOL."""
    rows: dict[str, Any] = {}
    for key in METRIC_KEYS:
        a, b = metrics.get(key), ref.get(key)
        if key in NUMERIC_METRICS and isinstance(a, (int, float)) and isinstance(b, (int, float)):
            rel = abs(a - b) / abs(b) if b else (0.0 if a == b else math.inf)
            rows[key] = {"value": a, "reference": b, "rel_diff": rel, "ok": abs(a - b) <= REL_TOL * abs(b) + 1e-12}
        else:
            rows[key] = {"value": a, "reference": b, "rel_diff": None, "ok": a == b}
    return rows


def _assert_metrics_match(metrics: dict[str, Any], ref: dict[str, Any], out: Path) -> None:
    rows = _compare(metrics, ref)
    (out / "metrics_vs_in_process.json").write_text(json.dumps(rows, indent=2) + "\n", encoding="utf-8")
    bad = {k: r for k, r in rows.items() if not r["ok"]}
    assert not bad, f"metrics differ from the in-process soft-HIL by more than {REL_TOL:.0%}: {bad}"
    assert metrics["diverged"] is False


def _read_trace(path: Path) -> list[dict[str, float]]:
    import csv

    with path.open(newline="", encoding="utf-8") as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def _phases_before_abort(rows: list[dict[str, float]]) -> list[int]:
    """Distinct shift phases in trace order, up to (and including) the first ABORTED."""
    seen: list[int] = []
    for r in rows:
        p = int(r["phase"])
        if not seen or seen[-1] != p:
            seen.append(p)
        if p == Phase.ABORTED:
            break
    return seen


def _frame_text(frame_id: int, data: bytes) -> str:
    return f"{frame_id:03X}#{data.hex().upper()}"


def _cansend(channel: str, frame_id: int, data: bytes, timeout_s: float) -> str:
    text = _frame_text(frame_id, data)
    subprocess.run([_need_tool("cansend"), channel, text], check=True, timeout=timeout_s)
    return text


def _wait_frame(bus: can.BusABC, frame_id: int, timeout_s: float, nodes: Nodes, what: str) -> can.Message:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = bus.recv(timeout=0.5)
        if msg is not None and msg.arbitration_id == frame_id and not msg.is_extended_id:
            return msg
        nodes.check_alive()
    nodes.fail(f"no {what} (ID 0x{frame_id:X}) on the bus within {timeout_s:.0f} s")
    raise AssertionError  # unreachable


def _write_json(path: Path, doc: Any) -> None:
    path.write_text(json.dumps(doc, indent=2, default=str) + "\n", encoding="utf-8")


class Candump:
    """``candump -L CHANNEL`` into a log file; start/end confirmed with marker frames."""

    def __init__(self, channel: str, log_path: Path, slowdown: float) -> None:
        self.channel, self.log_path, self.slowdown = channel, log_path, slowdown
        self.proc: subprocess.Popen[bytes] | None = None
        self.markers = 0
        self._stopped = False

    def _sync(self, bus: can.BusABC, tag: bytes) -> None:
        needle = _frame_text(MARKER_ID, tag)
        deadline = time.monotonic() + 10.0 * self.slowdown
        while time.monotonic() < deadline:
            bus.send(can.Message(arbitration_id=MARKER_ID, is_extended_id=False, data=tag))
            self.markers += 1
            time.sleep(0.1)
            if self.log_path.exists() and needle in self.log_path.read_text():
                return
        pytest.fail(f"candump: marker {needle} never showed up in {self.log_path}", pytrace=False)

    def start(self, bus: can.BusABC) -> None:
        self._file = self.log_path.open("wb")
        self.proc = subprocess.Popen([_need_tool("candump"), "-L", self.channel], stdout=self._file, stderr=subprocess.PIPE)
        self._sync(bus, b"start")

    def stop(self, bus: can.BusABC | None) -> None:
        if self.proc is None or self._stopped:
            return
        self._stopped = True
        try:
            if bus is not None and self.proc.poll() is None:
                self._sync(bus, b"end")
        finally:
            if self.proc.poll() is None:
                self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.communicate()
            self._file.close()


# --------------------------------------------------------------------------- 0: echo filter


#: Set by test_echo_filter_keeps_frames_of_other_local_nodes when it fails: every two-node test
#: below then fails at once with that reason instead of waiting out the start-up time-outs.
_BLOCKED: list[str] = []


def _not_blocked() -> None:
    if _BLOCKED:
        pytest.fail(f"blocked: {_BLOCKED[0]}", pytrace=False)


def test_echo_filter_keeps_frames_of_other_local_nodes(can_bus, vcan_channel, vcan_slowdown):
    """Both nodes' EchoFilter must pass a frame another socket on this host sent.

    python-can's socketcan marks every frame created on the local host (any socket: another
    process, cansend) with ``is_rx=False`` (MSG_DONTROUTE); only MSG_CONFIRM would tell a
    socket's own echo, and python-can does not expose it. A filter that takes ``is_rx=False``
    for "my own echo" drops all traffic between two processes on vcan0 (and a local operator
    console on can0): the bench never sees the heartbeat, the controller never a sensor frame.
    """
    from brdct_hil.bus.interfaces import EchoFilter, echoes_own_frames

    node = load_node_config(VCAN_CONFIG)
    tx, rx = can_bus(), can_bus()
    tx.send(can.Message(arbitration_id=0x190, is_extended_id=False, data=bytes(8)))
    msg = rx.recv(timeout=2.0 * vcan_slowdown)
    assert msg is not None
    filt = EchoFilter(echoes_own_frames(node.bus))
    if filt.is_echo(msg):
        _BLOCKED.append(
            f"brdct_hil.bus.interfaces.EchoFilter.is_echo() drops a frame another local socket sent on "
            f"{vcan_channel} (python-can socketcan: is_rx={msg.is_rx}, EchoFilter active={filt.active}): "
            "the controller and the bench ECU as two processes on one host never hear each other"
        )
        pytest.fail(_BLOCKED[0], pytrace=False)


# --------------------------------------------------------------------------- fixtures


_REFERENCE: dict[str, Any] = {}


def _reference(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The in-process soft-HIL with config/vcan.yaml on python-can's virtual bus (computed once)."""
    if not _REFERENCE:
        out = _session_out(tmp_path_factory, "in_process_softhil")
        t0 = time.monotonic()
        with workdir(out, "in_process") as work:
            res = run_softhil(load_node_config(VCAN_CONFIG), work, interface="virtual", plot=False)
            wall = time.monotonic() - t0
            _write_json(work / "timings.json", {"in_process_softhil_s": wall})
        assert res.metrics["diverged"] is False, res.metrics
        _REFERENCE.update(metrics=res.metrics, ctrl=res.controller, ecu=res.ecu, out=out, wall_s=wall)
    return _REFERENCE


@pytest.fixture(scope="module")
def in_process(tmp_path_factory: pytest.TempPathFactory, vcan_channel: str) -> dict[str, Any]:
    """The reference: the same config (vcan.yaml), in one process on python-can's virtual bus."""
    _not_blocked()
    return _reference(tmp_path_factory)


@pytest.fixture(scope="module")
def two_process_shift(tmp_path_factory: pytest.TempPathFactory, vcan_channel: str, vcan_slowdown: float) -> Iterator[dict[str, Any]]:
    """`brdct-hil sim-ecu` + `brdct-hil run` (exec'd) on vcan0, with `candump -L` recording the bus.

    While the two fresh interpreters import (the longest part in the VM), this process computes
    the in-process reference, so the two overlap.
    """
    _not_blocked()
    out = _session_out(tmp_path_factory, "two_process_shift")
    with workdir(out, "two_process") as work:
        config = _node_config(work, vcan_channel)
        dump = Candump(vcan_channel, work / "candump.log", vcan_slowdown)
        t0 = time.monotonic()
        bus = can.Bus(interface="socketcan", channel=vcan_channel)
        try:
            dump.start(bus)
            with nodes_of(work, "exec") as nodes:  # the contract: the two console scripts
                nodes.start("sim-ecu", _node_argv("sim-ecu", config, work))
                nodes.start("run", _node_argv("run", config, work))
                t_ref = time.monotonic()
                _reference(tmp_path_factory)
                t_ref = time.monotonic() - t_ref
                nodes.wait(["sim-ecu", "run"], 90.0 * vcan_slowdown)
                timings = nodes.timings()
            dump.stop(bus)
        finally:
            try:
                dump.stop(None)
            finally:
                bus.shutdown()
        timings["in_process_reference_meanwhile_s"] = t_ref
        timings["total_s"] = time.monotonic() - t0
        _write_json(work / "timings.json", timings)
        yield {
            "out": out,
            "work": work,
            "config": config,
            "candump": work / "candump.log",
            "markers": dump.markers,
            "ctrl": json.loads((work / "ctrl_result.json").read_text()),
            "ecu": json.loads((work / "ecu_result.json").read_text()),
            "timings": timings,
        }


@pytest.fixture
def vcan_work_dir(vcan_out_dir: Path, request: pytest.FixtureRequest) -> Iterator[Path]:
    """This test's local output folder, copied into ``vcan_out_dir`` at teardown (see :func:`workdir`)."""
    with workdir(vcan_out_dir, request.node.name[:40]) as work:
        yield work


# --------------------------------------------------------------------------- 1: two processes


def test_two_process_shift_matches_in_process(two_process_shift, in_process):
    """sim-ecu and run as two OS processes on socketcan/vcan0: same metrics as in one process."""
    run = two_process_shift
    ctrl, ecu = run["ctrl"], run["ecu"]
    assert ctrl["end_reason"] == "supervisor stop", ctrl
    assert ecu["end_reason"] == "scenario complete" and ecu["state"] == "normal", ecu
    assert ecu["safe_reason"] is None
    assert ctrl["cycles"] == ecu["cycles"] == in_process["ecu"]["cycles"]
    assert ctrl["armed_cycles"] == in_process["ctrl"]["armed_cycles"]
    msgs = ctrl["rx_stats"]["messages"]
    for name in ("BENCH_SPEED", "BENCH_ACTUATOR", "BENCH_TORQUE"):
        assert msgs[name]["ok"] == msgs[name]["received"] == ecu["cycles"], (name, msgs[name])
    metrics = _score(run["work"], run["config"], in_process["metrics"]["max_sensitivity_db"])
    _assert_metrics_match(metrics, in_process["metrics"], run["work"])


# --------------------------------------------------------------------------- 2: candump log


def test_candump_log_decodes_with_dbc(two_process_shift, vcan_channel):
    """Every frame candump recorded decodes with the DBC (CRC valid), and the log holds exactly
    the frames the controller logged itself (nothing lost on either side)."""
    log = two_process_shift["candump"]
    codec = BusCodec(default_dbc_path())
    frames = list(can.CanutilsLogReader(log))
    body = [m for m in frames if m.arbitration_id != MARKER_ID]
    assert len(frames) - len(body) >= 2  # start and end markers
    assert all(m.channel == vcan_channel and not m.is_extended_id and not m.is_fd for m in body)
    # Timestamps are not checked for order: candump takes them from the kernel per frame, and
    # under the VM's emulated clock they were seen to step back (CI run 6). Frame order is
    # checked below through the gap-free E2E counters instead.
    statuses: collections.Counter[tuple[str | None, str]] = collections.Counter()
    counters: dict[str, list[int]] = collections.defaultdict(list)
    for m in body:
        dec = codec.decode(m.arbitration_id, m.data)
        statuses[(dec.name, dec.status.value)] += 1
        if dec.status is FrameStatus.OK and dec.name is not None:
            counters[dec.name].append(dec.counter)  # type: ignore[arg-type]
    _write_json(two_process_shift["work"] / "candump_decode.json", {f"{n} {s}": c for (n, s), c in sorted(statuses.items(), key=str)})
    not_ok = {k: v for k, v in statuses.items() if k[1] != FrameStatus.OK.value}
    assert not not_ok, f"frames in {log} that do not decode OK: {not_ok}"
    assert set(counters) == set(codec.names), f"frames missing from the log: {set(codec.names) - set(counters)}"
    n = {name: len(c) for name, c in counters.items()}
    cycles = two_process_shift["ecu"]["cycles"]
    assert n["BENCH_SPEED"] == n["BENCH_ACTUATOR"] == n["BENCH_TORQUE"] == cycles
    assert n["BENCH_STATUS"] == cycles // 10
    assert n["CTRL_CMD"] == cycles + 1  # one reply per cycle + the final safe command
    # lockstep: sensor set k carries counter k mod 16, without a gap
    assert counters["BENCH_SPEED"] == [counter_of(k) for k in range(cycles)]
    # the controller's own run log (python-can CanutilsLogWriter) has the very same frames
    own_log = two_process_shift["work"] / "runlog.log"
    own = collections.Counter((m.arbitration_id, bytes(m.data)) for m in can.CanutilsLogReader(own_log))
    dumped = collections.Counter((m.arbitration_id, bytes(m.data)) for m in body)
    assert own == dumped, f"candump and the controller's run log differ: only candump {dumped - own}, only run log {own - dumped}"


def test_candump_log_replay(two_process_shift, vcan_slowdown):
    """`brdct-hil replay` reads the candump log (written by no code of ours) and its controller
    re-run reproduces the recorded CTRL_CMD frames."""
    run = two_process_shift
    out = run["work"] / "replay"
    out.mkdir(exist_ok=True)
    argv = ["replay", str(run["candump"]), "--format", "log", "--config", str(run["config"]), "--out", str(out), "--no-plots", "--json"]
    with nodes_of(out, _launch_mode()) as nodes:
        nodes.start("replay", argv)
        nodes.wait(["replay"], 60.0 * vcan_slowdown)
        _write_json(out / "timings.json", nodes.timings())
    summary = json.loads((out / "replay_summary.json").read_text())
    assert summary["complete"] is True and summary["error"] is None, summary.get("problems")
    n_frames = sum(1 for _ in can.CanutilsLogReader(run["candump"]))
    assert summary["frames"] == n_frames
    assert summary["rejected"] == {"unknown_id": n_frames - summary["decoded"]}
    assert summary["unknown_ids"] == {f"0x{MARKER_ID:X}": n_frames - summary["decoded"]}
    assert summary["messages"]["CTRL_CMD"]["count"] == run["ecu"]["cycles"] + 1
    assert summary["messages"]["BENCH_SPEED"]["crc_failures"] == 0
    assert summary["command_max_abs_diff"] is not None
    assert all(v == 0.0 for v in summary["command_max_abs_diff"].values()), summary["command_max_abs_diff"]
    assert summary["first_divergence_s"] is None


# --------------------------------------------------------------------------- 3: cansend


class CansendSupervisor:
    """The test supervisor as can-utils: SUPERVISOR_REQ frames built with ``BusCodec.encode``
    (rolling counter + CRC) and sent with the ``cansend`` CLI, once or cyclically.

    The DBC makes SUPERVISOR_REQ cyclic (100 ms) and the controller's RX checks time it out
    (``rx.timeout_factor`` cycles, judged in simulated time in lockstep), so while the shift
    runs the request is repeated every ``period_s`` of wall time: 0.05 s natively (a lockstep
    cycle takes at least ~0.3 ms there, so that is under 0.2 s simulated), 1.5 s in the TCG VM
    (a cycle takes ~13-25 ms there: about 0.1 s simulated; each cansend start costs ~0.2 s of
    the VM's CPU); both far below the 1 s time-out.
    """

    def __init__(self, channel: str, codec: BusCodec, timeout_s: float, period_s: float = 0.1) -> None:
        self.channel, self.codec, self.timeout_s, self.period_s = channel, codec, timeout_s, period_s
        self.frame_id = codec.frame_id("SUPERVISOR_REQ")
        self.counter = 0
        self.sent: list[tuple[float, str, str]] = []  # (monotonic, frame, what)
        self._cyclic: dict[str, float] | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.errors: list[str] = []

    @staticmethod
    def request(mode: int, shift: int = ShiftRequest.NONE, reset: int = 0) -> dict[str, float]:
        return {"ShiftRequest": shift, "ModeRequest": mode, "ResetRequest": reset}

    def send(self, signals: dict[str, float], *, corrupt_crc: bool = False, what: str = "") -> bytes:
        with self._lock:  # one counter sequence, +1 per transmission (also for the corrupted one)
            data = bytearray(self.codec.encode("SUPERVISOR_REQ", signals, self.counter))
            self.counter = next_counter(self.counter)
            if corrupt_crc:
                data[-1] ^= 0x5A
            text = _cansend(self.channel, self.frame_id, bytes(data), self.timeout_s)
            self.sent.append((time.monotonic(), text, what or ("bad-crc" if corrupt_crc else "ok")))
        return bytes(data)

    def start_cyclic(self, signals: dict[str, float]) -> None:
        self._cyclic = signals
        self._thread = threading.Thread(target=self._loop, name="cansend-supervisor", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.wait(self.period_s):
            try:
                self.send(self._cyclic, what="cyclic")  # type: ignore[arg-type]
            except Exception as exc:  # noqa: BLE001 - reported by the test
                self.errors.append(repr(exc))
                return

    def stop_cyclic(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=self.timeout_s)


def test_cansend_shift_request_and_bad_crc(vcan_channel, vcan_work_dir, vcan_slowdown, in_process):
    """The ECU's supervisor off, cansend plays it: a SUPERVISOR_REQ run + up-shift (valid counter
    and CRC) arms the controller and starts the shift; a SUPERVISOR_REQ stop with a bad CRC right
    after it is rejected and counted (the shift goes on); the request is then repeated cyclically,
    and a valid stop after the bench finished ends the controller."""
    out = vcan_work_dir
    codec = BusCodec(default_dbc_path())
    req_id = codec.frame_id("SUPERVISOR_REQ")
    status_id = codec.frame_id("CTRL_STATUS")
    sup = CansendSupervisor(vcan_channel, codec, timeout_s=10.0 * vcan_slowdown, period_s=0.05 if vcan_slowdown == 1 else 0.15 * vcan_slowdown)
    run_req = sup.request(ModeRequest.RUN, ShiftRequest.UPSHIFT_1_2)
    stop_req = sup.request(ModeRequest.STOP)
    config = _node_config(out, vcan_channel, "cansend_config", ecu={"supervisor": False})
    t0 = time.monotonic()
    watch = can.Bus(interface="socketcan", channel=vcan_channel,
                    can_filters=[{"can_id": status_id, "can_mask": 0x7FF, "extended": False}])  # fmt: skip
    try:
        with nodes_of(out, _launch_mode()) as nodes:
            nodes.start("run", _node_argv("run", config, out))
            hb = _wait_frame(watch, status_id, 60.0 * vcan_slowdown, nodes, "controller heartbeat (CTRL_STATUS)")
            hb_dec = codec.decode(status_id, hb.data)
            assert hb_dec.status is FrameStatus.OK and hb_dec.signals["Armed"] == 0  # idle until asked to run
            good = sup.send(run_req, what="run + upshift_1_2")
            bad = sup.send(stop_req, corrupt_crc=True, what="stop with a bad CRC")
            assert codec.decode(req_id, good).status is FrameStatus.OK
            assert codec.decode(req_id, bad).status is FrameStatus.BAD_CRC
            sup.start_cyclic(run_req)
            try:
                nodes.start("sim-ecu", _node_argv("sim-ecu", config, out))
                nodes.wait(["sim-ecu"], 60.0 * vcan_slowdown, "(the shift)")
            finally:
                sup.stop_cyclic()
            assert not sup.errors, sup.errors
            assert nodes.nodes["run"].poll() is None, "the controller ended before the valid stop request"
            sup.send(stop_req, what="stop")
            nodes.wait(["run"], 30.0 * vcan_slowdown, "after the cansend stop request")
            timings = nodes.timings()
    finally:
        sup.stop_cyclic()
        watch.shutdown()
    timings["total_s"] = time.monotonic() - t0
    timings["cansend"] = [(round(t - t0, 3), text, what) for t, text, what in sup.sent]
    _write_json(out / "timings.json", timings)
    n_sent = len(sup.sent)

    ctrl = json.loads((out / "ctrl_result.json").read_text())
    ecu = json.loads((out / "ecu_result.json").read_text())
    stats = json.loads((out / "rx_stats.json").read_text())
    req = stats["messages"]["SUPERVISOR_REQ"]
    # rejected and counted: the bad-CRC stop (one lost counter value for the E2E check)
    assert req["bad_crc"] >= 1, req
    assert (req["received"], req["ok"], req["bad_crc"], req["bad_counter"]) == (n_sent, n_sent - 1, 1, 0), req
    # ... and not obeyed: the bench ran its whole scenario with the controller armed
    assert ecu["end_reason"] == "scenario complete" and ecu["state"] == "normal", ecu
    assert ctrl["end_reason"] == "supervisor stop", ctrl  # the valid stop, sent after the bench finished
    assert ctrl["cycles"] == ecu["cycles"] == in_process["ecu"]["cycles"]
    assert ctrl["armed_cycles"] == in_process["ctrl"]["armed_cycles"]  # armed as early as with the ECU's supervisor
    # reacted to the request: armed and shifted (first gear -> ... -> second gear)
    rows = _read_trace(out / "ctrl_trace.csv")
    assert any(r["armed"] == 1.0 for r in rows)
    phases = _phases_before_abort(rows)
    assert phases[:5] == [Phase.FIRST_GEAR, Phase.TORQUE_PHASE, Phase.INERTIA_PHASE, Phase.LOCKUP, Phase.SECOND_GEAR], phases
    # the cansend request is the default scenario's request: the same shift as in one process
    metrics = _score(out, config, in_process["metrics"]["max_sensitivity_db"])
    _assert_metrics_match(metrics, in_process["metrics"], out)


# --------------------------------------------------------------------------- 4: cangen flood


def test_cangen_flood_during_shift(vcan_channel, vcan_work_dir, vcan_slowdown, in_process):
    """cangen floods random standard IDs (random DLC and data, 1 ms gap) for the whole shift."""
    _cangen_flood_shift(vcan_work_dir, vcan_channel, vcan_slowdown, in_process)


def test_cangen_flood_campaign(vcan_channel, vcan_out_dir, vcan_slowdown, in_process):
    """A flood of foreign IDs, ``BRDCT_VCAN_FLOOD_RUNS`` times (opt-in: ``BRDCT_VCAN_FLOOD_RUNS=10
    scripts/vcan-run python -m pytest -m vcan tests/vcan -k campaign``; not part of CI's vcan stage).
    Every shift must complete and none abort; ``flood_campaign.json`` in the test's output folder
    has each run's figures. The IDs are random 29-bit ones (``cangen -e``): foreign by construction
    for the 11-bit contract. (The random 11-bit flood of :func:`test_cangen_flood_during_shift`
    also hits the contract's own 7 IDs, one frame in ~290: an ID collision. In the VM's lockstep,
    18x slower than real time, those hit SUPERVISOR_REQ almost as often as its own 10 Hz frame and
    fill its bad-frame window: measured, the first campaign run tripped so at 1.62 s.)"""
    runs = int(os.environ.get("BRDCT_VCAN_FLOOD_RUNS", "0"))
    if runs <= 0:
        pytest.skip("opt-in: set BRDCT_VCAN_FLOOD_RUNS=N to repeat the cangen flood N times")
    results = []
    for i in range(runs):
        with workdir(vcan_out_dir / f"run{i:02d}", f"flood{i}") as work:
            t0 = time.monotonic()
            summary = _cangen_flood_shift(work, vcan_channel, vcan_slowdown, in_process, extended=True)
            summary["wall_s"] = time.monotonic() - t0
        results.append(summary)
        _write_json(vcan_out_dir / "flood_campaign.json", {"runs": results, "aborted": sum(r["aborted"] for r in results)})
    aborted = [i for i, r in enumerate(results) if r["aborted"]]
    assert not aborted, f"runs {aborted} of {runs} aborted under the flood: see flood_campaign.json"


def _stop_generator(gen: subprocess.Popen[bytes] | None) -> None:
    """Stop a traffic generator: SIGINT first (cangen prints its summary), killed after 10 s."""
    if gen is None or gen.poll() is not None:
        return
    gen.send_signal(signal.SIGINT)
    try:
        gen.wait(timeout=10)
    except subprocess.TimeoutExpired:
        gen.kill()
        gen.wait()


def _cangen_flood_shift(out: Path, vcan_channel: str, vcan_slowdown: float, in_process: dict[str, Any],
                        extended: bool = False) -> dict[str, Any]:
    """One two-process shift under a cangen flood of random standard (``extended``: 29-bit) IDs; asserts
    what the flood test asserts and returns its figures (``aborted``: the safety layer tripped, reported)."""
    cangen = _need_tool("cangen")
    # the bench's run log: which frames on the contract's IDs the bench sent (the rest came from the flood)
    config = _node_config(out, vcan_channel, ecu={"runlog": True})
    codec = BusCodec(default_dbc_path())
    # bounded: at most 1 frame/ms and at most this many frames, stopped when the shift ends
    max_frames = int(600 * 1000 * vcan_slowdown / 10)
    gen_cmd = [cangen, vcan_channel, "-g", "1", "-I", "r", "-L", "r", "-D", "r", "-n", str(max_frames), *(["-e"] if extended else [])]
    t0 = time.monotonic()
    gen_log = (out / "cangen.stderr.txt").open("wb")
    gen = subprocess.Popen(gen_cmd, stdout=subprocess.DEVNULL, stderr=gen_log)
    try:
        time.sleep(0.5)
        assert gen.poll() is None, f"cangen exited at once: {(out / 'cangen.stderr.txt').read_text()}"
        with nodes_of(out, _launch_mode()) as nodes:
            nodes.start("sim-ecu", _node_argv("sim-ecu", config, out))
            nodes.start("run", _node_argv("run", config, out))
            nodes.wait(["sim-ecu", "run"], 90.0 * vcan_slowdown, "(shift under a cangen flood)", ok=(0, 1))  # 1: a trip, checked below
            timings = nodes.timings()
        flood_alive = gen.poll() is None
    finally:
        _stop_generator(gen)
        gen_log.close()
    timings["total_s"] = time.monotonic() - t0
    timings["cangen"] = " ".join(gen_cmd)
    _write_json(out / "timings.json", timings)
    assert flood_alive, "cangen stopped before the shift ended (raise its -n bound)"

    ctrl = json.loads((out / "ctrl_result.json").read_text())
    ecu = json.loads((out / "ecu_result.json").read_text())
    stats = json.loads((out / "rx_stats.json").read_text())
    ecu_stats = json.loads((out / "ecu_rx_stats.json").read_text())
    # the flood reached the controller during the shift and is reported as unknown IDs
    unknown = stats["unknown_ids"]
    contract_ids = {codec.frame_id(n) for n in codec.names}
    assert all(int(k, 16) not in contract_ids for k in unknown)
    flood_frames = sum(unknown.values())
    during = _unknown_during_shift(out / "runlog.log", codec)
    summary = {
        "unknown_frames": flood_frames, "unknown_ids": len(unknown), "unknown_frames_during_shift": during,
        "ecu_unknown_frames": sum(ecu_stats["unknown_ids"].values()),
        "bad_crc_on_contract_ids": {n: s["bad_crc"] for n, s in stats["messages"].items() if s["bad_crc"]},
        "bad_dlc_on_contract_ids": {n: s["bad_dlc"] for n, s in stats["messages"].items() if s["bad_dlc"]},
        "ctrl": {k: ctrl[k] for k in ("end_reason", "cycles", "armed_cycles", "phase", "fault_bits")},
        "ecu": {k: ecu[k] for k in ("end_reason", "cycles", "state", "safe_reason")},
        # sensor frames the bench sent that never reached the controller (its socket's receive
        # queue overflowed while the process was descheduled: seen in the loaded TCG VM)
        # (the flood's own frames on these IDs fail the DLC or CRC check and are not counted)
        "sensor_frames_not_received": {
            n: ecu["cycles"] - (m["received"] - m["bad_crc"] - m["bad_dlc"])
            for n in contract.SENSOR_SET if (m := stats["messages"][n])
        },
    }  # fmt: skip
    rows = _read_trace(out / "ctrl_trace.csv")
    phases = _phases_before_abort(rows)
    summary["aborted"] = Phase.ABORTED in phases
    forged = _forged_frames(out, codec)
    summary["forged_frames_passing_crc"] = {n: len(v) for n, v in forged.items() if v}
    _write_json(out / "flood_summary.json", summary)
    assert len(unknown) >= 20 and during >= 100, summary
    # no foreign frame reached the core: every armed cycle's PS speed is a value the bench sent
    bench_ps = {round(codec.decode(codec.frame_id("BENCH_SPEED"), d).signals["PsSpeed"], 6)
                for d in _bench_sent(out, codec)[codec.frame_id("BENCH_SPEED")]}  # fmt: skip
    foreign = [r for r in rows if r["armed"] == 1.0 and round(r["m_w_ps_rad_s"], 6) not in bench_ps]
    assert not foreign, (foreign[:3], summary)
    assert sum(ecu_stats["unknown_ids"].values()) >= 100, summary
    if ctrl["end_reason"].startswith("lockstep: sensor set of cycle"):
        # The random 11-bit IDs hit the contract's own 7 (one frame in ~290): a colliding frame that takes a set
        # frame's counter makes the genuine one fail E2E, or the loaded VM's socket overflows -- the set is lost
        # and lockstep cannot go on. Detected after lockstep_reply_s and reported with its cause (never a wait
        # for as long as the flood lasts: a controller killed after 15 min in CI once), the bench goes safe.
        assert "lost; cause: " in ctrl["end_reason"] and ctrl["fault_bits"] & FaultBit.RX_TIMEOUT, ctrl
        assert timings["run"]["rc"] == 1, timings
        # the bench, without the CTRL_CMD it waits for, goes to its own safe state: on the missing command, or on the
        # controller's heartbeat if that timeout comes first (the controller ended after lockstep_reply_s)
        assert ecu["safe_reason"].startswith(("no CTRL_CMD for cycle", "controller heartbeat lost")), (timings, ecu)
        summary["lost_set"] = ctrl["end_reason"]
        summary["aborted"] = True
        _write_json(out / "flood_summary.json", summary)
        return summary
    # the controller kept working: it survived the flood and ended normally on the stop request
    assert ctrl["end_reason"] == "supervisor stop", ctrl
    assert ecu["end_reason"] == "scenario complete" and ecu["cycles"] == in_process["ecu"]["cycles"], ecu
    rc = {n: timings[n]["rc"] for n in ("run", "sim-ecu")}
    if Phase.ABORTED in phases:  # the safety layer tripped (as designed): the abort must be reported
        _assert_flood_trip_reported(out, rows, ctrl, stats, codec, ecu, ecu_stats, forged)
        assert rc["run"] == 1 and rc["sim-ecu"] == (0 if ecu["state"] == "normal" else 1), rc  # the exit codes say so too
        # After the trip the controller only commands safe values. Frames the flood made its socket
        # drop (receive queue full while the process stalled) leave lockstep sets incomplete; the
        # bench then waits lockstep_reply_s and goes to its own safe state: also as designed.
        if ecu["state"] != "normal":
            assert ecu["safe_reason"].startswith(("no CTRL_CMD for cycle", "controller heartbeat lost")), ecu
        return summary
    assert ctrl["cycles"] == ecu["cycles"], (ctrl, ecu)
    assert ecu["state"] == "normal", ecu
    assert rc == {"run": 0, "sim-ecu": 0}, rc
    assert phases[:5] == [Phase.FIRST_GEAR, Phase.TORQUE_PHASE, Phase.INERTIA_PHASE, Phase.LOCKUP, Phase.SECOND_GEAR], phases
    assert ctrl["armed_cycles"] == in_process["ctrl"]["armed_cycles"]
    metrics = _score(out, config, in_process["metrics"]["max_sensitivity_db"])
    _assert_metrics_match(metrics, in_process["metrics"], out)
    summary["metrics"] = {k: metrics.get(k) for k in ("rms_slip_error_rad_s", "rms_drive_torque_error_nm", "locked_up")}
    return summary


def _wait_armed_cycles(bus: can.BusABC, codec: BusCodec, cycles: int, timeout_s: float, nodes: Nodes) -> None:
    """Block until ``cycles`` CTRL_CMD frames in CtrlMode lockstep (armed) were on the bus."""
    cmd_id = codec.frame_id("CTRL_CMD")
    seen = 0
    deadline = time.monotonic() + timeout_s
    while seen < cycles:
        if time.monotonic() > deadline:
            nodes.fail(f"only {seen} of {cycles} armed CTRL_CMD frames within {timeout_s:.0f} s")
        msg = bus.recv(timeout=0.5)
        if msg is None:
            nodes.check_alive()
            continue
        if msg.arbitration_id == cmd_id and not msg.is_extended_id:
            dec = codec.decode(cmd_id, msg.data)
            if dec.status is FrameStatus.OK and int(dec.signals["CtrlMode"]) == CtrlMode.LOCKSTEP:
                seen += 1


def test_id_collision_flood_is_a_bus_fault(vcan_channel, vcan_work_dir, vcan_slowdown, can_bus):
    """A foreign node floods random payloads on BENCH_SPEED's own ID (an ID collision) during the shift:
    a bus fault. The controller trips for an E2E reason within its bound, reports it, ends in the safe
    state, and no foreign frame reaches the core: every armed cycle's measured PS speed is one the bench
    sent (its own run log), although CRC8 alone lets about 1 flood frame in 256 through."""
    out = vcan_work_dir
    cangen = _need_tool("cangen")
    config = _node_config(out, vcan_channel, "node_config_collision", ecu={"runlog": True})
    codec = BusCodec(default_dbc_path())
    target = codec.frame_id("BENCH_SPEED")
    watch = can_bus(can_filters=[{"can_id": codec.frame_id("CTRL_CMD"), "can_mask": 0x7FF, "extended": False}])
    max_frames = int(300 * 1000 * vcan_slowdown / 10)
    gen_cmd = [cangen, vcan_channel, "-g", "1", "-I", f"{target:03X}", "-L", "8", "-D", "r", "-n", str(max_frames)]
    gen = None
    t0 = time.monotonic()
    gen_log = (out / "cangen.stderr.txt").open("wb")
    try:
        with nodes_of(out, _launch_mode()) as nodes:
            nodes.start("sim-ecu", _node_argv("sim-ecu", config, out))
            nodes.start("run", _node_argv("run", config, out))
            _wait_armed_cycles(watch, codec, 300, 120.0 * vcan_slowdown, nodes)  # into the shift sequence
            gen = subprocess.Popen(gen_cmd, stdout=subprocess.DEVNULL, stderr=gen_log)
            nodes.wait(["sim-ecu", "run"], 90.0 * vcan_slowdown, "(shift under an ID-collision flood)", ok=(0, 1))
            timings = nodes.timings()
    finally:
        _stop_generator(gen)
        gen_log.close()
    timings["total_s"] = time.monotonic() - t0
    _write_json(out / "timings.json", timings)

    ctrl = json.loads((out / "ctrl_result.json").read_text())
    stats = json.loads((out / "rx_stats.json").read_text())
    safety = stats["safety"]
    sent = _bench_sent(out, codec)[target]
    assert len(sent) > 300, len(sent)
    # the controller's log: the flood's frames on the collided ID, and which of them passed the CRC
    cmd_id = codec.frame_id("CTRL_CMD")
    k = first_flood_k = None
    flood = crc_ok = 0
    for m in can.CanutilsLogReader(out / "runlog.log"):
        if m.arbitration_id == cmd_id and not m.is_rx:
            k = (k or 0) + 1
        elif m.arbitration_id == target and m.is_rx and bytes(m.data) not in sent:
            flood += 1
            first_flood_k = k if first_flood_k is None else first_flood_k
            crc_ok += codec.decode(target, bytes(m.data)).status is FrameStatus.OK
    trip = next((t for t in safety["transitions"] if t["to"] == "fault"), None)
    dt = 1e-3
    summary = {
        "flood_frames_seen": flood, "flood_frames_crc_ok": crc_ok, "bench_frames_sent": len(sent),
        "first_flood_cycle": first_flood_k, "trip": trip, "state": safety["state"],
        "first_fault": safety["first_fault"], "ctrl": {k2: ctrl[k2] for k2 in ("end_reason", "phase", "fault_bits")},
        "bench_speed": stats["messages"]["BENCH_SPEED"],
    }
    _write_json(out / "collision_summary.json", summary)
    assert flood >= 20 and trip is not None, summary
    bits = FaultBit(trip["bits"])
    # an E2E reason on the collided frame; or the bench's own safe state in the same cycle, with the
    # collided frame's bad-frame window in the reason: a flood frame that passed CRC8 with a counter
    # 1-2 ahead was accepted, the bench's genuine frame then failed the counter check, that lockstep
    # set never completed and the bench left after timeouts.lockstep_reply_s (seen in one VM run)
    # (or the controller's own lost-set detector first: "received but refused by the E2E checks")
    e2e = bits & (FaultBit.RX_CRC | FaultBit.RX_COUNTER | FaultBit.RX_DLC_OR_UNKNOWN)
    assert (e2e or (bits & FaultBit.BENCH_SAFE_STATE and "BENCH_SPEED: bad-frame window" in trip["reason"])
            or (bits & FaultBit.RX_TIMEOUT and "BENCH_SPEED lost; cause: received but refused by the E2E" in trip["reason"])), summary
    assert ctrl["phase"] == "ABORTED" and timings["run"]["rc"] == 1, summary
    if safety["state"] != "safe":
        # A set lost during the safe ramp (a flood frame that passed CRC8 took BENCH_SPEED's counter, the genuine
        # frame then failed the counter check): lockstep has no further cycle to ramp in. The controller ends on the
        # lost-set reason with the trip latched; the bench, without the CTRL_CMD it waits for, goes to its own
        # safe state -- the system is safe by the bench's reaction, reported on both sides.
        ecu = json.loads((out / "ecu_result.json").read_text())
        summary["ecu"] = {k2: ecu[k2] for k2 in ("end_reason", "state", "safe_reason")}
        _write_json(out / "collision_summary.json", summary)
        assert safety["state"] == "fault" and ctrl["end_reason"].startswith("lockstep: sensor set of cycle"), summary
        assert "lost; cause: " in ctrl["end_reason"] and ecu["state"] != "normal", summary
        assert ecu["safe_reason"].startswith(("no CTRL_CMD for cycle", "controller heartbeat lost")), summary
    # within the bound: the bad-frame window (bad_counter_limit frames) + hold_max_cycles + 2 cycles after the
    # flood began; in the VM the flood's 1 ms gap is ~10 frames per lockstep cycle, natively ~1 (then the window
    # is a random walk of +1 bad / -1 good): 50 cycles covers both
    trip_k = round(trip["t_s"] / dt)
    assert first_flood_k is not None and 0 <= trip_k - first_flood_k <= 50, summary
    # no foreign frame reached the core: every armed cycle's PS speed is a value the bench sent
    bench_ps = {round(codec.decode(target, d).signals["PsSpeed"], 6) for d in sent}
    rows = _read_trace(out / "ctrl_trace.csv")
    armed = [r for r in rows if r["armed"] == 1.0]
    foreign = [r for r in armed if round(r["m_w_ps_rad_s"], 6) not in bench_ps]
    assert len(armed) > 300 and not foreign, (len(armed), foreign[:3], summary)
    print(f"note: ID collision on 0x{target:03X}: {flood} flood frames seen ({crc_ok} passed CRC8), trip at cycle {trip_k} "
          f"({trip_k - first_flood_k} cycles after the flood's first frame): {safety['first_fault']}")


#: FaultBits a flood of random frames may legitimately raise (babbling/foreign node, E2E failures).
_FLOOD_FAULTS = FaultBit.RX_DLC_OR_UNKNOWN | FaultBit.RX_CRC | FaultBit.RX_COUNTER


def _bench_sent(out: Path, codec: BusCodec) -> dict[int, set[bytes]]:
    """Payloads the bench sent, per contract ID (its run log ``ecu_runlog.log``)."""
    sent: dict[int, set[bytes]] = {codec.frame_id(n): set() for n in codec.names}
    for m in can.CanutilsLogReader(out / "ecu_runlog.log"):
        if not m.is_rx and m.arbitration_id in sent:
            sent[m.arbitration_id].add(bytes(m.data))
    return sent


def _forged_frames(out: Path, codec: BusCodec) -> dict[str, list[bytes]]:
    """Per contract message: frames the controller received on its ID that the bench did not send
    and that pass the DBC's DLC and CRC8 checks (about 1 flood frame in 256 on a collided ID)."""
    sent = _bench_sent(out, codec)
    forged: dict[str, list[bytes]] = {n: [] for n in codec.names}
    for m in can.CanutilsLogReader(out / "runlog.log"):
        fid = m.arbitration_id
        if (m.is_rx and not m.is_extended_id and fid in sent and bytes(m.data) not in sent[fid]
                and codec.decode(fid, bytes(m.data)).status is FrameStatus.OK):
            forged[codec.name_of(fid)].append(bytes(m.data))
    return forged


def _assert_flood_trip_reported(out: Path, rows: list[dict[str, float]], ctrl: dict[str, Any], stats: dict[str, Any], codec: BusCodec,
                                ecu: dict[str, Any], ecu_stats: dict[str, Any], forged: dict[str, list[bytes]]) -> None:
    """The safety layer aborted the shift under the flood: for a flood reason, and reported in the
    trace, the result, rx_stats.json, on the bus (CTRL_STATUS FaultBits, Armed 0) and to the bench
    (CtrlMode safe)."""
    tripped = next(r for r in rows if int(r["phase"]) == Phase.ABORTED)
    bits = int(tripped["fault_bits"])
    assert bits != 0 and tripped["armed"] == 0.0, tripped
    # HOLD_LIMIT comes with a flood reason: a contract ID hit by the random IDs (bad DLC/CRC) held past its bound.
    # BENCH_SAFE_STATE: the random IDs hit the bench's input CTRL_CMD (0x100): a flood frame passed CRC8 with a
    # counter ahead, the genuine reply then failed the counter check, the bench waited lockstep_reply_s and went
    # to its safe state (seen in CI's vcan stage) -- a flood reason when the bench counted bad CTRL_CMD frames
    cmd_bad = sum(ecu_stats["messages"]["CTRL_CMD"][k] for k in ("bad_crc", "bad_counter", "bad_dlc"))
    bench_collision = (bits == FaultBit.BENCH_SAFE_STATE and cmd_bad > 0
                       and str(ecu.get("safe_reason")).startswith("no CTRL_CMD for cycle"))
    # PLAUSIBILITY: a flood frame on a contract ID passed CRC8 and the counter check, and the range/gradient checks
    # rejected its values (seen in CI's vcan stage: "BENCH_STATUS: Clutch2Temp = 627.75 outside [233.15, 573.15]",
    # held past hold_max_cycles) -- a flood reason only when the message the trip names received such a frame
    safety = stats.get("safety") or {}
    first = next((t for t in safety.get("transitions", []) if t.get("to") == "fault"), None)
    named = {part.split(":", 1)[0] for part in str(first["reason"]).split("; ")} if first else set()
    forged_plausibility = any(forged.get(n) for n in named)
    flood_reason = _FLOOD_FAULTS | (FaultBit.PLAUSIBILITY if forged_plausibility else FaultBit(0))
    assert bench_collision or (bits & flood_reason and bits & ~int(flood_reason | FaultBit.HOLD_LIMIT) == 0), \
        (f"tripped for a reason that is not the flood: {FaultBit(bits)!r} ({first and first['reason']}; bench: "
         f"{ecu.get('safe_reason')}, bad CTRL_CMD {cmd_bad}; forged frames passing CRC8: "
         f"{ {n: len(v) for n, v in forged.items() if v} })")
    assert ctrl["fault_bits"] & bits == bits and ctrl["phase"] == "ABORTED", ctrl
    if safety:  # the safety layer's own account
        assert safety["trips"] >= 1 and safety["first_fault"] != "none", safety
    status_id = codec.frame_id("CTRL_STATUS")
    reported = [
        d.signals for m in can.CanutilsLogReader(out / "runlog.log")
        if m.arbitration_id == status_id and (d := codec.decode(status_id, m.data)).status is FrameStatus.OK
        and int(d.signals["FaultBits"]) & bits == bits and d.signals["Armed"] == 0
    ]  # fmt: skip
    assert reported, "no CTRL_STATUS with the fault bits and Armed 0 on the bus after the trip"
    truth = _read_trace(out / "ecu_truth.csv")
    # the bench was commanded safe, or (its CTRL_CMD hit by the flood) is in its own safe state
    assert truth[-1]["cmd_mode"] == CtrlMode.SAFE or (bench_collision and truth[-1]["bench_state"] == 1), truth[-1]
    print(f"note: the safety layer tripped under the flood at k={int(tripped['k'])}, fault bits 0x{bits:04X} "
          f"({first['reason'] if first else FaultBit(bits)!r}); reported in trace, result, CTRL_STATUS and to the bench")


def _unknown_during_shift(runlog: Path, codec: BusCodec) -> int:
    """Frames with IDs outside the contract between the first and the last sensor frame."""
    first_id = codec.frame_id("BENCH_SPEED")
    contract_ids = {codec.frame_id(n) for n in codec.names}
    seq = [m.arbitration_id for m in can.CanutilsLogReader(runlog)]
    idx = [i for i, fid in enumerate(seq) if fid == first_id]
    if not idx:
        return 0
    return sum(1 for fid in seq[idx[0] : idx[-1] + 1] if fid not in contract_ids)

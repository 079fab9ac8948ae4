"""The realtime set-up wired into the nodes: the ``realtime:`` section of a node config, applied by
``brdct-hil run`` / ``sim-ecu`` at start (one line when refused, exit 2 when required), and the
per-cycle runaway self-check reported as a fault (the bench taken to its safe state, with a reason).

Nothing here raises the priority: refusals are provoked with a CPU that does not exist.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import uuid
from dataclasses import replace
from pathlib import Path

import pytest
import yaml

from brdct_hil.bus.contract import FaultBit
from brdct_hil.bus.interfaces import load_node_config, node_config_to_mapping, open_bus
from brdct_hil.bus.timing import StopFlag
from brdct_hil.errors import ConfigError
from brdct_hil.nodes.realtime import RealtimeConfig, apply_realtime
from brdct_hil.params import CONFIG_DIR
from brdct_hil.service import ControllerService

REPO = Path(__file__).resolve().parents[1]


def test_issue13_node_config_has_a_realtime_section() -> None:
    bench = load_node_config(CONFIG_DIR / "bench.yaml").realtime
    assert bench.enabled and bench.policy == "fifo" and bench.priority == 80 and len(bench.cpus) == 1
    assert bench.mlockall and bench.gc == "freeze" and not bench.required
    soft = load_node_config().realtime  # softhil.yaml: on (a realtime soft-HIL needs it; lockstep applies only cpus)
    assert soft.enabled and soft.policy == "fifo" and soft.gc == "freeze" and soft.cpus == [] and not soft.required


def test_realtime_softhil_pins_the_two_processes_to_cpus_of_their_own() -> None:
    from brdct_hil.softhil import node_cpus

    node = load_node_config()
    rt = replace(node, timing=replace(node.timing, mode="realtime"))
    assert node_cpus(rt, [0, 1]) == ([1], [0])  # the controller on the last CPU, the bench on the one before
    assert node_cpus(rt, [5, 2, 3]) == ([5], [3])
    assert node_cpus(rt, [0]) is None  # one CPU: left to the scheduler
    assert node_cpus(node, [0, 1]) is None  # lockstep
    assert node_cpus(replace(rt, realtime=replace(rt.realtime, cpus=[0])), [0, 1]) is None  # the config's CPUs stand
    assert node_cpus(replace(rt, realtime=replace(rt.realtime, enabled=False)), [0, 1]) is None


def test_issue13_bad_realtime_key_names_the_file_and_key(tmp_path: Path) -> None:
    data = yaml.safe_load((CONFIG_DIR / "softhil.yaml").read_text(encoding="utf-8"))
    data["realtime"]["priority"] = 120
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(yaml.safe_dump(data), encoding="utf-8")
    with pytest.raises(ConfigError, match=r"bad\.yaml.*realtime\.priority"):
        load_node_config(cfg)


def _config(tmp_path: Path, **realtime: object) -> Path:
    node = load_node_config()
    node = replace(node, bus=replace(node.bus, channel=f"rt-{uuid.uuid4()}"), timeouts=replace(node.timeouts, start_s=0.3),
                   realtime=replace(RealtimeConfig(), **realtime))  # fmt: skip
    path = tmp_path / "node.yaml"
    path.write_text(yaml.safe_dump(node_config_to_mapping(node), sort_keys=False), encoding="utf-8")
    return path


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "brdct_hil", *args], env=env, capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("command", ["run", "sim-ecu"])
def test_issue13_required_realtime_refused_is_exit_2_before_any_frame(tmp_path: Path, command: str) -> None:
    cfg = _config(tmp_path, enabled=True, policy="other", cpus=[4096], mlockall=False, required=True)
    res = _cli(command, "--config", str(cfg), "--out", str(tmp_path / "out"))
    assert res.returncode == 2, res.stderr
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "realtime (required): CPU [4096] not available" in lines[0], res.stderr
    assert "Traceback" not in res.stderr
    assert not (tmp_path / "out" / "runlog.blf").exists()  # the bus was never opened, nothing logged


def test_issue13_refused_realtime_not_required_is_one_line_and_the_node_goes_on(tmp_path: Path) -> None:
    cfg = _config(tmp_path, enabled=True, policy="other", cpus=[4096], mlockall=False, required=False)
    res = _cli("run", "--config", str(cfg), "--out", str(tmp_path / "out"))
    # no bench on this bus: the service ran and ended on its start time-out (exit 2), after the one realtime line
    assert res.returncode == 2 and "no frames from the bench within 0.3 s" in res.stderr, res.stderr
    rt_lines = [ln for ln in res.stderr.splitlines() if "realtime" in ln]
    # one line on stderr, through the module's logger ("brdct_hil.nodes.realtime: warning: ...")
    assert len(rt_lines) == 1 and rt_lines[0].endswith(
        f"realtime: CPU [4096] not available (this process may use {sorted(os.sched_getaffinity(0))}); continuing without it")


def test_issue13_runaway_cycle_is_a_deadline_fault_with_its_reason(tmp_path: Path, ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    node = load_node_config()
    node = replace(node, bus=replace(node.bus, channel=f"rt-{uuid.uuid4()}"), timing=replace(node.timing, mode="realtime"))
    bus = open_bus(node.bus)
    try:
        with apply_realtime(RealtimeConfig(enabled=True, policy="other", mlockall=False, gc="normal", runaway_ms=20)) as rt:
            with ControllerService(node, bus, tmp_path, ctrl_cfg=ctrl_cfg) as svc:
                svc.rt = rt
                svc.k = 7
                svc._realtime_check(0.005, 0.0, 7)
                assert svc.fault == 0 and svc.realtime_fault is None
                svc._realtime_check(0.030, 0.0, 8)
                assert svc.fault & FaultBit.DEADLINE_OVERRUN
                assert svc.realtime_fault == "cycle work 30.0 ms > runaway_ms 20 ms"
                trips = [t for t in svc.safety.stats()["transitions"] if "realtime" in t["reason"]]
                assert trips and "cycle work 30.0 ms" in trips[0]["reason"]
                stats = svc.rx_stats()["realtime"]
                assert stats["runaway"] == svc.realtime_fault
    finally:
        bus.shutdown()


class _FakeNode:
    """Stands in for a node process in ``softhil._run_processes``: writes its result file, exits 0."""

    problems: dict[str, list[str]] = {}

    def __init__(self, args: list[str], **_kw: object) -> None:
        self.args, self.returncode = args, 0
        out = Path(args[args.index("--json-result") + 1])
        node = "controller" if "run" in args else "bench"
        realtime = {"applied": ["gc freeze"], "problems": self.problems.get(node, [])}
        out.write_text(json.dumps({"rx_stats": {"realtime": realtime}, "timing": None}), encoding="utf-8")

    def poll(self) -> int:
        return 0

    def wait(self, *_a: object) -> int:
        return 0


@pytest.mark.parametrize("cpus, affinity, shared", [([], [0, 1], None), ([1], [0, 1], "[1]"), ([], [0], "[0]")])
def test_realtime_softhil_says_when_both_nodes_share_cpus(tmp_path: Path, monkeypatch, caplog, cpus, affinity, shared) -> None:  # type: ignore[no-untyped-def]
    """A configured ``cpus`` list (both nodes apply it) or a process allowed one CPU: both nodes on the same CPUs at
    SCHED_FIFO, which the realtime soft-HIL measured as the bad set-up -- a warning says so; none when each has its own."""
    import brdct_hil.softhil as sh

    monkeypatch.setattr(sh.subprocess, "Popen", _FakeNode)
    monkeypatch.setattr(sh.os, "sched_getaffinity", lambda _pid: set(affinity))
    monkeypatch.setattr(_FakeNode, "problems", {})
    node = load_node_config()
    node = replace(node, timing=replace(node.timing, mode="realtime"), realtime=replace(node.realtime, cpus=cpus))
    with caplog.at_level("WARNING", logger="brdct_hil.softhil"):
        sh._run_processes(node, tmp_path, StopFlag(), 10.0)
    lines = [r.getMessage() for r in caplog.records if "share" in r.getMessage()]
    if shared is None:
        assert lines == [] and (tmp_path / "softhil_bench_config.yaml").is_file()
    else:
        assert len(lines) == 1 and f"both soft-HIL nodes run at SCHED_FIFO on CPU {shared}" in lines[0], lines
        assert not (tmp_path / "softhil_bench_config.yaml").exists()


def test_realtime_softhil_repeats_each_nodes_refused_set_up(tmp_path: Path, monkeypatch, caplog) -> None:  # type: ignore[no-untyped-def]
    """The nodes log a refused part to their stderr files only; softhil says it once per node, with the file."""
    import brdct_hil.softhil as sh

    monkeypatch.setattr(sh.subprocess, "Popen", _FakeNode)
    refused = {"controller": ["SCHED_FIFO 80 not permitted (needs root or CAP_SYS_NICE)", "mlockall refused: x"], "bench": []}
    monkeypatch.setattr(_FakeNode, "problems", refused)
    node = load_node_config()
    node = replace(node, timing=replace(node.timing, mode="realtime"))
    with caplog.at_level("WARNING", logger="brdct_hil.softhil"):
        sh._run_processes(node, tmp_path, StopFlag(), 10.0)
    lines = [r.getMessage() for r in caplog.records if "not fully applied" in r.getMessage()]
    assert lines == ["realtime set-up of the controller not fully applied: SCHED_FIFO 80 not permitted (needs root or "
                     "CAP_SYS_NICE); mlockall refused: x (run.stderr.txt)"]  # fmt: skip

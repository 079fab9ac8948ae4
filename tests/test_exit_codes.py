"""Exit codes of the commands that run a shift, with real signals to real processes.

0 shift done; 1 the run ended but the shift did not succeed (aborted, fault bits, bench safe);
2 a UserError; 128 + N stopped by signal N (SIGINT 130, SIGTERM 143) with partial results.
Every wait is bounded."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
_FAULT = "out_of_range:BENCH_TORQUE.PsTorque:value=300@0.3s+0.1s"  # a plausibility trip in first gear


def _popen(*args: str, env: dict[str, str] | None = None, **kw: object) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "brdct_hil", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=REPO, env=env, **kw)  # type: ignore[call-overload]


def _rows(path: Path) -> int:
    try:
        with open(path, encoding="utf-8") as f:
            return sum(1 for _ in f) - 1
    except FileNotFoundError:
        return -1


def _signal_when_running(p: subprocess.Popen[str], trace: Path, sig: int, *, group: bool = False, rows: int = 200) -> tuple[str, str]:
    """Send ``sig`` once ``trace`` has ``rows`` cycles (the run is under way), then wait (bounded)."""
    deadline = time.monotonic() + 90.0
    while _rows(trace) < rows:
        assert p.poll() is None, f"ended before the signal: {p.communicate()}"
        assert time.monotonic() < deadline, "the run did not start within 90 s"
        time.sleep(0.05)
    if group:
        os.killpg(p.pid, sig)  # Ctrl-C in a terminal: the whole foreground process group
    else:
        p.send_signal(sig)
    try:
        return p.communicate(timeout=60.0)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()


@pytest.mark.slow
@pytest.mark.parametrize(("sig", "code", "group"), [(signal.SIGINT, 130, False), (signal.SIGTERM, 143, False), (signal.SIGINT, 130, True)])
def test_signal_to_two_process_softhil_gives_128_plus_n_with_partial_results(tmp_path: Path, sig: int, code: int, group: bool) -> None:
    """issue 9.12: the parent forwards the signal once (it re-sent SIGTERM every 0.1 s, killed a node
    that was writing its results and blamed sim-ecu: exit 2); both nodes stop cleanly."""
    out = tmp_path / "out"
    p = _popen("softhil", "--interface", "udp_multicast", "--no-plot", "--out", str(out), start_new_session=group)
    _stdout, stderr = _signal_when_running(p, out / "ctrl_trace.csv", sig, group=group)
    assert p.returncode == code, stderr
    assert "Traceback" not in stderr and f"stopped by {signal.Signals(sig).name}; the results are partial" in stderr
    assert (out / "metrics.json").is_file() and _rows(out / "trace.csv") > 0
    ctrl, ecu = (json.loads((out / name).read_text()) for name in ("ctrl_result.json", "ecu_result.json"))
    assert ecu["end_reason"].startswith("stopped by SIG") and 0 < ecu["cycles"] < 2600, ecu["end_reason"]
    # the controller stops on its signal, or first on the stop request the stopping bench sends
    assert ctrl["end_reason"].startswith("stopped by SIG") or ctrl["end_reason"] == "supervisor stop", ctrl["end_reason"]
    for name in ("run", "sim_ecu"):
        assert "Traceback" not in (out / f"{name}.stderr.txt").read_text()


def test_sigterm_to_virtual_softhil_gives_143(tmp_path: Path) -> None:
    """issue 9.12: SIGTERM was reported as 130 like SIGINT."""
    out = tmp_path / "out"
    p = _popen("softhil", "--no-plot", "--mode", "realtime", "--out", str(out))
    _stdout, stderr = _signal_when_running(p, out / "ctrl_trace.csv", signal.SIGTERM)
    assert p.returncode == 143, stderr
    assert "Traceback" not in stderr and (out / "metrics.json").is_file()


def _run_pair(tmp_path: Path, udp_pair_config, *ecu_args: str, duration_s: float = 0.4) -> dict[str, tuple[int, str]]:  # type: ignore[no-untyped-def]
    _, cfg = udp_pair_config(tmp_path / "pair.yaml", duration_s)
    procs = {"sim-ecu": _popen("sim-ecu", "--config", str(cfg), "--out", str(tmp_path), *ecu_args),
             "run": _popen("run", "--config", str(cfg), "--out", str(tmp_path))}
    got = {}
    try:
        for name, p in procs.items():
            _out, err = p.communicate(timeout=120.0)
            got[name] = (p.returncode, err)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
    return got


def test_run_and_sim_ecu_exit_1_when_the_shift_was_aborted(tmp_path: Path, udp_pair_config) -> None:  # type: ignore[no-untyped-def]
    """issue 9.4/9.12: `run` ended ABORTED with fault bits (and the bench commanded safe) and both
    exited 0. Now: run exits 1 naming the phase and the bits."""
    got = _run_pair(tmp_path, udp_pair_config, "--inject", _FAULT)
    code, err = got["run"]
    assert code == 1, err
    assert "brdct-hil run: shift not completed: phase ABORTED, fault bits 0x" in err and "PLAUSIBILITY" in err
    assert got["sim-ecu"][0] in (0, 1) and "Traceback" not in got["sim-ecu"][1]
    assert json.loads((tmp_path / "rx_stats.json").read_text())["safety"]["fault_bits"] & 0x2000


def test_sim_ecu_exits_1_in_its_safe_state(tmp_path: Path, udp_pair_config) -> None:  # type: ignore[no-untyped-def]
    """The bench's own heartbeat watch puts it safe (heartbeat_loss): sim-ecu exits 1, not 0."""
    got = _run_pair(tmp_path, udp_pair_config, "--inject", "heartbeat_loss:CTRL_STATUS@0.2s+0.3s", duration_s=0.6)
    code, err = got["sim-ecu"]
    assert code == 1, err
    assert "brdct-hil sim-ecu: shift not completed: the bench ended in its safe state" in err


_HOOK = """\
import importlib.abc, os, signal, sys
class _Interrupt(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == os.environ.get("BRDCT_TEST_SIGINT_ON_IMPORT"):
            os.kill(os.getpid(), signal.SIGINT)
        return None
sys.meta_path.insert(0, _Interrupt())
"""


@pytest.mark.parametrize("module", ["brdct_hil.cli", "brdct_hil.softhil"])
def test_ctrl_c_during_start_up_imports_is_one_line_exit_130(tmp_path: Path, module: str) -> None:
    """issue 9.12: Ctrl-C while the entry point imports the package or the front modules gave a
    traceback. (A sitecustomize on the path delivers SIGINT exactly while ``module`` is imported.)"""
    (tmp_path / "sitecustomize.py").write_text(_HOOK, encoding="utf-8")
    env = {**os.environ, "BRDCT_TEST_SIGINT_ON_IMPORT": module,
           "PYTHONPATH": os.pathsep.join([str(tmp_path), str(REPO), os.environ.get("PYTHONPATH", "")])}
    p = _popen("softhil", "--no-plot", "--out", str(tmp_path / "out"), env=env)
    _out, err = p.communicate(timeout=60.0)
    assert p.returncode == 130, err
    assert err.strip() == "brdct-hil: interrupted"


def test_issue9_review_console_script_ctrl_c_while_the_cli_module_imports(tmp_path: Path) -> None:
    """The console script (``[project.scripts]``) guards the import of the CLI module itself: SIGINT while
    ``brdct_hil.cli`` imports its own dependencies (``brdct_hil.errors``) is one line, exit 130."""
    import tomllib

    target = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]["brdct-hil"]
    module, func = target.split(":")
    (tmp_path / "sitecustomize.py").write_text(_HOOK, encoding="utf-8")
    env = {**os.environ, "BRDCT_TEST_SIGINT_ON_IMPORT": "brdct_hil.errors",
           "PYTHONPATH": os.pathsep.join([str(tmp_path), str(REPO), os.environ.get("PYTHONPATH", "")])}
    script = f"import sys\nfrom {module} import {func}\nsys.exit({func}())\n"  # what pip writes for the entry
    p = subprocess.run([sys.executable, "-c", script, "--help"], capture_output=True, text=True, env=env, cwd=REPO, timeout=60)
    assert p.returncode == 130, p.stderr
    assert p.stderr.strip() == "brdct-hil: interrupted"


@pytest.mark.slow
def test_issue9_review_interrupted_softhil_says_interrupted_not_cannot_shift(tmp_path: Path) -> None:
    """SIGINT before the shift request: exit 130, metrics.json marks the run interrupted, and no
    "cannot shift" verdict (the scenario can shift; the run was stopped)."""
    out = tmp_path / "out"
    p = _popen("softhil", "--interface", "udp_multicast", "--no-plot", "--out", str(out))
    _stdout, stderr = _signal_when_running(p, out / "ctrl_trace.csv", signal.SIGINT, rows=100)
    assert p.returncode == 130, stderr
    assert "cannot shift" not in stderr and "Traceback" not in stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["interrupted"] is True
    assert metrics["shift_started"] is False and "interrupted by SIGINT" in metrics["no_shift_reason"]


def test_a_signal_repeated_during_a_commands_exit_only_repeats_the_stop() -> None:
    """``stop_on_signals(until_exit=True)`` (the node and softhil commands): after a signal stopped the run,
    the route stays, so a second SIGINT while the process exits (its group signalled and its parent
    forwarding the signal too) is no KeyboardInterrupt in the interpreter's shutdown -- a traceback in a
    node's stderr, seen in CI. Without a signal, and without ``until_exit``, the old handlers come back."""
    import os

    from brdct_hil.bus.timing import StopFlag, stop_on_signals

    before = signal.getsignal(signal.SIGINT)
    try:
        flag = StopFlag()
        with stop_on_signals(flag, until_exit=True):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)
        assert flag.exit_code == 130
        os.kill(os.getpid(), signal.SIGINT)  # after the block: still the stop route, no KeyboardInterrupt
        time.sleep(0.05)
        assert flag.exit_code == 130 and signal.getsignal(signal.SIGINT) is not before
        signal.signal(signal.SIGINT, before)
        for until_exit in (True, False):
            with stop_on_signals(StopFlag(), until_exit=until_exit):
                pass
            assert signal.getsignal(signal.SIGINT) is before  # no signal came: restored
        flag = StopFlag()
        with stop_on_signals(flag):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)
        assert flag.exit_code == 130 and signal.getsignal(signal.SIGINT) is before  # a library call restores
    finally:
        signal.signal(signal.SIGINT, before)

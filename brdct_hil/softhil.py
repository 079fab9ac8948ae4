"""Front: ``brdct-hil softhil``, the controller and the virtual bench on a bus.

``softhil`` is the embedded default and the README's main job: the virtual bench ECU
(:mod:`sim_ecu.ecu`, which also plays the test supervisor) and the controller service
(:mod:`brdct_hil.service`) run the default up-shift over CAN frames only, then the run is
scored like ``simulate``:

* ``--interface auto`` (default): ``virtual`` in lockstep, ``udp_multicast`` in realtime.
* ``--interface virtual``: one process, python-can's ``virtual`` bus on a channel name unique
  to the run. Lockstep is a single thread that alternates the two nodes (controller polls,
  bench polls) over the bus: no waits, exactly reproducible. Realtime runs the bench in a
  thread with its own 1 ms deadline ticker and the controller in the main thread with its own
  -- two 1 kHz loops under one interpreter lock. Both nodes together need ~0.7 ms of CPU per
  1 ms cycle, so this only keeps up on a fast, idle machine (measured here: 1 shift of 4
  completed, ~1500 overruns per node, sensor sets processed up to 1 s late); a warning says so.
* ``--interface udp_multicast``: two OS processes, ``brdct-hil sim-ecu`` and ``brdct-hil run`` (:mod:`brdct_hil.run_cli`),
  each with its own interpreter (as two ECUs on a bench), on a loopback multicast group and
  port drawn per run (so concurrent runs never hear each other), from a resolved copy of the
  config written to ``DIR/softhil_config.yaml``. In realtime each node applies the config's
  realtime set-up (``config/softhil.yaml``: SCHED_FIFO 80, mlockall, GC frozen, the system-wide
  ``cpu_dma_latency`` request at 0 for the run; not required; refused parts: one warning per node) on
  a CPU of its own (:func:`node_cpus`; the bench reads ``DIR/softhil_bench_config.yaml``, the
  same but its CPU). README "Realtime service" has the measurements.

Scoring: the bench writes its truth per cycle (``ecu_truth.csv``) and the controller its view
(``ctrl_trace.csv``); they are joined by cycle ``k`` (lockstep: exact; realtime: each bench
cycle with the first controller cycle computed after it was published) into rows of
:data:`brdct_hil.simulate.TRACE_COLUMNS` built by :func:`brdct_hil.simulate.trace_row`, the same
function the offline loop uses, then :func:`brdct_hil.metrics.compute_metrics`. Outputs in
``DIR``: ``metrics.json``, ``trace.csv``, ``shift.png``, the run log (``runlog.blf`` and
``runlog_decoded.csv`` by default), ``rx_stats.json`` (controller) and ``ecu_rx_stats.json``,
``timing.json`` (realtime ticker statistics).

``--scenario FILE`` applies a scenario (:mod:`brdct_hil.scenario`) over the node's controller and
plant configs and hands both nodes the resolved files (``scenario_controller.yaml``,
``scenario_plant.yaml`` in ``DIR``); ``--check`` applies the bounds of ``config/metrics.yaml`` and
exits 1 on a miss, as ``simulate`` does; a run that cannot shift is a one-line error, exit 1.

Why lockstep soft-HIL differs slightly from ``simulate`` (same plant, same noise sequence,
same controller, same order of operations): the DBC quantises every sensor value (speeds
0.01 rad/s, angles 2e-5 rad, forces 0.5 N, torques 0.01 / 0.05 N m) and every command (0.01 N m,
0.25 N); a sensor is clipped to its DBC range; and clutch-1 speed travels in the 10 ms
BENCH_STATUS frame: the service carries it forward between two frames with the 1 ms clutch-2
speed (see :meth:`brdct_hil.service.ControllerService.measurement`), which is fresh but carries
the clutch-2 noise in between. Held for up to 9 ms instead, it would move the RMS slip error by
about -18 % (the shift trigger and the clutch-1 lock detection use it). Quantisation alone moves
the tracking errors by under 1 % and the d estimation error by about +6 % (the angle quantum is
10x the angle noise). ``tests/test_softhil.py`` shows that nothing else differs (the offline
loop with exactly these effects applied gives the soft-HIL trace bit for bit).
"""

from __future__ import annotations

import argparse
import bisect
import csv
import dataclasses
import json
import logging
import os
import random
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import yaml

from brdct_hil.bus.codec import BusCodec, default_dbc_path
from brdct_hil.bus.interfaces import (
    MODES,
    NodeConfig,
    load_node_config,
    node_config_to_mapping,
    open_bus,
)
from brdct_hil.bus.runlog import RUNLOG_SUFFIX
from brdct_hil.bus.timing import StopFlag, exit_status, stop_on_signals
from brdct_hil.errors import ConfigError, DbcError, UserError
from brdct_hil.outdir import out_dir_arg, prepare_out_dir
from brdct_hil.metrics import compute_metrics, format_metrics_table, write_trace_csv
from brdct_hil.nodes.realtime import apply_realtime
from brdct_hil.offline_cli import add_scenario_arguments
from brdct_hil.params import LAWS, ControllerConfig, load_controller
from brdct_hil.run_cli import format_rx_stats, format_timing

LOG = logging.getLogger(__name__)

__all__ = ["SoftHilResult", "join_traces", "register", "run_softhil"]

INTERFACES = ("virtual", "udp_multicast")
#: ``--interface`` choices: ``auto`` picks per timing mode (:func:`resolve_interface`).
INTERFACE_CHOICES = ("auto", *INTERFACES)
DEFAULT_OUT = Path("out/softhil")
_STOP_GRACE_S = 10.0  # a stopped node writes its partial results within this long, or it is killed
_RUN_SEQ = iter(range(1, 1 << 30))


@dataclass
class SoftHilResult:
    metrics: dict[str, Any]
    trace: Any  # brdct_hil.simulate.Trace
    out_dir: Path
    files: dict[str, Path]
    controller: dict[str, Any]
    ecu: dict[str, Any]
    timing: dict[str, Any]
    wall_s: float
    interface: str = "virtual"  # the bus the run used (``auto`` resolved)
    mode: str = "lockstep"  # the timing mode the run used (a fault that breaks lockstep switched it to realtime)


# -- configuration ------------------------------------------------------------------------


def _unique_bus(node: NodeConfig, interface: str) -> NodeConfig:
    """The soft-HIL bus of this run: a channel (and for udp a group and port) nobody else uses."""
    rnd = random.SystemRandom()
    if interface == "virtual":
        bus = replace(node.bus, interface="virtual", channel=f"brdct-softhil-{os.getpid()}-{next(_RUN_SEQ)}-{rnd.randrange(1 << 30)}", options={})
    else:
        group = f"239.255.{rnd.randrange(1, 255)}.{rnd.randrange(1, 255)}"
        bus = replace(node.bus, interface="udp_multicast", channel=group, options={"port": rnd.randrange(20000, 60000)})
    return replace(node, bus=bus)


def resolve_interface(interface: str, mode: str) -> str:
    """``auto``: ``virtual`` (one process, reproducible) in lockstep, ``udp_multicast`` (one
    interpreter per node) in realtime; an explicit choice is kept (virtual realtime warns)."""
    if interface not in INTERFACE_CHOICES:
        raise UserError(f"--interface {interface!r}: softhil runs on {' or '.join(INTERFACE_CHOICES)}")
    if interface == "auto":
        return "virtual" if mode == "lockstep" else "udp_multicast"
    if interface == "virtual" and mode == "realtime":
        LOG.warning("realtime on --interface virtual: both 1 kHz loops share one interpreter lock and fall behind "
                    "on a loaded or slow machine (overruns, stale sensor sets); --interface udp_multicast runs them as two processes")  # fmt: skip
    return interface


def _prepare(node: NodeConfig, interface: str, mode: str | None, law: str | None) -> tuple[NodeConfig, ControllerConfig]:
    if interface not in INTERFACES:
        raise UserError(f"--interface {interface!r}: softhil runs on {' or '.join(INTERFACES)}")
    node = _unique_bus(node, interface)
    if mode is not None:
        node = replace(node, timing=replace(node.timing, mode=mode))
    if law is not None:
        node = replace(node, law=law)
    ctrl_cfg = load_controller(node.controller)
    if node.law is not None:
        ctrl_cfg = replace(ctrl_cfg, law=node.law)
    shift = ctrl_cfg.shift
    # the bench starts where the offline loop preloads it: the controller's first-gear command
    ecu = replace(node.ecu, preload_t_ps_nm=shift.t_ps_nm, preload_force1_n=shift.clamp_force_n, preload_force2_n=shift.open_force_n)
    node = replace(node, ecu=ecu, service=replace(node.service, exit_on_stop=True), law=ctrl_cfg.law)
    return node, ctrl_cfg


# -- in-process runs ----------------------------------------------------------------------


def _run_virtual(node: NodeConfig, ctrl_cfg: ControllerConfig, out: Path, stop: StopFlag, injector: Callable[[Any, int], None] | None,
                 faults: Any = None) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    from brdct_hil.service import ControllerService
    from sim_ecu.ecu import BenchEcu
    from sim_ecu.plant_params import load_plant

    codec = BusCodec(node.dbc or default_dbc_path())
    plant_cfg = load_plant(node.plant)
    buses = [open_bus(node.bus) for _ in range(3 if injector else 2)]
    try:
        ecu_stop = StopFlag()
        svc = ControllerService(node, buses[0], out, ctrl_cfg=ctrl_cfg, codec=codec, stop=stop)
        ecu = BenchEcu(node, buses[1], out, plant_cfg=plant_cfg, codec=codec, stop=ecu_stop, injector=faults)
        with svc, ecu:
            if node.timing.mode == "lockstep":
                _cooperative_lockstep(svc, ecu, stop, ecu_stop, buses[2] if injector else None, injector)
            else:
                with apply_realtime(node.realtime) as svc.rt:  # both nodes' threads share this process's set-up
                    ecu.rt = svc.rt
                    _threaded_realtime(svc, ecu, stop, ecu_stop)
            ctrl_res, ecu_res = svc.result(), ecu.result()
        timing = {"controller": ctrl_res.timing, "ecu": ecu_res.timing}
        return dataclasses.asdict(ctrl_res), dataclasses.asdict(ecu_res), timing
    finally:
        for b in buses:
            b.shutdown()


def _cooperative_lockstep(svc: Any, ecu: Any, stop: StopFlag, ecu_stop: StopFlag, inj_bus: Any, injector: Any) -> None:
    """One thread: controller and bench take turns over the bus (no waits, exactly reproducible)."""
    last_k = -1
    idle_since: float | None = None
    while not (ecu.done and svc.done):
        if stop:
            ecu_stop.set(stop.reason or "stop")
        progress = svc.poll() > 0
        if injector is not None and ecu.k != last_k and not ecu.done:
            last_k = ecu.k
            injector(inj_bus, ecu.k)
        if not ecu.done:
            progress = ecu.poll() or progress
        elif not svc.done:
            svc.poll()
            if not svc.done:  # the stop request was consumed: nothing more will come
                svc._end("bench finished")
            break
        if progress:
            idle_since = None
        else:  # only while one node waits on a wall-clock timeout (handshake, a lost reply)
            now = time.monotonic()
            idle_since = idle_since or now
            if now - idle_since > 0.001:
                time.sleep(0.0002)


def _threaded_realtime(svc: Any, ecu: Any, stop: StopFlag, ecu_stop: StopFlag) -> None:
    errors: list[BaseException] = []

    def bench() -> None:
        try:
            ecu.run()
        except BaseException as exc:  # noqa: BLE001 - re-raised in the main thread
            errors.append(exc)
            stop.set("bench error")

    th = threading.Thread(target=bench, name="sim-ecu", daemon=True)
    th.start()
    try:
        svc.run()
    finally:
        ecu_stop.set(stop.reason or "controller finished")
        th.join(timeout=10.0)
    if errors:
        raise errors[0]


# -- two processes ------------------------------------------------------------------------


def _write_run_config(node: NodeConfig, out: Path, name: str = "softhil_config.yaml") -> Path:
    """``DIR/softhil_config.yaml``: the node config of this run, resolved (what the two processes
    read, or the controller's alone when the nodes are pinned (:func:`node_cpus`: the bench then reads
    ``softhil_bench_config.yaml``, the same but its CPU); ``brdct-hil replay DIR/runlog.blf --config
    DIR/softhil_config.yaml`` re-runs with it)."""
    cfg_path = out / name
    cfg_path.write_text(
        "# resolved by brdct-hil softhil for this run (absolute paths, the run's own bus channel)\n"
        + yaml.safe_dump(node_config_to_mapping(node), sort_keys=False),
        encoding="utf-8",
    )
    return cfg_path


def node_cpus(node: NodeConfig, available: Sequence[int] | None = None) -> tuple[list[int], list[int]] | None:
    """CPUs of the two realtime soft-HIL processes, ``(controller, bench)``: each its own, or None (left as configured).

    Only for a realtime run whose realtime set-up is on and names no CPUs, on a process that may use at
    least two: the controller on the last CPU, the bench on the one before (as ``benchmarks/realtime.py``).
    Why: unpinned, the scheduler moved the four threads (two loops, two writers) across both CPUs and a
    node's loop waited behind its own writer thread, which held the interpreter lock while the other node's
    loop ran on its CPU: the controller's cycle work p50 190-210 us unpinned, 88 us pinned (README)."""
    rt = node.realtime
    if node.timing.mode != "realtime" or not rt.enabled or rt.cpus:
        return None
    cpus = sorted(os.sched_getaffinity(0) if available is None else available)
    if len(cpus) < 2:
        return None
    return [cpus[-1]], [cpus[-2]]


def _run_processes(node: NodeConfig, out: Path, stop: StopFlag, timeout_s: float, inject: Sequence[str] = ()) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    pinned = node_cpus(node)
    rt = node.realtime
    if pinned is None and node.timing.mode == "realtime" and rt.enabled and rt.policy != "other":
        shared = rt.cpus or sorted(os.sched_getaffinity(0))
        LOG.warning("realtime set-up: both soft-HIL nodes run at SCHED_%s on CPU %s (%s): they share %s",
                    rt.policy.upper(), shared, "realtime.cpus names them" if rt.cpus else "the only one this process may use",
                    "them (cpus: [] gives each its own)" if rt.cpus else "it")  # fmt: skip
    if pinned is None:
        cfg_path = ecu_cfg_path = _write_run_config(node, out)  # what both processes read
    else:  # the controller's config is the run's (softhil_config.yaml); the bench's differs in its CPU only
        cfg_path = _write_run_config(replace(node, realtime=replace(node.realtime, cpus=pinned[0])), out)
        ecu_cfg_path = _write_run_config(replace(node, realtime=replace(node.realtime, cpus=pinned[1])), out, "softhil_bench_config.yaml")
        LOG.info("realtime set-up: the controller on CPU %d, the bench on CPU %d", pinned[0][0], pinned[1][0])
    base = [sys.executable, "-m", "brdct_hil"]
    argv = {
        "sim-ecu": [*base, "sim-ecu", "--config", str(ecu_cfg_path), "--out", str(out), "--json-result", str(out / "ecu_result.json"),
                    *(a for spec in inject for a in ("--inject", spec))],
        "run": [*base, "run", "--config", str(cfg_path), "--out", str(out), "--json-result", str(out / "ctrl_result.json")],
    }
    errs = {name: out / f"{name.replace('-', '_')}.stderr.txt" for name in argv}
    procs: dict[str, subprocess.Popen[bytes]] = {}
    for name, args in argv.items():
        with open(errs[name], "wb") as err:  # a file, not a pipe: a chatty node can never block on it
            procs[name] = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=err)
    _wait_nodes(procs, stop, timeout_s)
    stopped_ok = _stopped_codes(stop)
    for name, p in procs.items():
        if p.returncode not in (0, 1, *stopped_ok):  # 1: ran to its end, the shift failed (its result says why)
            last = [ln for ln in errs[name].read_text(encoding="utf-8", errors="replace").splitlines() if ln.strip()]
            why = last[-1] if last else f"exit code {p.returncode}"
            if stop.reason == "timeout":
                why = f"did not finish within {timeout_s:g} s ({why})"
            raise UserError(f"softhil: brdct-hil {name} failed: {why}")
    ctrl, ecu = (_node_result(out / f, name) for f, name in (("ctrl_result.json", "run"), ("ecu_result.json", "sim-ecu")))
    for name, res, err in (("controller", ctrl, errs["run"]), ("bench", ecu, errs["sim-ecu"])):
        problems = ((res.get("rx_stats") or {}).get("realtime") or {}).get("problems")
        if problems:  # each node logged them to its stderr file only: the user of softhil hears of it here
            LOG.warning("realtime set-up of the %s not fully applied: %s (%s)", name, "; ".join(problems), err.name)
    return ctrl, ecu, {"controller": ctrl.get("timing"), "ecu": ecu.get("timing")}


def _node_result(path: Path, name: str) -> dict[str, Any]:
    if not path.is_file():
        raise UserError(f"softhil: brdct-hil {name} wrote no result ({path})")
    return json.loads(path.read_text(encoding="utf-8"))


def _wait_nodes(procs: dict[str, subprocess.Popen[bytes]], stop: StopFlag, timeout_s: float) -> None:
    """Wait for both nodes. On a stop (signal or ``timeout_s``) each live node gets the signal
    once (SIGTERM for the timeout) and ``_STOP_GRACE_S`` to write its partial results; then it is killed."""
    deadline = time.monotonic() + timeout_s
    kill_at: float | None = None
    try:
        while any(p.poll() is None for p in procs.values()):
            now = time.monotonic()
            if kill_at is None and (stop or now > deadline):
                if not stop:
                    stop.set("timeout")
                for p in procs.values():
                    if p.poll() is None:
                        p.send_signal(stop.signum or signal.SIGTERM)
                kill_at = now + _STOP_GRACE_S
            elif kill_at is not None and now > kill_at:
                break
            time.sleep(0.02)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()


def _stopped_codes(stop: StopFlag) -> tuple[int, ...]:
    """Exit codes of a node that a stop signal ended (its handler: 128 + N; before it: -N)."""
    if stop.signum is None:
        return ()
    sigs = (signal.SIGINT, signal.SIGTERM)
    return (*(128 + s for s in sigs), *(-s for s in sigs))


# -- join and score -----------------------------------------------------------------------


def _read_csv(path: Path) -> tuple[list[str], list[list[str]]]:
    if not path.is_file():
        raise UserError(f"{path}: missing (the node did not write its trace)")
    with open(path, newline="", encoding="utf-8") as f:
        r = csv.reader(f)
        head = next(r)
        return head, list(r)


def join_traces(ctrl_csv: Path, ecu_csv: Path, ctrl_cfg: ControllerConfig, mode: str) -> Any:
    """Trace (TRACE_COLUMNS) from the bench's truth and the controller's view, joined by cycle."""
    from brdct_hil.model.ballramp import BallRamp
    from brdct_hil.simulate import Trace, trace_row
    from sim_ecu.plant import SensorSample, Truth

    ch, crows = _read_csv(ctrl_csv)
    eh, erows = _read_csv(ecu_csv)
    ci = {n: i for i, n in enumerate(ch)}
    ei = {n: i for i, n in enumerate(eh)}
    nominal = BallRamp(ctrl_cfg.ballramp)
    sensor_fields = [f.name for f in dataclasses.fields(SensorSample) if f.name != "t_s"]
    truth_fields = [(f.name, f.type in ("bool", bool)) for f in dataclasses.fields(Truth) if f.name != "t_s"]
    if mode == "lockstep":
        by_k = {int(r[ci["k"]]): r for r in crows}

        def match(er: list[str]) -> list[str] | None:
            return by_k.get(int(er[ei["k"]]))
    else:
        monos = [float(r[ci["mono_s"]]) for r in crows]

        def match(er: list[str]) -> list[str] | None:
            j = bisect.bisect_left(monos, float(er[ei["mono_s"]]))
            return crows[min(j, len(crows) - 1)] if crows else None

    trace = Trace()
    for er in erows:
        cr = match(er)
        if cr is None:
            continue
        t_s = float(er[ei["t_s"]])
        true_s = SensorSample(t_s=t_s, **{f: float(er[ei[f]]) for f in sensor_fields})
        truth = Truth(t_s=t_s, **{f: (float(er[ei[f]]) != 0.0) if is_bool else float(er[ei[f]]) for f, is_bool in truth_fields})
        c = {n: float(cr[i]) for n, i in ci.items() if n not in ("k",)}
        cmd = SimpleNamespace(
            t_ps_nm=c["t_ps_cmd_nm"], force1_n=c["force1_cmd_n"], force2_n=c["force2_cmd_n"],
            slip_ref_rad_s=c["slip_ref_rad_s"], t_d_ref_nm=c["t_d_ref_nm"], t_v_hat_nm=c["t_v_hat_nm"],
            d_hat_n=c["d_hat_n"], mu_hat=c["mu_hat"], t_c2_req_nm=c["t_c2_req_nm"], e_ps_hat_nm=c["e_ps_hat_nm"],
        )  # fmt: skip
        trace.append(trace_row(nominal, true_s, truth, int(c["phase"]), cmd))
    return trace


def _plot(trace: Any, path: Path, title: str) -> Path | None:
    try:
        from brdct_hil.plots import plot_shift
    except ImportError:  # matplotlib (extra "plot") not installed
        LOG.warning("matplotlib not installed, no plot (pip install 'brdct-hil[plot]')")
        return None
    return plot_shift(trace.data, path, title)


#: The files a run reads besides its node config, and the names of their copies in the run folder.
_RUN_INPUTS = (("controller", "run_controller.yaml"), ("plant", "run_plant.yaml"), ("safety", "run_safety.yaml"),
               ("dbc", "run_bench.dbc"))  # fmt: skip


def _snapshot_inputs(node: NodeConfig, out: Path) -> NodeConfig:
    """Byte copies of the controller, plant and safety files and the DBC into ``DIR`` (``run_*``; a scenario's
    resolved files are there already), and the node config pointing at them: both nodes read the copies, and
    ``brdct-hil replay DIR/runlog.blf --config DIR/softhil_config.yaml`` re-runs the rules the run ran whatever
    happens to ``config/`` later (the run folder kept the paths only: an edited safety file re-ran other rules)."""
    import shutil

    from brdct_hil.params import CONFIG_DIR

    here = out.resolve()
    changes: dict[str, str] = {}
    for key, name in _RUN_INPUTS:
        src = node.path(key)
        if src is None:
            src = default_dbc_path() if key == "dbc" else CONFIG_DIR / f"{key}.yaml"
        src = Path(src).resolve()
        if src.parent == here:
            continue
        if not src.is_file():  # (run and sim-ecu say so when they load it; the copy comes first here)
            what = "DBC file" if key == "dbc" else f"{key} config"
            raise (DbcError if key == "dbc" else ConfigError)(f"{src}: {what} not found" if not src.exists()
                                                              else f"{src}: {what} is not a file")  # fmt: skip
        if key == "dbc":
            BusCodec(src)  # a DBC that breaks the contract: the error names the user's file, not the run folder's copy
        dst = here / name
        shutil.copyfile(src, dst)
        changes[key] = str(dst)
    return replace(node, **changes)


def _with_scenario(node: NodeConfig, scenario: str | Path | None, out: Path) -> tuple[NodeConfig, dict[str, str]]:
    """The node config whose controller and plant files are the scenario's resolved configs
    (``DIR/scenario_controller.yaml``, ``DIR/scenario_plant.yaml``: both nodes, in one process
    or two, read them as they read the defaults), and the metrics labels of the run."""
    from brdct_hil.scenario import apply_scenario, load_scenario, sensor_set_name
    from sim_ecu.plant_params import load_plant

    plant_cfg = load_plant(node.plant)
    if scenario is None:
        return node, {"scenario": "default", "sensor_set": sensor_set_name(plant_cfg)}
    sc = load_scenario(scenario)
    ctrl_cfg, plant_cfg = apply_scenario(sc, load_controller(node.controller), plant_cfg, str(scenario))
    paths = {}
    for name, cfg in (("controller", ctrl_cfg), ("plant", plant_cfg)):
        paths[name] = out / f"scenario_{name}.yaml"
        paths[name].write_text(f"# {name} config of scenario {sc.name!r} ({scenario}), resolved by brdct-hil softhil\n"
                               + yaml.safe_dump(dataclasses.asdict(cfg), sort_keys=False), encoding="utf-8")
    node = replace(node, controller=str(paths["controller"].resolve()), plant=str(paths["plant"].resolve()))
    return node, {"scenario": sc.name, "sensor_set": sensor_set_name(plant_cfg, sc)}


def run_softhil(
    node: NodeConfig | None = None,
    out_dir: str | Path = DEFAULT_OUT,
    *,
    interface: str = "auto",
    mode: str | None = None,
    law: str | None = None,
    injector: Callable[[Any, int], None] | None = None,
    plot: bool = True,
    stop: StopFlag | None = None,
    timeout_s: float = 300.0,
    inject: Sequence[str] = (),
    scenario: str | Path | None = None,
    metrics_params: Any = None,
) -> SoftHilResult:
    """Run the default up-shift (or a scenario file) as soft-HIL and score it (see the module doc).

    ``scenario``: a scenario YAML (:mod:`brdct_hil.scenario`) applied over the node's controller
    and plant configs; ``metrics_params``: :class:`brdct_hil.metrics.MetricsParams` (default
    ``config/metrics.yaml``).

    ``injector(bus, k)``, virtual lockstep only, is called once per bench cycle ``k`` with a
    third node on the bus, before the bench publishes that cycle (tests inject bad frames).

    ``inject``: fault SPECs (:mod:`sim_ecu.inject`) the virtual bench applies to its frames. A
    fault that breaks lockstep sensor sets switches a run without an explicit ``mode`` to
    realtime (with ``mode="lockstep"`` it is an error).
    """
    t_wall = time.perf_counter()
    out = prepare_out_dir(out_dir)
    node, labels = _with_scenario(node or load_node_config(), scenario, out)
    node = _snapshot_inputs(node, out)
    faults = None
    if inject:
        from sim_ecu.inject import Injector

        faults = Injector(list(inject), BusCodec(node.dbc or default_dbc_path()))  # bad SPEC: one line, before any bus
        from sim_ecu.plant_params import load_plant

        run_s = node.ecu.duration_s if node.ecu.duration_s is not None else load_plant(node.plant).duration_s
        faults.check_run(run_s, node.ecu.supervisor)
        breaking = faults.breaks_lockstep()
        if breaking and (mode or node.timing.mode) == "lockstep":
            if mode == "lockstep":
                raise UserError(f"softhil: fault {breaking[0]!r} breaks lockstep sensor sets (the controller only runs on complete sets): use --mode realtime")
            LOG.warning("fault %r needs realtime timing: running --mode realtime", breaking[0])
            mode = "realtime"
    if injector is not None and interface == "auto":
        interface = "virtual"  # a test's frame injector lives in this process
    interface = resolve_interface(interface, mode or node.timing.mode)
    node, ctrl_cfg = _prepare(node, interface, mode, law)
    if injector is not None and (interface != "virtual" or node.timing.mode != "lockstep"):
        raise UserError("softhil: frame injection needs --interface virtual in lockstep mode")
    for stale in ("ctrl_trace.csv", "ecu_truth.csv", "metrics.json", "trace.csv", "ctrl_result.json", "ecu_result.json",
                  "softhil_bench_config.yaml"):
        (out / stale).unlink(missing_ok=True)
    stop = stop if stop is not None else StopFlag()
    if interface == "virtual":
        _write_run_config(node, out)  # for the replay of this run (the two-process path writes it for its nodes)
        ctrl, ecu, timing = _run_virtual(node, ctrl_cfg, out, stop, injector, faults)
    else:
        ctrl, ecu, timing = _run_processes(node, out, stop, timeout_s, [s.text for s in faults.specs] if faults else ())
    trace = join_traces(out / "ctrl_trace.csv", out / "ecu_truth.csv", ctrl_cfg, node.timing.mode)
    metrics = compute_metrics(trace.data, ctrl_cfg, ctrl_cfg.law, params=metrics_params, sensor_tare=ctrl.get("sensor_tare"), **labels)
    if not metrics["shift_started"] and ctrl.get("armed_cycles") == 0:  # say first why: it never armed
        why = ((ctrl.get("rx_stats") or {}).get("safety") or {}).get("arm_refused", {}).get("reason")
        metrics["no_shift_reason"] = f"the controller never armed{f' ({why})' if why else ''}; {metrics.get('no_shift_reason')}"
    if stop.exit_code is not None:  # stopped by a signal: the results are partial, a missing shift is no finding
        metrics["interrupted"] = True
        if not metrics["shift_started"]:
            metrics["no_shift_reason"] = f"interrupted by {stop.reason} before the shift request"
    files = {
        "metrics": out / "metrics.json",
        "trace": write_trace_csv(trace.data, out / "trace.csv"),
        "runlog": out / f"{node.runlog.name}{RUNLOG_SUFFIX[node.runlog.format]}",
        "rx_stats": out / "rx_stats.json",
    }
    files["metrics"].write_text(json.dumps(metrics, indent=2) + "\n", encoding="utf-8")
    (out / "timing.json").write_text(json.dumps(timing, indent=2) + "\n", encoding="utf-8")
    if plot:
        png = _plot(trace, out / "shift.png", f"soft-HIL up-shift ({interface}, {node.timing.mode}), law = {ctrl_cfg.law}")
        if png is not None:
            files["plot"] = Path(png)
    return SoftHilResult(metrics, trace, out, files, ctrl, ecu, timing, time.perf_counter() - t_wall, interface,
                         node.timing.mode)  # fmt: skip


# -- CLI ----------------------------------------------------------------------------------


def _inject_specs(args: argparse.Namespace) -> list[str]:
    from sim_ecu.inject import load_specs

    specs = [s.text for path in args.inject_file for s in load_specs(path)]
    return specs + list(args.inject)


def format_safety(ctrl: dict[str, Any], ecu: dict[str, Any]) -> str:
    """The injected faults and what the safety layer did (for ``softhil --inject``)."""
    lines = []
    for f in ecu.get("rx_stats", {}).get("inject", {}).get("faults", []):
        lines.append(f"fault {f['spec']}: {f['affected']} frames affected")
    s = ctrl.get("rx_stats", {}).get("safety", {})
    for tr in s.get("transitions", []):
        lines.append(f"  t = {tr['t_s']:.4f} s: {tr['from']} -> {tr['to']} ({tr['reason']})")
    lines.append(f"safety: state {s.get('state')}, fault bits 0x{s.get('fault_bits', 0):04X} ({s.get('fault')}); "
                 f"bench {ecu.get('state')}" + (f" ({ecu['safe_reason']})" if ecu.get("safe_reason") else ""))
    return "\n".join(lines)


def _softhil_cmd(args: argparse.Namespace) -> int:
    from brdct_hil.metrics import load_metrics_config, run_verdict
    from brdct_hil.scenario import apply_scenario, load_scenario

    node = load_node_config(args.config)
    inject = _inject_specs(args)
    params = load_metrics_config(args.metrics_config)
    sc = load_scenario(args.scenario) if args.scenario is not None else None  # a bad file: one line, before any bus
    stop = StopFlag()
    with stop_on_signals(stop, until_exit=True):
        try:
            res = run_softhil(node, args.out, interface=args.interface, mode=args.mode, law=args.law, plot=not args.no_plot, stop=stop,
                              inject=inject, scenario=args.scenario, metrics_params=params)  # fmt: skip
        except UserError as exc:
            if stop.exit_code is None:
                raise
            print(f"brdct-hil softhil: stopped by {stop.reason} before there were results ({exc})", file=sys.stderr)
            return stop.exit_code
    reference = None
    if args.compare_offline:
        from brdct_hil.simulate import run_offline
        from sim_ecu.plant_params import load_plant

        ctrl_cfg, plant_cfg = load_controller(node.controller), load_plant(node.plant)
        if sc is not None:
            ctrl_cfg, plant_cfg = apply_scenario(sc, ctrl_cfg, plant_cfg, str(args.scenario))
        law = res.metrics["law"]
        off = run_offline(replace(ctrl_cfg, law=law), plant_cfg)
        reference = compute_metrics(off.data, ctrl_cfg, law, params=params, scenario=res.metrics["scenario"],
                                    sensor_set=res.metrics["sensor_set"], max_sensitivity_db=res.metrics["max_sensitivity_db"])  # fmt: skip
        (res.out_dir / "offline_metrics.json").write_text(json.dumps(reference, indent=2) + "\n", encoding="utf-8")
    print(f"soft-HIL up-shift on {res.interface} ({res.mode}): {res.controller['cycles']} controller cycles, "
          f"{res.ecu['cycles']} bench cycles, {res.wall_s:.1f} s wall")
    print(format_metrics_table(res.metrics, reference))
    for name in ("controller", "ecu"):
        line = format_timing(name, res.timing.get(name))
        if line:
            print(line)
    print(format_rx_stats(res.controller["rx_stats"]))
    if inject:
        print(format_safety(res.controller, res.ecu))
    print("wrote " + ", ".join(str(p) for p in res.files.values()))
    bounds = params.bounds.merged(sc.bounds if sc is not None else None) if args.check else None
    first = res.controller.get("rx_stats", {}).get("safety", {}).get("first_fault")
    # the supervisor's stop ends every run; "none": no fault at all (a controller that never armed is no safe state)
    safe = first if first not in (None, "none", "SUPERVISOR_STOP") else None
    verdict = 0 if res.metrics.get("interrupted") else run_verdict(res.metrics, bounds, "softhil", safe_state=safe)
    ctrl_failure, ecu_failure = res.controller.get("failure"), res.ecu.get("failure")
    failure = "; ".join(why for why in (ctrl_failure and f"controller: {ctrl_failure}", ecu_failure) if why)
    return exit_status("softhil", stop, failure or None) or verdict


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "softhil",
        help="soft-HIL: controller service + virtual bench ECU over CAN, default up-shift, metrics",
        description="Run the default 1->2 up-shift with the controller and the virtual bench meeting only on a CAN bus "
        "(python-can virtual in one process, or udp_multicast as two processes); write metrics.json, trace.csv, "
        "shift.png, the run log and rx_stats.json.",
    )
    p.add_argument("--interface", choices=INTERFACE_CHOICES, default="auto",
                   help="bus (default auto: virtual, one process, in lockstep; udp_multicast, two processes, in realtime)")
    p.add_argument("--out", type=out_dir_arg, default=DEFAULT_OUT, metavar="DIR", help=f"output folder (default {DEFAULT_OUT})")
    p.add_argument("--law", choices=LAWS, default=None, help="composite law (default: from the controller config)")
    p.add_argument("--mode", choices=MODES, default=None, help="timing mode (default: from the config, lockstep)")
    p.add_argument("--config", type=Path, default=None, metavar="FILE", help="node config (default config/softhil.yaml)")
    p.add_argument("--compare-offline", action="store_true", help="also run `simulate` and print both columns")
    p.add_argument("--no-plot", action="store_true", help="skip the PNG")
    p.add_argument("--inject", action="append", default=[], metavar="SPEC",
                   help="fault injected by the virtual bench, repeatable: KIND:TARGET[:key=val,...]@START+DURATION, "
                   "e.g. drop:BENCH_SPEED:rate=1.0@1.2s+0.3s (kinds: see sim_ecu/inject.py)")
    p.add_argument("--inject-file", action="append", default=[], type=Path, metavar="FILE",
                   help="YAML file with a top-level 'inject:' list of fault SPECs, repeatable")
    add_scenario_arguments(p)
    p.set_defaults(func=_softhil_cmd)

"""Realtime service benchmark: the controller at 1 kHz in its own process, printed as JSON.

    python benchmarks/realtime.py [--duration 60] [--out DIR] [--runs quiet,stress,rt_off] [--cpu N]

Each run is a two-process soft-HIL on ``udp_multicast`` (loopback only): ``brdct-hil sim-ecu`` (the
virtual bench, realtime, SCHED_FIFO 70 on the other CPU) and ``brdct-hil run`` (the controller,
``timing.trigger: sensor_set``, run log BLF + decoded CSV and ``ctrl_trace.csv`` on), for
``--duration`` seconds of bench time (the up-shift in the first 2.6 s, then second gear):

* ``quiet``: the controller with its realtime set-up (SCHED_FIFO 80, pinned to ``--cpu``,
  ``mlockall``, GC frozen, ``cpu_dma_latency_us: 0``; ``required: true``);
* ``stress``: the same while ``stress-ng --cpu 2`` runs (installed with apt-get when missing);
* ``rt_off``: the same as quiet with the controller's realtime set-up off (SCHED_OTHER, no pinning).

Per run: ``cycles``, ``overruns``, ``skipped``, ``writer_drops``, ``safety_trips`` (trips of the safety
layer other than the supervisor's final stop), ``wake_lateness_us`` (cycle start - the moment the
sensor set was complete, or - the deadline on a fallback cycle), ``cycle_us`` (the cycle's work:
rx checks, core, gate, encode, send, and handing the run log and trace rows to the writer),
``rx_tx_us`` (last frame of the set returned by ``recv`` -> CTRL_CMD handed to the socket), each
``{"p50", "p99", "p999", "max"}``; also ``rx_tx_kernel_us`` (from the kernel's receive timestamp),
``fallbacks``, the shift metrics and their largest deviation from a lockstep run.

Every FIFO loop here sleeps until its next frame or deadline (no busy-wait), the kernel's RT
throttling and ``RLIMIT_RTTIME`` (runaway_ms) bound it, and every process has a wall-clock limit.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from brdct_hil.bus.interfaces import load_node_config, node_config_to_mapping  # noqa: E402
from brdct_hil.nodes.realtime import RealtimeConfig  # noqa: E402

RUNS = ("quiet", "stress", "rt_off")
#: Shift metrics compared with lockstep (relative deviation).
SHIFT_KEYS = ("rms_slip_error_rad_s", "rms_drive_torque_error_nm", "tp_duration_s", "ip_duration_s", "shift_time_s",
              "friction_energy_c2_j", "peak_jerk_m_s3")  # fmt: skip


def _tail(p: dict[str, Any] | None) -> dict[str, float | None]:
    p = p or {}
    return {k: (None if p.get(src) is None else round(p[src], 1)) for k, src in
            (("p50", "p50"), ("p99", "p99"), ("p999", "p99.9"), ("max", "max"))}  # fmt: skip


def _configs(out: Path, duration_s: float, rt_on: bool, cpu: int, other_cpu: int) -> tuple[Path, Path]:
    rnd = random.SystemRandom()
    node = load_node_config()
    node = dataclasses.replace(
        node,
        bus=dataclasses.replace(node.bus, interface="udp_multicast", channel=f"239.255.{rnd.randrange(1, 255)}.{rnd.randrange(1, 255)}",
                                options={"port": rnd.randrange(20000, 60000)}),
        timing=dataclasses.replace(node.timing, mode="realtime", trigger="sensor_set"),
        ecu=dataclasses.replace(node.ecu, duration_s=duration_s),
        timeouts=dataclasses.replace(node.timeouts, start_s=60.0),
    )  # fmt: skip
    ctrl = dataclasses.replace(node, realtime=RealtimeConfig(enabled=rt_on, policy="fifo", priority=80, cpus=[cpu], mlockall=True,
                                                             gc="freeze", required=True, cpu_dma_latency_us=0))  # fmt: skip
    ecu = dataclasses.replace(node, realtime=RealtimeConfig(enabled=True, policy="fifo", priority=70, cpus=[other_cpu], mlockall=True,
                                                            gc="freeze", required=False))  # fmt: skip
    paths = []
    for name, cfg in (("ctrl", ctrl), ("ecu", ecu)):
        p = out / f"{name}_config.yaml"
        p.write_text(yaml.safe_dump(node_config_to_mapping(cfg), sort_keys=False), encoding="utf-8")
        paths.append(p)
    return paths[0], paths[1]


def _stress(duration_s: float) -> subprocess.Popen[bytes]:
    if shutil.which("stress-ng") is None:
        print("realtime benchmark: installing stress-ng (apt-get install -y stress-ng)", file=sys.stderr)
        subprocess.run(["apt-get", "install", "-y", "stress-ng"], check=False, capture_output=True, timeout=600)
        if shutil.which("stress-ng") is None:
            raise SystemExit("realtime benchmark: stress-ng is not installed (apt-get install stress-ng)")
    return subprocess.Popen(["stress-ng", "--cpu", "2", "--timeout", f"{int(duration_s) + 60}s", "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip


def _run_pair(out: Path, duration_s: float, rt_on: bool, cpu: int, other_cpu: int) -> tuple[dict[str, Any], dict[str, Any]]:
    ctrl_cfg, ecu_cfg = _configs(out, duration_s, rt_on, cpu, other_cpu)
    base = [sys.executable, "-m", "brdct_hil"]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    procs = {}
    for name in ("run", "sim-ecu"):
        (out / f"{name}.json").unlink(missing_ok=True)
    for stale in ("ctrl_trace.csv", "ecu_truth.csv"):
        (out / stale).unlink(missing_ok=True)
    for name, cfg in (("sim-ecu", ecu_cfg), ("run", ctrl_cfg)):
        with open(out / f"{name}.stderr.txt", "wb") as err:
            procs[name] = subprocess.Popen([*base, name, "--config", str(cfg), "--out", str(out), "--json-result", str(out / f"{name}.json")],
                                           stdout=subprocess.DEVNULL, stderr=err, env=env)  # fmt: skip
    deadline = time.monotonic() + duration_s + 180.0
    try:
        while any(p.poll() is None for p in procs.values()) and time.monotonic() < deadline:
            time.sleep(0.2)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
    results = []
    for name in ("run", "sim-ecu"):
        path = out / f"{name}.json"
        if not path.is_file():
            raise SystemExit(f"realtime benchmark: brdct-hil {name} wrote no result: "
                             + (out / f"{name}.stderr.txt").read_text(errors="replace")[-400:])  # fmt: skip
        results.append(json.loads(path.read_text(encoding="utf-8")))
    return results[0], results[1]


def _shift_metrics(out: Path) -> dict[str, Any]:
    from brdct_hil.metrics import compute_metrics
    from brdct_hil.params import load_controller
    from brdct_hil.softhil import join_traces

    cfg = load_controller()
    trace = join_traces(out / "ctrl_trace.csv", out / "ecu_truth.csv", cfg, "realtime")
    return compute_metrics(trace.data, cfg, cfg.law)


def _lockstep_metrics(out: Path) -> dict[str, Any]:
    from brdct_hil.softhil import run_softhil

    return run_softhil(out_dir=out, plot=False).metrics


def _deviation(m: dict[str, Any], ref: dict[str, Any]) -> dict[str, float | None]:
    dev = {}
    for k in SHIFT_KEYS:
        a, b = m.get(k), ref.get(k)
        dev[k] = None if not isinstance(a, (int, float)) or not isinstance(b, (int, float)) or b == 0 else round(abs(a - b) / abs(b) * 100, 2)
    return dev


def one_run(kind: str, out: Path, duration_s: float, cpu: int, other_cpu: int, reference: dict[str, Any]) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    stress = _stress(duration_s) if kind == "stress" else None
    try:
        if stress is not None:
            time.sleep(1.0)
        ctrl, ecu = _run_pair(out, duration_s, kind != "rt_off", cpu, other_cpu)
    finally:
        if stress is not None:
            stress.send_signal(signal.SIGTERM)
            try:
                stress.wait(10)
            except subprocess.TimeoutExpired:
                stress.kill()
                stress.wait()
    t = ctrl.get("timing") or {}
    safety = ctrl["rx_stats"]["safety"]
    trips = [tr for tr in safety["transitions"] if tr["to"] == "fault" and "supervisor stop" not in tr["reason"]]
    metrics = _shift_metrics(out)
    dev = _deviation(metrics, reference)
    return {
        "cycles": t.get("ticks"),
        "overruns": t.get("overruns"),
        "skipped": t.get("skipped"),
        "writer_drops": ctrl.get("writer_drops"),
        "safety_trips": len(trips),
        "wake_lateness_us": _tail(t.get("wake_lateness_us")),
        "cycle_us": _tail(t.get("work_us")),
        "rx_tx_us": _tail(t.get("rx_tx_us")),
        "rx_tx_kernel_us": _tail(t.get("rx_tx_kernel_us")),
        "triggered": t.get("triggered"),
        "fallbacks": t.get("fallbacks"),
        "late_sets": t.get("late_sets"),
        "trip_reasons": [tr["reason"] for tr in trips][:3],
        "realtime": ctrl["rx_stats"].get("realtime"),
        "end_reason": ctrl.get("end_reason"),
        "failure": ctrl.get("failure"),
        "bench": {"state": ecu.get("state"), "safe_reason": ecu.get("safe_reason"), "overruns": (ecu.get("timing") or {}).get("overruns"),
                  "writer_drops": ecu["rx_stats"].get("writer", {}).get("writer_drops")},
        "shift_deviation_pct_vs_lockstep": dev,
        "shift_max_deviation_pct": max((v for v in dev.values() if v is not None), default=None),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="seconds of bench time per run (default 60: 60 000 cycles)")
    ap.add_argument("--out", type=Path, default=Path("out/bench_realtime"))
    ap.add_argument("--runs", default=",".join(RUNS), help=f"comma-separated subset of {','.join(RUNS)}")
    cpus = sorted(os.sched_getaffinity(0))
    ap.add_argument("--cpu", type=int, default=cpus[-1], help="the controller's CPU (default the last one)")
    args = ap.parse_args(argv)
    other = next((c for c in cpus if c != args.cpu), args.cpu)
    runs = [r for r in args.runs.split(",") if r]
    bad = [r for r in runs if r not in RUNS]
    if bad:
        ap.error(f"--runs: unknown {bad}")
    reference = _lockstep_metrics(args.out / "lockstep")
    doc: dict[str, Any] = {}
    for kind in runs:
        print(f"realtime benchmark: {kind}, {args.duration:g} s ...", file=sys.stderr)
        doc[kind] = one_run(kind, args.out / kind, args.duration, args.cpu, other, reference)
    doc["_meta"] = {"duration_s": args.duration, "controller_cpu": args.cpu, "bench_cpu": other, "loadavg_at_end": os.getloadavg(),
                    "python": sys.version.split()[0], "cpus": os.cpu_count()}  # fmt: skip
    text = json.dumps(doc, indent=2)
    (args.out / "realtime.json").write_text(text + "\n", encoding="utf-8")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())

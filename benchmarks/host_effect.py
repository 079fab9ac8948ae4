"""How much of the realtime cycle is the host, not the code: the same service cycle timed under four
patterns of the machine's activity, printed as JSON.

    python benchmarks/host_effect.py [--cpu N] [--repeat R] [--qos]

The controller's service cycle (:meth:`brdct_hil.service.ControllerService.cycle`: RX checks, core,
TX gate, encode and send, trace row; run log off) is timed over the default lockstep soft-HIL on the
virtual bus (2600 cycles), the process pinned to ``--cpu``:

* ``other_idle``: nothing else runs;
* ``other_busy``: a Python busy loop pinned to the other CPU;
* ``other_periodic_1khz``: a process on the other CPU that sleeps 0.8 ms and works 0.2 ms, repeatedly
  (the bench ECU's pattern in the two-process realtime run);
* ``sleep_before_cycle``: the loop itself sleeps 0.8 ms before each cycle (the realtime loop's
  pattern: it waits for the next sensor set), the other CPU idle.

On the 2-core VMs this project is measured on (p50; three runs without, two with): other_idle 72-78 us,
other_busy 72-77, other_periodic_1khz 72-127, sleep_before_cycle 103-176 (the effect varies with the
host; p99 477-512 in two of the runs); with a
``cpu_dma_latency`` request of 0 us held (``--qos``; the realtime set-up's ``cpu_dma_latency_us``)
72-79, 72-80, 73-83 and 86-96 (p99 284-291). A loop that sleeps between cycles runs them from cold
(the vCPU halts when idle): part of why ``benchmarks/realtime.py``'s cycle work is above the lockstep
figure. ``--qos`` holds that request
(0 us) through the realtime set-up for the whole run. Each helper process has
a wall-clock limit and is killed when its condition ends.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from brdct_hil.bus.timing import percentiles  # noqa: E402

CONDITIONS = ("other_idle", "other_busy", "other_periodic_1khz", "sleep_before_cycle")

#: Helper loops on the other CPU; each ends by itself after its limit (argv[1] seconds) and is killed when done.
_BUSY = (
    "import sys, time\n"
    "end = time.monotonic() + float(sys.argv[1])\n"
    "while time.monotonic() < end:\n"
    "    pass\n"
)
_PERIODIC = (
    "import sys, time\n"
    "stop = time.monotonic() + float(sys.argv[1])\n"
    "while time.monotonic() < stop:\n"
    "    time.sleep(0.0008)\n"
    "    end = time.perf_counter() + 0.0002\n"
    "    while time.perf_counter() < end:\n"
    "        pass\n"
)


def _helper(code: str, cpu: int, limit_s: float) -> subprocess.Popen[bytes]:
    """``code`` in its own interpreter pinned to ``cpu`` (no wrapper process: killing it kills the loop)."""
    return subprocess.Popen([sys.executable, "-c", code, str(limit_s)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            preexec_fn=lambda: os.sched_setaffinity(0, {cpu}))  # fmt: skip


def time_cycles(sleep_s: float) -> list[float]:
    """The service cycle's durations [s] over one lockstep soft-HIL shift (run log off)."""
    from brdct_hil import softhil
    from brdct_hil.bus.interfaces import load_node_config
    from brdct_hil.bus.timing import StopFlag
    from brdct_hil.service import ControllerService

    node = load_node_config()
    node = dataclasses.replace(node, runlog=dataclasses.replace(node.runlog, enabled=False))
    node, ctrl_cfg = softhil._prepare(node, "virtual", "lockstep", None)
    samples: list[float] = []
    orig = ControllerService.cycle
    pc = time.perf_counter

    def cycle(self, t_s, k, t_rx=None):  # type: ignore[no-untyped-def]
        if sleep_s:
            time.sleep(sleep_s)
        t = pc()
        out = orig(self, t_s, k, t_rx)
        samples.append(pc() - t)
        return out

    ControllerService.cycle = cycle  # type: ignore[method-assign]
    try:
        with tempfile.TemporaryDirectory() as tmp:
            softhil._run_virtual(node, ctrl_cfg, Path(tmp), StopFlag(), None)
    finally:
        ControllerService.cycle = orig  # type: ignore[method-assign]
    return samples


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    cpus = sorted(os.sched_getaffinity(0))
    ap.add_argument("--cpu", type=int, default=cpus[-1], help="the measured process's CPU (default the last one)")
    ap.add_argument("--repeat", type=int, default=2, help="shifts per condition (default 2)")
    ap.add_argument("--qos", action="store_true", help="hold a 0 us /dev/cpu_dma_latency request meanwhile (needs root)")
    args = ap.parse_args(argv)
    if len(cpus) < 2:
        raise SystemExit("host_effect benchmark: needs two CPUs")
    other = next(c for c in cpus if c != args.cpu)
    os.sched_setaffinity(0, {args.cpu})
    from brdct_hil.nodes.realtime import RealtimeConfig, apply_realtime

    from brdct_hil.errors import UserError

    try:
        session = apply_realtime(RealtimeConfig(enabled=args.qos, policy="other", mlockall=False, gc="normal",
                                                cpu_dma_latency_us=0, required=True))  # fmt: skip
    except UserError as exc:
        raise SystemExit(f"host_effect benchmark: --qos: {exc}") from None
    with session:
        doc = _measure(other, args.repeat)
    doc["_meta"] = {"cpu": args.cpu, "other_cpu": other, "qos_0us": args.qos, "python": platform.python_version(),
                    "loadavg": os.getloadavg()}  # fmt: skip
    print(json.dumps(doc, indent=2))
    return 0


def _measure(other: int, repeat: int) -> dict[str, object]:
    time_cycles(0.0)  # warm-up: imports, the numba cache, the DBC
    doc: dict[str, object] = {}
    for cond in CONDITIONS:
        print(f"host_effect benchmark: {cond} ...", file=sys.stderr)
        helper = {"other_busy": _BUSY, "other_periodic_1khz": _PERIODIC}.get(cond)
        proc = _helper(helper, other, 120.0) if helper else None
        try:
            if proc is not None:
                time.sleep(0.3)
            samples: list[float] = []
            for _ in range(repeat):
                samples += time_cycles(0.0008 if cond == "sleep_before_cycle" else 0.0)
        finally:
            if proc is not None:
                proc.kill()
                proc.wait()
        tail = percentiles([v * 1e6 for v in samples])
        doc[cond] = {"cycles": len(samples), "cycle_us": {k: None if tail.get(src) is None else round(tail[src], 1)
                                                          for k, src in (("p50", "p50"), ("p99", "p99"), ("max", "max"))}}  # fmt: skip
    return doc


if __name__ == "__main__":
    sys.exit(main())

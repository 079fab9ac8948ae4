"""Cost of one campaign shift, printed as JSON.

    python benchmarks/campaign.py [--shifts N] [--baseline-shifts M]

Measures, in one process on one core and interleaved so that all three share the machine's load:

* ``fast``: :func:`brdct_hil.simulate.run_offline` as a campaign worker runs it (the plant's
  integration compiled by numba when installed, the loop-shaping design synthesised once per
  controller configuration); the numba compile (or cache load) is timed apart (``jit_load_s``);
* ``reference``: the same code with the plant on its pure-Python path (``compiled=False``);
* ``baseline``: the frozen copy of the shift before these changes (``benchmarks/frozen_shift.py``:
  the Python plant step, one dict row per sample, the design synthesised every shift).

Times are the process's CPU seconds (what one core spends, robust to a loaded machine; the wall
times are given too). BLAS runs one thread (``brdct_hil`` sets ``OPENBLAS_NUM_THREADS=1`` unless
set): with OpenBLAS's default threads the baseline's per-shift design woke worker threads whose
spinning counted as CPU (0.81 s CPU for 0.70 s wall), which flattered the speed-up by ~40 %. Keys: ``shifts_per_s_per_core`` (1 / fast CPU s per shift), ``speedup``
(baseline / fast), ``speedup_vs_reference``, ``speedup_wall``, ``realtime_factor`` (simulated s
per CPU s), ``cpu_s_per_shift`` / ``wall_s_per_shift`` (median of each), ``metrics_s_per_run`` (``compute_metrics`` of a campaign row after the first),
``metrics_max_rel_diff`` (fast vs baseline, over the default metrics), ``loadavg``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from brdct_hil.metrics import compute_metrics  # noqa: E402
from brdct_hil.params import load_controller  # noqa: E402
from brdct_hil.simulate import run_offline  # noqa: E402
from sim_ecu import plant_kernel  # noqa: E402
from sim_ecu.plant_params import load_plant  # noqa: E402

import frozen_shift  # noqa: E402


def _timed(fn):  # type: ignore[no-untyped-def]
    """``((cpu_s, wall_s), result)``: CPU time of this process (what one dedicated core spends)."""
    c0, t0 = time.process_time(), time.perf_counter()
    out = fn()
    return (time.process_time() - c0, time.perf_counter() - t0), out


def max_rel_diff(a: dict, b: dict) -> float:  # type: ignore[type-arg]
    """Largest relative difference over the numeric metrics both sides have."""
    worst = 0.0
    for k, va in a.items():
        vb = b.get(k)
        if isinstance(va, bool) or not isinstance(va, (int, float)) or not isinstance(vb, (int, float)):
            if va != vb:
                return math.inf
            continue
        if math.isnan(va) and math.isnan(vb):
            continue
        worst = max(worst, abs(va - vb) / max(abs(va), 1e-12))
    return worst


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shifts", type=int, default=12, help="fast shifts timed (default 12)")
    ap.add_argument("--baseline-shifts", type=int, default=4, help="baseline and reference shifts timed (default 4)")
    args = ap.parse_args(argv)
    ctrl, plant = load_controller(), load_plant()
    law = ctrl.law
    (_, jit_load_s), _ = _timed(plant_kernel.compiled)
    compiled = plant_kernel.compiled() is not None
    run_offline(ctrl, plant, duration_s=0.01)  # warm-up: first dispatch, design memo, imports
    fast: list[float] = []
    ref: list[float] = []
    base: list[float] = []
    fast_m = base_m = None
    per_round = max(1, args.shifts // max(1, args.baseline_shifts))
    while len(base) < args.baseline_shifts or len(fast) < args.shifts:
        if len(base) < args.baseline_shifts:
            dt, tr = _timed(lambda: frozen_shift.run_offline_frozen(ctrl, plant))
            base.append(dt)
            base_m = base_m or compute_metrics(tr.data, ctrl, law)
            dt, _ = _timed(lambda: run_offline(ctrl, plant, compiled=False))
            ref.append(dt)
        for _ in range(per_round):
            if len(fast) < args.shifts:
                dt, tr = _timed(lambda: run_offline(ctrl, plant))
                fast.append(dt)
                fast_m = fast_m or compute_metrics(tr.data, ctrl, law)
    s_fast, s_ref, s_base = (statistics.median(c for c, _ in v) for v in (fast, ref, base))
    w_fast, w_ref, w_base = (statistics.median(w for _, w in v) for v in (fast, ref, base))
    metrics_s = statistics.median(_timed(lambda: compute_metrics(tr.data, ctrl, law))[0][0] for _ in range(3))
    out = {
        "shifts_per_s_per_core": round(1.0 / s_fast, 2),
        "speedup": round(s_base / s_fast, 2),
        "speedup_vs_reference": round(s_ref / s_fast, 2),
        "realtime_factor": round(plant.duration_s / s_fast, 1),
        "cpu_s_per_shift": {"fast": round(s_fast, 4), "reference": round(s_ref, 4), "baseline": round(s_base, 4)},
        "wall_s_per_shift": {"fast": round(w_fast, 4), "reference": round(w_ref, 4), "baseline": round(w_base, 4)},
        "speedup_wall": round(w_base / w_fast, 2),
        "metrics_s_per_run": round(metrics_s, 4),
        "shifts_timed": {"fast": len(fast), "reference": len(ref), "baseline": len(base)},
        "compiled": compiled,
        "jit_load_s": round(jit_load_s, 2),
        "metrics_max_rel_diff": max_rel_diff(base_m or {}, fast_m or {}),
        "blas_threads": os.environ.get("OPENBLAS_NUM_THREADS"),
        "loadavg": [round(v, 2) for v in os.getloadavg()],
        "cpus": os.cpu_count(),
    }
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

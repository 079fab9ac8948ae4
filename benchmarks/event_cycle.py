"""The event-triggered realtime cycle under scripted bench disturbances, printed as JSON.

    python benchmarks/event_cycle.py [--random N] [--seed S]

The controller service runs in realtime on a scripted bus with a fake clock (deterministic: the
harness of ``tests/test_event_cycle.py``), the bench sending a set per 1 ms period. Cases: bench
stalls of 1-34 periods (nothing sent, then its counters go on one per set sent), at BENCH_STATUS
periods and not, repeated; stalls with a lasting phase shift and with a set's frames spread out;
partial and lost sets after a stall; counter jumps (a restart); FIFO bursts of late sets; pairs of
late sets; the cycle's own work delaying the reading; and ``N`` random runs (stalls, jitter: 30 % of sets late by up to 0.9 ms, bursts, 2 % of frames lost).

Per case: ``fallbacks``, ``k_minus_periods`` (core steps minus periods of time: one core step per
period means ~0), ``min_gap_ms`` (closest two CTRL_CMDs: never two cycles in one period), ``fault``.
Summary: totals and the worst case of each figure. About 0.1 s per case.
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import tempfile
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from brdct_hil.bus.contract import SENSOR_SET, FaultBit  # noqa: E402
from brdct_hil.params import load_controller  # noqa: E402
from tests.test_event_cycle import _scripted_run  # noqa: E402

PERIOD_S = 0.001


def run(*, sets: int = 300, late_ms: dict[int, float] | None = None, stalled: Any = (), lost: Any = (),
        drop: dict[int, set[str]] | None = None, jump: dict[int, int] | None = None, spread_ms: float = 0.0,
        work_ms: float = 0.0) -> dict[str, Any]:  # fmt: skip
    """One scripted run: ``late_ms`` k -> ms late; ``stalled``: periods the bench sends nothing (its counters stay);
    ``lost``: sets sent and lost (counters move on); ``drop`` k -> frames of that set lost; ``jump`` k -> counter
    offset from k on; ``spread_ms``: each frame that much after the one before; ``work_ms``: each cycle takes that long."""
    with tempfile.TemporaryDirectory(prefix="event-cycle-") as tmp:
        svc, elapsed = _scripted_run(Path(tmp), load_controller(), late_ms=late_ms or {}, sets=sets, stalled=frozenset(stalled),
                                     lost=frozenset(lost), drop=drop, jump=jump, spread_ms=spread_ms, work_ms=work_ms)  # fmt: skip
    bus = svc.bus
    start = bus.clock.t - elapsed
    t = svc.timing() or {}
    cid = svc.codec.frame_id("CTRL_CMD")
    sends = [ts for ts, m in bus.sent if m.arbitration_id == cid and start + 0.09 < ts < start + (sets - 20) * PERIOD_S]
    gaps = [b - a for a, b in zip(sends, sends[1:])]
    return {"fallbacks": t.get("fallbacks"), "late_sets": t.get("late_sets"), "k_minus_periods": round(svc.k - elapsed / PERIOD_S, 1),
            "min_gap_ms": round(min(gaps) * 1e3, 3) if gaps else None, "fault": int(svc.fault & ~FaultBit.SUPERVISOR_STOP)}  # fmt: skip


def scripted_cases() -> dict[str, dict[str, Any]]:
    cases: dict[str, dict[str, Any]] = {}
    for st in (1, 2, 3, 18, 34):
        for s0 in (103, 105, 109, 110):
            cases[f"stall{st}@{s0}"] = dict(stalled=range(s0, s0 + st))
    for st in (1, 2, 3):
        for late in (0.3, 0.5, 0.55, 0.7, 0.95):
            cases[f"stall{st}+late{late}"] = dict(stalled=range(103, 103 + st), late_ms={k: late for k in range(103 + st, 300)})
            cases[f"stall{st}+late{late}alt"] = dict(stalled=range(103, 103 + st), late_ms={k: late for k in range(103 + st, 300, 2)})
    for sp in (0.03, 0.1, 0.2):
        for late in (0.0, 0.45, 0.53):
            cases[f"stall2+spread{sp}+late{late}"] = dict(stalled=range(103, 105), spread_ms=sp, late_ms={k: late for k in range(105, 300)})
    for i in range(4):
        for n in sorted(SENSOR_SET):
            cases[f"stall2+drop{n}@{105 + i}"] = dict(stalled=range(103, 105), drop={105 + i: {n}})
        cases[f"stall2+lost@{105 + i}"] = dict(stalled=range(103, 105), lost={105 + i})
    for every in (30, 7, 5, 4):
        cases[f"stall2every{every}"] = dict(stalled=[x for s in range(103, 250, every) for x in (s, s + 1)])
    cases["stall1every3"] = dict(stalled=list(range(103, 250, 3)))
    for d in (-2, -1, -3, 2, 3, 14, -18):
        cases[f"jump{d}@103"] = dict(jump={103: d})
    for dl in (1.6, 2.2, 2.6, 3.2):
        cases[f"burst{dl}"] = dict(late_ms={103 + i: max(0.0, dl - i) for i in range(int(dl) + 1)})
    for l1 in (1.5, 1.55, 1.6, 1.8):
        for l3 in (0.55, 0.7, 1.0):
            cases[f"late{l1},{l1},{l3}"] = dict(late_ms={103: l1, 104: l1, 105: l3})
    for a in (0.0, 0.2, 0.3, 0.5, 0.6, 0.8, 0.9):  # pairs: set s late a, set s + 1 late b, every 10th period
        for b in (0.1, 0.4, 0.8, 0.9):
            cases[f"pair{a},{b}"] = dict(late_ms={k: v for s in range(103, 260, 10) for k, v in ((s, a), (s + 1, max(b, a - 0.99)))})
    for late in (0.55, 0.7):  # a set lost, the next late
        cases[f"lost+late{late}"] = dict(lost=set(range(103, 260, 10)), late_ms={k: late for k in range(104, 260, 10)})
    for w in (0.2, 0.3, 0.6):  # the cycle's own work delays the reading
        cases[f"work{w}"] = dict(work_ms=w)
        for late in (0.55, 0.7):
            cases[f"work{w}+late{late}alt"] = dict(work_ms=w, late_ms={k: late for k in range(100, 250, 2)})
    return cases


def random_case(seed: int) -> dict[str, Any]:
    r = random.Random(seed)
    stalled: set[int] = set()
    for _ in range(r.randint(0, 3)):
        s = r.randint(100, 250)
        stalled |= {s, s + 1}
    late, prev, bursts = {}, -1.0, r.random() < 0.5
    for k in range(300):
        if bursts:
            j = r.choice([1.6, 1.7, 2.2]) if 100 <= k < 260 and r.random() < 0.03 else 0.0
        else:
            j = r.uniform(0, 0.9) if 100 <= k < 260 and r.random() < 0.3 else 0.0
        a = max(prev + 0.01, k + j)  # FIFO: a delayed set holds back the next
        if k not in stalled:
            prev = a
        late[k] = round(a - k, 3)
    drop = {k: {r.choice(sorted(SENSOR_SET))} for k in range(100, 260) if r.random() < 0.02}
    return dict(stalled=sorted(stalled), late_ms=late, drop=drop, spread_ms=r.choice([0.0, 0.0, 0.03]))


def summary(results: dict[str, dict[str, Any]]) -> dict[str, Any]:
    rs = list(results.values())
    gaps = [r["min_gap_ms"] for r in rs if r["min_gap_ms"] is not None]
    return {"cases": len(rs), "fallbacks": sum(r["fallbacks"] or 0 for r in rs),
            "worst_abs_k_minus_periods": max(abs(r["k_minus_periods"]) for r in rs),
            "cases_k_off_by_more_than_2": sum(abs(r["k_minus_periods"]) > 2 for r in rs),
            "min_gap_ms": min(gaps) if gaps else None, "faulted": sum(bool(r["fault"]) for r in rs)}  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--random", type=int, default=150, help="random runs (default 150)")
    ap.add_argument("--seed", type=int, default=100, help="first random seed (default 100)")
    args = ap.parse_args()
    scripted = {name: run(**kw) for name, kw in scripted_cases().items()}
    rand = {str(s): run(**random_case(s)) for s in range(args.seed, args.seed + args.random)}
    print(json.dumps({"scripted": {"summary": summary(scripted), "cases": scripted},
                      "random": {"summary": summary(rand) if rand else None, "cases": rand}}, indent=1))  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

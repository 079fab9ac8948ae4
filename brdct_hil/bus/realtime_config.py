"""The ``realtime:`` section of a node config (applied by :mod:`brdct_hil.nodes.realtime`).

A plain config type in the bus layer, beside the other node-config sections, so that the node
config does not import the node layer that applies it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

#: Scheduling policies by config name.
POLICIES = {"other": os.SCHED_OTHER, "fifo": os.SCHED_FIFO, "rr": os.SCHED_RR}
#: Garbage-collector modes.
GC_MODES = ("normal", "freeze", "disable")


@dataclass(frozen=True)
class RealtimeConfig:
    """The ``realtime:`` section of a node config."""

    enabled: bool = False  # apply the set-up at start (false: leave the process as it is)
    policy: str = "fifo"  # fifo | rr | other
    priority: int = 80  # 1..99 for fifo/rr (ignored for other)
    cpus: list[int] = field(default_factory=list)  # CPU affinity; [] = leave as is
    mlockall: bool = True  # lock current and future pages (no page faults in the loop)
    gc: str = "freeze"  # normal | freeze (gc.freeze + no automatic collection) | disable
    required: bool = False  # true: a part that cannot be applied is an error (exit 2)
    runaway_ms: float = 50.0  # a cycle (or RT run without blocking) longer than this -> SCHED_OTHER + fault
    # PM QoS: hold /dev/cpu_dma_latency at this many us while the process runs (0: no CPU idle state with a
    # wake-up latency, as cyclictest does); None: leave the machine's idle states alone. System-wide.
    cpu_dma_latency_us: int | None = None

    def check(self) -> list[tuple[str, str]]:
        errors = []
        if self.policy not in POLICIES:
            errors.append(("policy", f"must be one of {', '.join(POLICIES)}, got {self.policy!r}"))
        elif self.policy != "other" and not 1 <= self.priority <= 99:
            errors.append(("priority", f"must be within 1..99 for {self.policy}, got {self.priority}"))
        if self.gc not in GC_MODES:
            errors.append(("gc", f"must be one of {', '.join(GC_MODES)}, got {self.gc!r}"))
        if any(not isinstance(c, int) or isinstance(c, bool) or c < 0 for c in self.cpus):
            errors.append(("cpus", "must be a list of CPU numbers >= 0"))
        if not 1.0 <= self.runaway_ms <= 10_000.0:
            errors.append(("runaway_ms", "must be within 1..10000 ms"))
        lat = self.cpu_dma_latency_us
        if lat is not None and (not isinstance(lat, int) or isinstance(lat, bool) or not 0 <= lat <= 100_000):
            errors.append(("cpu_dma_latency_us", f"must be null or an integer within 0..100000 us, got {lat!r}"))
        return errors

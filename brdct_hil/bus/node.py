"""What every node on the bench bus holds (the controller service and the virtual bench ECU)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import can

from brdct_hil.bus.busload import BusLoadReport, check_bus_load
from brdct_hil.bus.codec import BusCodec, default_dbc_path
from brdct_hil.bus.interfaces import NodeConfig
from brdct_hil.bus.timing import StopFlag


class BusNode:
    """Config, bus, output folder, stop flag, clock and DBC codec of one node.

    Construction refuses a configuration whose bus load exceeds the configured limit
    (:func:`~brdct_hil.bus.busload.check_bus_load`), before anything is sent.
    """

    def __init__(
        self,
        node: NodeConfig,
        bus: can.BusABC,
        out_dir: str | Path,
        *,
        codec: BusCodec | None = None,
        stop: StopFlag | None = None,
        clock: Any = time.monotonic,
    ) -> None:
        self.node = node
        self.bus = bus
        self.out_dir = Path(out_dir)
        self.stop = stop if stop is not None else StopFlag()
        self.clock = clock
        self.codec = codec or BusCodec(node.dbc or default_dbc_path())
        self.busload: BusLoadReport = check_bus_load(
            self.codec, node.bus.bitrate, limit_percent=node.timing.busload_limit_percent
        )
        self.rt: Any = None  # the process's RealtimeSession (brdct_hil.nodes.realtime), set by the front
        self.realtime_fault: str | None = None  # why the realtime self-check dropped the loop to SCHED_OTHER

    def realtime_check(self, work_s: float, slack_s: float, n: int) -> str | None:
        """Per-cycle realtime self-check: the reason once a cycle ran away (reported once), else None.

        A cycle whose work exceeded ``realtime.runaway_ms`` (or a SIGXCPU from ``RLIMIT_RTTIME``)
        has dropped the process to SCHED_OTHER; the node turns it into a fault. Every 10th cycle
        with slack is a garbage-collector safe point.
        """
        rt = self.rt
        if rt is None or not rt.cfg.enabled:
            return None
        rt.end_cycle(work_s)
        if rt.runaway is not None and self.realtime_fault is None:
            self.realtime_fault = rt.runaway
            return rt.runaway
        if n % 10 == 0:
            rt.safe_point(slack_s)
        return None

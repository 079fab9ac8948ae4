"""Front: ``brdct-hil run``, the controller service alone on the configured bus.

On a real bench (``config/bench.yaml``: SocketCAN ``can0``, realtime) and as the controller
process of a two-process soft-HIL (:mod:`brdct_hil.softhil` on ``udp_multicast`` starts it with
``--json-result``). The service itself is :class:`brdct_hil.service.ControllerService`, imported
only when the command runs, so ``--help`` stays free of the numerical core.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

from brdct_hil.bus.interfaces import load_node_config, open_bus
from brdct_hil.bus.timing import StopFlag, exit_status, stop_on_signals
from brdct_hil.nodes.realtime import apply_realtime
from brdct_hil.outdir import out_dir_arg, prepare_out_dir

__all__ = ["format_rx_stats", "format_timing", "register", "run_service"]


def run_service(config: str | Path | None, out: str | Path | None, *, json_result: str | Path | None = None) -> int:
    """``brdct-hil run``: the controller service on the configured bus until done or a signal."""
    from brdct_hil.service import ControllerService

    node = load_node_config(config)
    out_dir = prepare_out_dir(out, "--out") if out is not None else prepare_out_dir(node.out_dir, f"{config}: out_dir")
    stop = StopFlag()
    with stop_on_signals(stop, until_exit=True):  # a second signal only repeats the stop, until the process exits
        setup = ControllerService.setup(node)  # config, DBC, bus load, feedback design checked before the bus opens
        with apply_realtime(node.realtime, timing_mode=node.timing.mode) as rt:  # not permitted: one line (exit 2 when required), before any frame
            bus = open_bus(node.bus, setup.reads())  # SocketCAN: kernel filters to the frames the controller reads
            try:
                with ControllerService(node, bus, out_dir, stop=stop, setup=setup, rt=rt) as svc:
                    svc.run()
            finally:
                bus.shutdown()
        res = svc.result()
        if json_result is not None:
            Path(json_result).write_text(json.dumps(dataclasses.asdict(res), indent=2) + "\n", encoding="utf-8")
        print(f"brdct-hil run: {res.end_reason}; {res.cycles} cycles ({res.armed_cycles} armed), phase {res.phase}, "
              f"fault bits 0x{res.fault_bits:04X}, frames rx {res.frames_rx} tx {res.frames_tx}")
        line = format_timing("timing", res.timing)
        if line:
            print(line)
        print(format_rx_stats(res.rx_stats))
        print(f"wrote {out_dir / 'rx_stats.json'}" + (f", {svc.runlog.path}" if svc.runlog is not None else ""))
        if res.core_fault is not None:  # the bench was taken to the safe state; the reason is in rx_stats.json too
            print(f"brdct-hil run: error: controller core {'raised' if res.core_raised else 'fault'}: {res.core_fault}", file=sys.stderr)
        code = exit_status("run", stop, res.failure)
        return code if code or res.core_fault is None else 1


def format_rx_stats(stats: dict[str, Any]) -> str:
    """The per-message RX table of a node's ``rx_stats`` (received, ok, CRC, counter, DLC, timeouts, lost)."""
    lines = [f"{'rx message':<16} {'recv':>6} {'ok':>6} {'crc':>5} {'cnt':>5} {'dlc':>5} {'tmo':>4} {'lost':>5}"]
    for name, s in stats.get("messages", {}).items():
        lines.append(
            f"{name:<16} {s['received']:>6} {s['ok']:>6} {s['bad_crc']:>5} {s['bad_counter']:>5} "
            f"{s['bad_dlc']:>5} {s['timeouts']:>4} {s['lost']:>5}"
        )
    unknown = stats.get("unknown_ids", {})
    lines.append("unknown IDs: " + (", ".join(f"{k} x{v}" for k, v in unknown.items()) if unknown else "none"))
    for reason, ids in stats.get("not_data_frames", {}).items():  # remote / CAN FD-mismatched / error frames
        lines.append(f"{reason.replace('_', ' ')}: " + ", ".join(f"{k} x{v}" for k, v in ids.items()))
    return "\n".join(lines)


def format_timing(name: str, t: dict[str, Any] | None) -> str | None:
    """One line of a node's realtime ticker statistics ``t`` (``None`` when there are none: lockstep)."""
    if not t:
        return None
    j, lat = t["jitter_us"], t["lateness_us"]

    def f(v: Any) -> str:
        return "-" if v is None else f"{v:.0f}"

    line = (
        f"{name}: {t['ticks']} ticks at {1e3 * t['period_s']:g} ms, overruns {t['overruns']}, skipped {t['skipped']}, "
        f"period jitter p50/p99/max {f(j['p50'])}/{f(j['p99'])}/{f(j['max'])} us, "
        f"wake lateness p50/p99 {f(lat['p50'])}/{f(lat['p99'])} us"
    )
    if t.get("rx_tx_us"):  # the controller: trigger, deadline fallbacks, cycle work and rx -> tx latency
        w, rt = t["work_us"], t["rx_tx_us"]
        lost = f", {t['lost_periods']} lost periods" if t.get("lost_periods") else ""  # (a set lost after a late one)
        line += (f"; trigger {t['trigger']} ({t['triggered']} by the set, {t['fallbacks']} deadline fallbacks{lost}), "
                 f"cycle work p50/p99 {f(w['p50'])}/{f(w['p99'])} us, rx->tx p50/p99 {f(rt['p50'])}/{f(rt['p99'])} us")
    return line


def _run_cmd(args: argparse.Namespace) -> int:
    return run_service(args.config, args.out, json_result=args.json_result)


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    r = sub.add_parser(
        "run",
        help="the controller service on a CAN bus (realtime or lockstep)",
        description="Open the configured python-can bus, run EH-DOB + law + shift logic on the bench's frames, send "
        "CTRL_CMD and CTRL_STATUS, obey SUPERVISOR_REQ; stop on the supervisor's stop request, SIGINT or SIGTERM. "
        "Exit 1 after a controller core fault (the bench is taken to the safe state; reason in rx_stats.json).",
    )
    r.add_argument("--config", type=Path, required=True, metavar="FILE", help="node config, e.g. config/bench.yaml")
    r.add_argument("--out", type=out_dir_arg, default=None, metavar="DIR", help="output folder (default: out_dir of the config)")
    r.add_argument("--json-result", type=Path, default=None, metavar="FILE", help=argparse.SUPPRESS)
    r.set_defaults(func=_run_cmd)

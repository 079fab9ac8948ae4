"""Fault matrix: every fault kind injected into a soft-HIL run, detection and safe state timed.

    python benchmarks/fault_matrix.py --out DIR [--interface auto|virtual|udp_multicast] [--jitter-s 0.005]
                                      [--only KIND ...] [--fault SPEC ...]

Each fault is one ``brdct-hil softhil --inject SPEC`` run with the bench's own run log enabled.
Timing: lockstep (simulated time, exact and immune to host load) wherever the fault leaves the
lockstep sensor sets complete (stuck, noise, out_of_range, babble, heartbeat_loss); realtime
(1 ms deadline tickers, times on the monotonic clock) for the faults that break sets on purpose
(drop, delay, corrupt_crc, freeze_counter, silence), because a lockstep controller only runs on
complete sets. ``--interface auto`` (default) runs lockstep rows in one process on ``virtual`` and
realtime rows as two processes on loopback ``udp_multicast`` (one interpreter per node: two 1 kHz
loops under one interpreter lock fall behind, see :mod:`brdct_hil.softhil`). A realtime run whose safety layer tripped *before* the fault began (the soft-HIL
host descheduled a node for longer than the freshness bound, see config/softhil.yaml) is repeated,
at most twice; the attempts are in the detail file. Written: ``DIR/fault_matrix.json``, a list
with one object per fault::

    fault          the SPEC
    detected       the controller latched a fault for it (heartbeat_loss: the bench entered its
                   own safe state, and the controller then latched BENCH_SAFE_STATE)
    detect_s       fault start -> detection (lockstep: simulated time; realtime: the monotonic clock
                   both nodes share)
    safe_state_s   fault start -> safe state reached (PMSM torque 0, actuators at the safe force,
                   CtrlMode safe; heartbeat_loss: the bench's own safe state)
    bound_s        the design bound of detect_s (see bound_for) plus the realtime jitter allowance
    frames_logged  frames that appear as sent in a run log (controller's + bench's)
    frames_sent    frames the two nodes put on the bus (bench frames after injection, babble included)
    crashed        the run raised, or a node exited non-zero

and the matrix is printed as a table; the exit code is 1 unless every fault was detected within
its bound, reached the safe state, every frame was logged and nothing crashed. Each run's
outputs stay in ``DIR/<n>_<kind>/``.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from brdct_hil.bus.codec import BusCodec, default_dbc_path  # noqa: E402
from brdct_hil.bus.contract import FaultBit  # noqa: E402
from brdct_hil.bus.interfaces import NodeConfig, load_node_config  # noqa: E402
from brdct_hil.params import load_controller  # noqa: E402
from brdct_hil.safety.config import SafetyParams, load_safety  # noqa: E402
from sim_ecu.inject import FAULT_KINDS, FaultSpec, parse_spec  # noqa: E402
from sim_ecu.plant_params import load_plant  # noqa: E402

#: One fault per kind, at times inside the up-shift (TP 0.5-1.0 s, IP 1.0-1.8 s).
DEFAULT_FAULTS: tuple[str, ...] = (
    "drop:BENCH_SPEED:rate=1.0@1.2s+0.3s",
    "delay:BENCH_TORQUE:delay_s=5ms@1.2s+0.3s",
    "corrupt_crc:BENCH_TORQUE@1.1s+0.2s",
    "freeze_counter:BENCH_ACTUATOR@1.1s+0.2s",
    "stuck:BENCH_ACTUATOR.Act2Force:value=50@1.0s+0.5s",
    "noise:BENCH_SPEED.PsSpeed:sigma=5.0@1.1s+0.2s",
    "out_of_range:BENCH_ACTUATOR.Act1Angle@1.1s+0.2s",
    "babble:0x001:rate_hz=5000@1.0s+0.2s",
    "silence:*@1.2s+0.3s",
    "heartbeat_loss:CTRL_STATUS@1.3s+0.5s",
)
KEYS = ("fault", "detected", "detect_s", "safe_state_s", "bound_s", "frames_logged", "frames_sent", "crashed")
_NON_FAULT = int(FaultBit.SUPERVISOR_STOP)


def _rows(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        return []
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def bound_for(spec: FaultSpec, params: SafetyParams, node: NodeConfig, codec: BusCodec, ctrl_rows: list[dict[str, str]], t0: float,
              time_col: str = "mono_s") -> float:  # fmt: skip
    """Design bound of the detection time of ``spec`` (without the jitter allowance).

    RX faults: ``timeout_factor * cycle`` until stale + ``hold_max_cycles`` held + 2 cycles
    (:meth:`RxChecks.detect_bound_s`), with the node config's timeout factor; a delay adds itself.
    Stuck-at: from the moment the command moved ``min_change`` away from its value at START, the
    ``frames`` count + hold + 2 cycles. Out of range: hold + 2 cycles. Noise burst: hold + 2 cycles
    of consecutive gradient violations, allowed 20 frames to occur (sigma 5 rad/s: each frame is
    implausible with p ~ 0.9). Babble: the unknown-ID level reaches its limit at ``limit / (rate -
    leak)`` + 2 cycles. Heartbeat loss: the bench's heartbeat timeout + a CTRL_STATUS period + 2
    cycles (bench cycles).
    """
    dt = load_controller(node.controller).sample_time_s
    rx = params.rx
    timeout_factor = node.rx.timeout_factor
    hold = (rx.hold_max_cycles + 2) * dt
    frame = spec.frame or "BENCH_SPEED"
    kind = spec.kind
    if kind in ("drop", "corrupt_crc", "freeze_counter", "silence", "delay"):
        b = timeout_factor * codec.cycle_time_s(frame if frame in codec.names else "BENCH_SPEED") + hold
        return b + (spec.params["delay_s"] if kind == "delay" else 0.0)
    if kind == "stuck":
        key = spec.target
        rule = params.stuck.signals[key]
        col = "force2_cmd_n" if key.endswith("Act2Force") else "force1_cmd_n"
        live = [r for r in ctrl_rows if float(r[time_col]) - t0 >= 0.0]
        anchor = float(live[0][col]) if live else 0.0
        t_exc = next((float(r[time_col]) - t0 for r in live if abs(float(r[col]) - anchor) >= rule.min_change), None)
        return (t_exc if t_exc is not None else 0.0) + (rule.frames + rx.hold_max_cycles + 2) * dt
    if kind == "out_of_range":
        return hold
    if kind == "noise":
        return 20 * dt + hold
    if kind == "babble":
        return rx.unknown_id_limit / (spec.params["rate_hz"] - rx.unknown_id_leak_per_s) + 2 * dt
    if kind == "heartbeat_loss":
        return load_plant(node.plant).heartbeat_timeout_s + codec.cycle_time_s("CTRL_STATUS") + 2 * dt
    raise ValueError(f"no bound for {kind}")


def _sent_total(summary: dict[str, Any] | None) -> int:
    return sum((summary or {}).get("tx", {}).values())


def mode_for(text: str, codec: BusCodec) -> str:
    """lockstep when the fault leaves the sensor sets complete, else realtime."""
    from sim_ecu.inject import Injector

    return "realtime" if Injector([text], codec).breaks_lockstep() else "lockstep"


def run_fault(text: str, out: Path, *, interface: str = "auto", jitter_s: float = 0.005, tail_s: float = 0.4,
              node: NodeConfig | None = None, mode: str | None = None, retries: int = 2) -> dict[str, Any]:  # fmt: skip
    """One soft-HIL run with fault ``text``; the matrix row (:data:`KEYS`) plus ``_detail``."""
    codec = BusCodec((node or load_node_config()).dbc or default_dbc_path())
    mode = mode or mode_for(text, codec)
    attempts = []
    for attempt in range(retries + 1):
        row = _run_fault_once(text, out if attempt == 0 else out.with_name(f"{out.name}_retry{attempt}"), interface=interface,
                              jitter_s=jitter_s, tail_s=tail_s, node=node, mode=mode, codec=codec)  # fmt: skip
        attempts.append(row["_detail"].get("early_trip") or row["_detail"].get("error"))
        if mode != "realtime" or not row["_detail"].get("host_stall"):
            break
    row["_detail"]["attempts"] = attempts
    row["_detail"]["mode"] = mode
    return row


def _run_fault_once(text: str, out: Path, *, interface: str, jitter_s: float, tail_s: float, node: NodeConfig | None,
                    mode: str, codec: BusCodec) -> dict[str, Any]:  # fmt: skip
    from brdct_hil.softhil import run_softhil

    spec = parse_spec(text)
    base = node or load_node_config()
    duration = spec.start_s + tail_s
    node = replace(base, ecu=replace(base.ecu, duration_s=duration, runlog=True))
    params = load_safety()
    time_col = "t_s" if mode == "lockstep" else "mono_s"
    row: dict[str, Any] = dict.fromkeys(KEYS)
    row.update(fault=text, detected=False, crashed=False, frames_logged=0, frames_sent=0)
    detail: dict[str, Any] = {}
    try:
        res = run_softhil(node, out, interface=interface, mode=mode, plot=False, inject=[text])
        ctrl, ecu = res.controller, res.ecu
    except Exception as exc:  # noqa: BLE001 - a crash is a result here
        row["crashed"] = True
        detail["error"] = f"{type(exc).__name__}: {exc}"
        ctrl = json.loads((out / "ctrl_result.json").read_text()) if (out / "ctrl_result.json").is_file() else {}
        ecu = json.loads((out / "ecu_result.json").read_text()) if (out / "ecu_result.json").is_file() else {}
    ecu_rows = _rows(out / "ecu_truth.csv")
    ctrl_rows = _rows(out / "ctrl_trace.csv")
    start_row = next((r for r in ecu_rows if float(r["t_s"]) >= spec.start_s - 1e-9), None)
    crx, erx = ctrl.get("rx_stats", {}), ecu.get("rx_stats", {})
    row["frames_sent"] = int(ctrl.get("frames_tx", 0)) + int(ecu.get("frames_tx", 0))
    row["frames_logged"] = _sent_total(crx.get("runlog")) + _sent_total(erx.get("runlog"))
    if start_row is None:
        row["_detail"] = {**detail, "error": detail.get("error", "the scenario ended before the fault started"),
                          "host_stall": "no armed controller" in detail.get("error", "")}  # fmt: skip
        return row
    t0 = float(start_row[time_col])
    trip = safe = None
    armed_seen = False
    for r in ctrl_rows:
        if r["armed"] == "1":
            armed_seen = True
        elif armed_seen and trip is None and int(r["fault_bits"]) & ~_NON_FAULT:
            trip = r
        if trip is not None and r["ctrl_mode"] == "0":
            safe = r
            break
    bits = int(trip["fault_bits"]) if trip is not None else int(ctrl.get("fault_bits", 0))
    if trip is not None and float(trip[time_col]) < t0 - 1e-9:  # tripped before the fault: not the fault's doing
        detail["early_trip"] = f"tripped {t0 - float(trip[time_col]):.4f} s before the fault (bits 0x{bits:04X})"
        detail["host_stall"] = True
        trip = safe = None
    if spec.kind == "heartbeat_loss":
        lost = next((r for r in ecu_rows if r["heartbeat_lost"] == "1"), None)
        row["detected"] = lost is not None and float(lost[time_col]) >= t0 and bool(bits & FaultBit.BENCH_SAFE_STATE)
        if lost is not None:
            row["detect_s"] = row["safe_state_s"] = round(float(lost[time_col]) - t0, 6)  # the bench applies its safe command at once
    else:
        row["detected"] = trip is not None
        if trip is not None:
            row["detect_s"] = round(float(trip[time_col]) - t0, 6)
        if safe is not None:
            row["safe_state_s"] = round(float(safe[time_col]) - t0, 6)
    jitter = jitter_s if mode == "realtime" else 0.0
    row["bound_s"] = round(bound_for(spec, params, node, codec, ctrl_rows, t0, time_col) + jitter, 6)
    detail.update(bits=bits, reasons=[tr["reason"] for tr in crx.get("safety", {}).get("transitions", [])],
                  bench=ecu.get("state"), bench_reason=ecu.get("safe_reason"), inject=erx.get("inject"))  # fmt: skip
    row["_detail"] = detail
    return row


def ok(row: dict[str, Any]) -> bool:
    return bool(
        row["detected"] and not row["crashed"] and row["detect_s"] is not None and row["detect_s"] <= row["bound_s"]
        and row["safe_state_s"] is not None and row["frames_logged"] == row["frames_sent"]
    )  # fmt: skip


def format_table(rows: list[dict[str, Any]]) -> str:
    def ms(v: float | None) -> str:
        return "-" if v is None else f"{1e3 * v:.1f}"

    head = f"{'fault':<52} {'mode':>8} {'det':>4} {'detect ms':>9} {'bound ms':>8} {'safe ms':>8} {'logged':>7} {'sent':>7} {'crash':>5} {'ok':>3}"
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(
            f"{r['fault']:<52} {r.get('_detail', {}).get('mode', '-'):>8} {('yes' if r['detected'] else 'NO'):>4} {ms(r['detect_s']):>9} {ms(r['bound_s']):>8} "
            f"{ms(r['safe_state_s']):>8} {r['frames_logged']:>7} {r['frames_sent']:>7} {('YES' if r['crashed'] else 'no'):>5} "
            f"{('ok' if ok(r) else 'NO'):>3}"
        )
    return "\n".join(lines)


def run_matrix(faults: list[str], out: Path, *, interface: str = "auto", jitter_s: float = 0.005, tail_s: float = 0.4,
               mode: str | None = None) -> list[dict[str, Any]]:  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for i, text in enumerate(faults):
        kind = text.split(":", 1)[0]
        rows.append(run_fault(text, out / f"{i:02d}_{kind}", interface=interface, jitter_s=jitter_s, tail_s=tail_s, mode=mode))
    (out / "fault_matrix.json").write_text(json.dumps([{k: r[k] for k in KEYS} for r in rows], indent=2) + "\n", encoding="utf-8")
    (out / "fault_matrix_detail.json").write_text(json.dumps(rows, indent=2, default=str) + "\n", encoding="utf-8")
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, metavar="DIR")
    ap.add_argument("--interface", choices=("auto", "virtual", "udp_multicast"), default="auto",
                    help="bus (default auto: virtual for lockstep rows, udp_multicast two processes for realtime rows)")
    ap.add_argument("--jitter-s", type=float, default=0.005, help="realtime scheduling allowance added to a realtime bound")
    ap.add_argument("--mode", choices=("lockstep", "realtime"), default=None, help="force one timing mode (default: per fault)")
    ap.add_argument("--tail-s", type=float, default=0.4, help="scenario length after the fault start")
    ap.add_argument("--only", nargs="+", choices=FAULT_KINDS, default=None, help="run these kinds of the default matrix")
    ap.add_argument("--fault", action="append", default=[], metavar="SPEC", help="run this SPEC instead (repeatable)")
    args = ap.parse_args(argv)
    faults = list(args.fault) or [f for f in DEFAULT_FAULTS if args.only is None or f.split(":", 1)[0] in args.only]
    t0 = time.perf_counter()
    rows = run_matrix(faults, args.out, interface=args.interface, jitter_s=args.jitter_s, tail_s=args.tail_s, mode=args.mode)
    print(format_table(rows))
    good = sum(ok(r) for r in rows)
    print(f"{good}/{len(rows)} faults detected within their bound with the safe state reached, every frame logged, "
          f"nothing crashed ({time.perf_counter() - t0:.1f} s); wrote {args.out / 'fault_matrix.json'}")
    return 0 if good == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())

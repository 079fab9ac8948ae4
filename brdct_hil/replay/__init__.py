"""``brdct-hil replay LOG``: decode a bench log, re-run observer and law, diff against what was sent.

    brdct-hil replay LOG [--dbc FILE] [--config FILE] [--safety FILE] [--out DIR] [--filter NAME ...]
                         [--onto-bus INTERFACE:CHANNEL [--speed X] [--allow-commands]]
                         [--no-rerun] [--format FMT] [--law LAW] [--time-base cycle|log]
                         [--no-parquet] [--no-plots] [--json]

Reads every format python-can reads (BLF, ASC, candump ``.log``, TRC, CSV, MF4 with
asammdf, SQLite ``.db``; each also ``.gz``), streaming in chunks: memory stays flat
whatever the log size. A progress bar is drawn on stderr when it is a terminal.

With ``--out DIR``:

* ``DIR/replay_summary.json``: ``frames`` (records read, good or bad), ``decoded`` (good
  frames), ``rejected`` ({reason: count}; reasons ``unknown_id``, ``bad_dlc``, ``bad_crc``,
  ``error_frame``, ``remote_frame``, ``garbled``; ``frames == decoded + sum(rejected)``),
  ``unknown_ids`` ({"0x123": count}), ``command_rms_diff`` and ``command_max_abs_diff``
  ({"PmsmTorqueCmd", "Act1ForceCmd", "Act2ForceCmd": float}, recomputed minus recorded
  after quantisation, over the compared cycles; null without a re-run or with nothing to
  compare), ``first_divergence_s`` (log time since the first frame of the first cycle
  whose recomputed CTRL_CMD bytes differ from the logged ones; null when none); plus
  ``messages`` (per-frame statistics), ``rerun``, ``problems`` (counts and the first 200
  with their ``line`` / ``object`` / ``record`` number), ``complete``, ``truncated`` (the
  log ends early: see exit 3) and ``error``;
* ``DIR/signals/<FRAME>.csv`` (and ``.parquet`` when pyarrow is importable): decoded
  signals of the good frames (``--filter`` restricts which frames);
* ``DIR/rerun.csv``: per sensor set the recorded and recomputed commands, their
  difference and the controller's internals (EH-DOB estimates, references);
* ``DIR/shift.png`` and ``DIR/commands.png`` (matplotlib, optional).

Exit status: 0 when the log was read to its end (bad frames are counted, not fatal),
1 when it could not be (unreadable, corrupt: the summary says where) or holds no CAN
frame at all (empty, or not the format its suffix says: random bytes, a BLF named
``.log``; every unusable line is still counted), 2 for a usage
error (missing file, unknown format, bad DBC/config/option), 3 when the log is
truncated: it ends early, cut inside a record or a ``.gz`` stream, or its writer never
closed it (a BLF whose header was never completed, an ASC without ``End TriggerBlock``:
a run killed mid-way); every frame up to the end was read, counted and re-run.
4 when the controller re-run raised (counted as divergence; ``rerun.controller_error``
says where).

``--onto-bus`` sends the log's own frames with their original timing (``--speed``) and
withholds CTRL_CMD (and frames with its ID number in another form) unless ``--allow-commands``; see :mod:`brdct_hil.replay.onto_bus`.

The frame -> ``Measurement`` mapping shared with the online service is
:func:`measurement_from_frames` (:mod:`brdct_hil.bus.measure`).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from brdct_hil.outdir import out_dir_arg
from brdct_hil.params import LAWS
from brdct_hil.replay.reader import FORMATS
from brdct_hil.bus.measure import (
    command_signals,
    measurement_from_frames,
    sensor_set_time_s,
)
from brdct_hil.params import LAWS

__all__ = ["command_signals", "measurement_from_frames", "register", "sensor_set_time_s"]

LOG = logging.getLogger(__name__)

_FORMATS = ("auto", *FORMATS)  # --format choices: the reader's one table


def _speed(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (value >= 0 and value != float("inf")):
        raise argparse.ArgumentTypeError(f"{text!r}: must be a finite number >= 0 (0 = as fast as possible)")
    return value


def _fmt_diff(d: dict[str, float] | None) -> str:
    if not d:
        return "n/a"
    return ", ".join(f"{k} {v:g}" for k, v in d.items())


def _print_report(summary: dict, out: Path | None) -> None:
    rej = summary["rejected"]
    rej_text = ", ".join(f"{k} {v}" for k, v in sorted(rej.items())) or "none"
    print(f"{summary['log']} ({summary['format']}): {summary['frames']:,} frames, "
          f"{summary['decoded']:,} decoded, rejected: {rej_text}")
    if summary["unknown_ids"]:
        ids = ", ".join(f"{k} x{v}" for k, v in list(summary["unknown_ids"].items())[:10])
        print(f"  unknown IDs: {ids}")
    for name, m in summary["messages"].items():
        ia = m["inter_arrival_s"]
        rate = f"{m['rate_hz']:.1f} Hz" if m["rate_hz"] else "-"
        jit = f"{ia['std'] * 1e6:.1f} us" if ia["std"] is not None else "-"
        print(f"  {name:<15} {m['count']:>9,}  {rate:>10}  jitter {jit:>10}  crc {m['crc_failures']}  "
              f"counter {m['counter_failures']}  dlc {m['dlc_failures']}  gaps {m['gaps']['count']}")
    rr = summary["rerun"]
    if rr is not None:
        print(f"  re-run: {rr['steps']:,} steps, {rr['compared']:,} compared, {rr['equal']:,} bit-identical, "
              f"{rr['diverged']:,} diverged, {rr['safe_mode_cycles']:,} safe-mode cycles not compared")
        if rr.get("missing_command") or rr.get("unmatched_commands"):
            print(f"  not compared: {rr['missing_command']:,} sensor sets without a recorded CTRL_CMD, "
                  f"{rr['unmatched_commands']:,} recorded CTRL_CMD without a matching sensor set")
        if rr.get("fault_ramp_cycles"):
            first = rr.get("first_rx_fault") or {}
            where = f"; first RX fault at cycle {first['cycle']}: {first['reason']}" if first else ""
            print(f"  fault ramp: {rr['fault_ramp_cycles']:,} live cycles after a trip not compared "
                  f"({rr['rx_faults']:,} RX faults, {rr['gate_faults']:,} TX-gate faults, {rr['service_faults']:,} "
                  f"service faults{where})")
        trip = rr.get("service_first_trip")
        if trip:
            print(f"  the service tripped (its CTRL_STATUS): cycle {trip['cycle_counter']}, t_log {trip['t_log_s']:.3f} s, "
                  f"{trip['fault']}")
        if rr.get("rx_verdict_mismatch"):
            print(f"  RX verdict mismatch: {rr['rx_verdict_mismatch']:,} (the re-run's RX checks faulted, the service stayed armed)")
        print(f"  max |recomputed - recorded|: {_fmt_diff(summary['command_max_abs_diff'])}")
        print(f"  rms: {_fmt_diff(summary['command_rms_diff'])}")
        fd = summary["first_divergence_s"]
        print(f"  first divergence: {'none' if fd is None else f'{fd:.6f} s'}")
    if summary["onto_bus"] is not None:
        ob = summary["onto_bus"]
        aliases = ob["command_aliases_withheld"]
        held = ob["commands_withheld"] + aliases
        print(f"  onto {ob['bus']}: {ob['sent']:,} sent, {ob['commands_withheld']:,} CTRL_CMD withheld"
              f"{f' (+{aliases:,} other frames with its ID number)' if aliases else ''}"
              f"{' (add --allow-commands to send them)' if held else ''}, "
              f"{ob['error_frames_skipped']:,} error frames skipped, {ob['send_errors']:,} send errors")
    for note in summary["notes"]:
        print(f"  note: {note}")
    if out is not None:
        print(f"  wrote {out / 'replay_summary.json'}")


def _warn_problems(summary: dict) -> None:
    """One warning (on stderr through logging) with the problem counts and the first five."""
    probs = summary["problems"]
    if not probs["counts"]:
        return
    lines = [", ".join(f"{k} {v}" for k, v in sorted(probs["counts"].items()))]
    for p in probs["first"][:5]:
        where = ", ".join(f"{k} {v}" for k, v in p.items() if k in ("line", "object", "record"))
        extra = " ".join(f"{k}={v}" for k, v in p.items() if k in ("frame", "id"))
        lines.append(f"  {p['reason']} at {where or '?'} {extra} {p.get('detail', '')}".rstrip())
    more = sum(probs["counts"].values()) - min(5, len(probs["first"]))
    if more > 0:
        lines.append(f"  ... {more} more (see replay_summary.json)")
    LOG.warning("%s", "\n".join(lines))


def _run(args: argparse.Namespace) -> int:
    from brdct_hil.replay.engine import ReplayOptions, run_replay

    opts = ReplayOptions(
        log=Path(args.log),
        dbc=Path(args.dbc) if args.dbc else None,
        config=Path(args.config) if args.config else None,
        safety=Path(args.safety) if args.safety else None,
        out=Path(args.out) if args.out else None,
        filters=list(args.filter or []),
        fmt=args.format,
        law=args.law,
        rerun=not args.no_rerun,
        time_base=args.time_base,
        onto_bus=args.onto_bus,
        speed=args.speed,
        allow_commands=args.allow_commands,
        parquet=not args.no_parquet,
        plots=not args.no_plots,
    )
    summary, code = run_replay(opts)
    error = f"brdct-hil replay: error: {summary['log']}: {summary['error']}" if summary["error"] else None
    if args.json:
        from brdct_hil.replay.engine import _clean

        print(json.dumps(_clean(summary), indent=2))
    elif summary["frames"] == 0 and error is not None:  # nothing read: the error alone, no empty report
        print(error, file=sys.stderr)
        if opts.out is not None:
            print(f"  wrote {opts.out / 'replay_summary.json'}", file=sys.stderr)
        return code
    else:
        _print_report(summary, opts.out)
    _warn_problems(summary)
    if error is not None:
        print(error, file=sys.stderr)
    return code


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser(
        "replay",
        help="decode a CAN log, re-run observer and law, diff against the recorded commands",
        description=(
            "Decode a CAN log with the DBC (BLF, ASC, candump .log, TRC, CSV, MF4, SQLite; .gz too), "
            "compute per-message statistics, re-run the shift controller on the recorded sensor frames "
            "and compare with the recorded CTRL_CMD frames; optionally replay the frames onto a bus. "
            "Exit 0: log read to the end (damaged parts -- a corrupt BLF container, a garbled line or object -- are "
            "skipped, counted and named in the summary's problems and on stderr); 1: log unreadable or without any "
            "CAN frame; "
            "2: usage error; "
            "3: log truncated (cut short, or its writer was killed before closing it; all frames before were read)."
        ),
    )
    p.add_argument("log", metavar="LOG", help="the log file")
    p.add_argument("--dbc", metavar="FILE", help="DBC file (default: the one the --config node config names, else the "
                                                  "shipped dbc/brdct_bench.dbc)")
    p.add_argument("--config", metavar="FILE",
                   help="node config of the run (its controller file, law, safety file and rx rules are used, as the "
                        "service reads them; a soft-HIL run writes DIR/softhil_config.yaml), or a controller YAML; "
                        "default the shipped config/softhil.yaml")
    p.add_argument("--safety", metavar="FILE",
                   help="safety file of the re-run's RX checks (default: the one the node config names, else the shipped "
                        "config/safety.yaml)")
    p.add_argument("--law", choices=LAWS,
                   help="composite law of the re-run (default: from --config), e.g. for a softhil --law run")
    p.add_argument("--out", type=out_dir_arg, metavar="DIR", help="write replay_summary.json, signals/, rerun.csv and plots here")
    p.add_argument("--filter", metavar="NAME", action="append",
                   help="only this frame (name, or ID as 0x...) in the signal files and onto the bus (repeatable)")
    p.add_argument("--onto-bus", metavar="INTERFACE:CHANNEL",
                   help="send the log's frames onto this python-can bus with their original timing "
                        "(CTRL_CMD withheld unless --allow-commands)")
    p.add_argument("--speed", type=_speed, default=1.0, metavar="X",
                   help="replay speed factor for --onto-bus (default 1; 0 = as fast as possible)")
    p.add_argument("--allow-commands", action="store_true",
                   help="with --onto-bus also send CTRL_CMD frames (moves hardware on a real bench!)")
    p.add_argument("--no-rerun", action="store_true", help="decode and statistics only, no controller re-run")
    p.add_argument("--format", choices=_FORMATS, default="auto",
                   help="input log format (default: from the file suffix; 'log' = candump -L)")
    p.add_argument("--time-base", choices=("cycle", "log"), default="cycle",
                   help="controller time of sensor set k: k * sample time (cycle, lockstep; default) or log time (log)")
    p.add_argument("--no-parquet", action="store_true", help="do not write Parquet even if pyarrow is installed")
    p.add_argument("--no-plots", action="store_true", help="do not draw the plots")
    p.add_argument("--json", action="store_true", help="print the summary as JSON instead of the report")
    p.set_defaults(func=_run)

"""Front: ``brdct-hil dbc busload``, the worst-case bus load of the DBC's cyclic frames.

The computation is :func:`brdct_hil.bus.busload.bus_load` (the bus layer, also the start-up
check of every node); this module only parses the options, prints the table or JSON and exits
2 above the limit.
"""

from __future__ import annotations

import argparse
import json
import typing
from pathlib import Path

from brdct_hil.bus.busload import (
    CLASSIC_BITRATE_RANGE,
    DEFAULT_BITRATE,
    DEFAULT_LIMIT_PERCENT,
    PERIOD_RANGE_S,
    bus_load,
    check_limit_percent,
)
from brdct_hil.bus.codec import default_dbc_path
from brdct_hil.errors import UserError, shown

__all__ = ["register"]


def _cycle_arg(text: str) -> tuple[str, float]:
    name, sep, ms = text.partition("=")
    try:
        period_ms = float(ms)
    except ValueError:
        period_ms = float("nan")
    lo, hi = (1e3 * v for v in PERIOD_RANGE_S)
    if not sep or not name or not lo <= period_ms <= hi:
        raise argparse.ArgumentTypeError(f"expected FRAME=MS with MS within [{lo:g}, {hi:g}] (a cyclic period), got {shown(text)}")
    return name, period_ms / 1000.0


def _bitrate_arg(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    lo, hi = CLASSIC_BITRATE_RANGE
    if not lo <= value <= hi:
        raise argparse.ArgumentTypeError(f"expected a whole number of bit/s within [{lo}, {hi}] (classic CAN), got {shown(text)}")
    return value


def _limit_arg(text: str) -> float:
    try:
        return check_limit_percent(float(text))
    except (ValueError, UserError):
        raise argparse.ArgumentTypeError(f"expected a percentage within (0, 100] of the bit rate, got {shown(text)}") from None


def _run(args: argparse.Namespace) -> int:
    dbc = Path(args.dbc) if args.dbc else default_dbc_path()
    report = bus_load(dbc, args.bitrate, dict(args.cycle or []))
    over = report.total_load_percent > args.limit_percent
    if args.json:
        doc = report.as_dict()
        doc.update(dbc=str(dbc), limit_percent=args.limit_percent, within_limit=not over)
        print(json.dumps(doc, indent=2))
    else:
        print(f"{dbc}  (classic CAN, worst-case bit stuffing)")
        print(report.table())
        if not over:
            print(report.summary(args.limit_percent))
    if over:
        raise UserError(report.summary(args.limit_percent))
    return 0


class _OneLineErrors(argparse.ArgumentParser):
    """A bad option value is one line (``prog: error: ...``, exit 2), like every other error of the command."""

    def error(self, message: str) -> typing.NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``dbc busload``."""
    dbc = subparsers.add_parser("dbc", help="inspect the bus contract (DBC)")
    dbc_sub = dbc.add_subparsers(dest="dbc_command", metavar="DBC_COMMAND", parser_class=_OneLineErrors)
    dbc_sub.required = True
    p = dbc_sub.add_parser(
        "busload",
        help="worst-case bus load of the cyclic frames (classic CAN)",
        description="Worst-case classic-CAN bus load (bit stuffing included) at the DBC cycle times. "
        "Exit 0 within the limit, 2 above it.",
    )
    p.add_argument("--dbc", metavar="FILE", help="DBC file (default: the shipped dbc/brdct_bench.dbc)")
    p.add_argument("--bitrate", type=_bitrate_arg, default=DEFAULT_BITRATE, metavar="N", help="bit/s (default 1000000)")
    p.add_argument("--limit-percent", type=_limit_arg, default=DEFAULT_LIMIT_PERCENT, metavar="P", help="budget in %% (default 60)")
    p.add_argument("--cycle", type=_cycle_arg, action="append", metavar="FRAME=MS", help="override a frame period (repeatable)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(func=_run)

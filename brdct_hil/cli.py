"""Command-line front: ``brdct-hil <subcommand>``.

Each front module registers its own subcommand through ``register(subparsers)`` and
sets ``func`` on its parser; :func:`main` dispatches. Every expected error is a
:class:`brdct_hil.errors.UserError` and is printed as one line (exit 2), never a traceback; Ctrl-C
(also during the start-up imports) is one line and exit 130. The commands that run a shift
(``softhil``, ``run``, ``sim-ecu``) exit 1 when the shift did not succeed and 128 + N when
signal N stopped them (:func:`brdct_hil.bus.timing.exit_status`).

Results go to stdout; diagnostics go through :mod:`logging` (a logger per module) to stderr,
configured here once: warnings by default, ``-v`` info, ``-vv`` debug, or ``--log-level``.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from brdct_hil.errors import UserError

#: ``--log-level`` choices (the names of :mod:`logging`'s levels).
LOG_LEVELS: tuple[str, ...] = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")
#: One diagnostic line on stderr: which module speaks, how loud, what.
LOG_FORMAT = "%(name)s: %(levelname_lower)s: %(message)s"

#: Modules that provide ``register(subparsers)``. Add one line per front module.
SUBCOMMAND_MODULES: tuple[str, ...] = (
    "brdct_hil.offline_cli",
    "brdct_hil.dbc_cli",
    "brdct_hil.softhil",
    "brdct_hil.run_cli",
    "sim_ecu.cli",
    "brdct_hil.replay",
    "brdct_hil.campaign",
    "brdct_hil.config_cli",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="brdct-hil",
        description="CAN-bus HIL shift controller for a ball-ramp dual-clutch transmission.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="more diagnostics on stderr: -v info, -vv debug (default: warnings)")
    parser.add_argument("--log-level", type=str.upper, choices=LOG_LEVELS, metavar="LEVEL",
                        help=f"level of the diagnostics on stderr, one of {', '.join(LOG_LEVELS)} (overrides -v)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in SUBCOMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


class _StderrHandler(logging.Handler):
    """One line per record on the *current* ``sys.stderr`` (also when a caller swapped it)."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            record.levelname_lower = record.levelname.lower()
            sys.stderr.write(self.format(record) + "\n")
        except Exception:  # noqa: BLE001 - logging must never raise into the caller
            self.handleError(record)


def log_level(verbose: int, level: str | None) -> int:
    """The logging level for ``-v`` given ``verbose`` times and ``--log-level`` (wins when given)."""
    if level is not None:
        return int(logging.getLevelName(level))
    return (logging.WARNING, logging.INFO)[verbose] if verbose < 2 else logging.DEBUG


def configure_logging(level: int) -> None:
    """Diagnostics of every module (and of python-can, cantools) to stderr at ``level``."""
    root = logging.getLogger()
    for old in [h for h in root.handlers if isinstance(h, _StderrHandler)]:
        root.removeHandler(old)  # main() called again in one process (tests): one handler
    handler = _StderrHandler()
    handler.setFormatter(logging.Formatter(LOG_FORMAT))
    root.addHandler(handler)
    root.setLevel(level)


def main(argv: Sequence[str] | None = None) -> int:
    try:
        parser = build_parser()  # imports every front module: Ctrl-C here is common on a slow start
    except KeyboardInterrupt:
        print("brdct-hil: interrupted", file=sys.stderr)
        return 130
    args = parser.parse_args(argv)
    configure_logging(log_level(args.verbose, args.log_level))
    try:
        return int(args.func(args) or 0)
    except UserError as exc:
        print(f"brdct-hil {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"brdct-hil {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

"""Command-line front: ``brdct-hil <subcommand>``.

Each front module registers its own subcommand through ``register(subparsers)`` and
sets ``func`` on its parser; :func:`main` dispatches. Every expected error is a
:class:`brdct_hil.errors.UserError` and is printed as one line (exit 2), never a traceback; Ctrl-C
(also during the start-up imports) is one line and exit 130. The commands that run a shift
(``softhil``, ``run``, ``sim-ecu``) exit 1 when the shift did not succeed and 128 + N when
signal N stopped them (:func:`brdct_hil.bus.timing.exit_status`).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from brdct_hil.errors import UserError

#: Modules that provide ``register(subparsers)``. Add one line per front module.
SUBCOMMAND_MODULES: tuple[str, ...] = (
    "brdct_hil.offline_cli",
    "brdct_hil.bus.busload",
    "brdct_hil.softhil",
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
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in SUBCOMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    try:
        parser = build_parser()  # imports every front module: Ctrl-C here is common on a slow start
    except KeyboardInterrupt:
        print("brdct-hil: interrupted", file=sys.stderr)
        return 130
    args = parser.parse_args(argv)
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

"""Front: ``brdct-hil config init DIR`` writes editable copies of the shipped configs and DBC."""

from __future__ import annotations

import argparse
import logging
import shutil
from pathlib import Path

from brdct_hil.errors import UserError
from brdct_hil.outdir import out_dir_arg

LOG = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("config", help="the shipped default configs", description="Work with the shipped default configs.")
    csub = p.add_subparsers(dest="config_command", metavar="ACTION")
    csub.required = True
    init = csub.add_parser(
        "init",
        help="write editable copies of the default configs and the DBC into DIR",
        description="Copy every shipped YAML config (with its sub-folders) and the DBC into DIR. The node "
        "configs name their controller/plant files relative to their own folder, so "
        "`brdct-hil softhil --config DIR/softhil.yaml` then runs on the copies.",
    )
    init.add_argument("dir", type=out_dir_arg, help="target folder (created)")
    init.add_argument("--force", action="store_true", help="overwrite files that exist")
    init.set_defaults(func=_init)


def init_configs(target: Path, *, force: bool = False) -> list[Path]:
    """Copy the shipped configs and DBC into ``target``; returns the files written."""
    from brdct_hil.resources import config_dir, default_dbc_path

    src = config_dir()
    pairs = [(f, target / f.relative_to(src)) for f in sorted(src.rglob("*.yaml"))]
    dbc = default_dbc_path()
    pairs.append((dbc, target / dbc.name))
    existing = [dst for _, dst in pairs if dst.exists()]
    if existing and not force:
        raise UserError(f"{existing[0]} exists ({len(existing)} of {len(pairs)} files would be overwritten); pass --force")
    if target.exists() and not target.is_dir():
        raise UserError(f"{target}: exists and is not a folder")
    written = []
    try:
        for s, dst in pairs:
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(s, dst)
            written.append(dst)
    except OSError as exc:
        raise UserError(f"{target}: cannot write: {exc.strerror or exc}") from None
    return written


def _init(args: argparse.Namespace) -> int:
    written = init_configs(args.dir, force=args.force)
    for f in written:
        print(f)
    print(f"wrote {len(written)} files; run e.g. brdct-hil softhil --config {args.dir / 'softhil.yaml'}")
    return 0

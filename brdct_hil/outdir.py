"""The one place that prepares an output folder (``--out DIR`` of every command).

:func:`prepare_out_dir` creates the folder and proves it is writable before a command
spends time on a run, so a file, a path under a file or a read-only location gives one
:class:`~brdct_hil.errors.UserError` naming the path and the reason, never a traceback
half-way through the outputs.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from brdct_hil.errors import UserError

__all__ = ["prepare_out_dir"]


def _reason(exc: OSError, path: Path) -> str:
    if isinstance(exc, FileExistsError) or (path.exists() and not path.is_dir()):
        return "it is a file, not a folder"
    if isinstance(exc, NotADirectoryError):
        return "a parent of it is a file, not a folder"
    return exc.strerror or str(exc)


_EMPTY_NAME = "an empty folder name (for the current folder write .)"


def out_dir_arg(text: str) -> Path:
    """argparse ``type`` of an output folder: a path, not an empty string (``Path("")`` is the current folder:
    a review's ``--out ""`` and ``config init ""`` wrote their files there)."""
    import argparse

    if not text.strip():
        raise argparse.ArgumentTypeError(_EMPTY_NAME)
    return Path(text)


def prepare_out_dir(path: str | Path, option: str = "--out") -> Path:
    """Create ``path`` (with parents) and check a file can be written in it; return it.

    Raises :class:`UserError` ``"<option> <path>: cannot write the output folder: <reason>"``.
    """
    if not str(path).strip():  # Path("") is the current folder (a review: --out "" wrote the results there)
        raise UserError(f"{option} {str(path)!r}: {_EMPTY_NAME}")
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out, prefix=".brdct-hil-probe-"):
            pass
    except OSError as exc:
        raise UserError(f"{option} {out}: cannot write the output folder: {_reason(exc, out)}") from None
    return out

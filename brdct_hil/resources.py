"""The shipped defaults: YAML configs and the DBC, one source, found from any working directory.

The files people edit are the repository's top-level ``config/`` and ``dbc/``. A wheel ships
those same folders as package data ``brdct_hil/_defaults/config`` and
``brdct_hil/_defaults/dbc`` (``setup.py`` maps the two package names onto the two folders, so the
tree holds no second copy). A source checkout or an editable install reads the folders
themselves, so an edit there takes effect at once; an installed wheel reads its package data
through :mod:`importlib.resources`.
"""

from __future__ import annotations

import importlib.resources
import logging
from pathlib import Path

from brdct_hil.errors import UserError

LOG = logging.getLogger(__name__)

#: Name of the shipped DBC file.
DEFAULT_DBC_NAME = "brdct_bench.dbc"
#: The checkout's root (holds ``pyproject.toml``, ``config/``, ``dbc/``) when running from source.
_SOURCE_ROOT = Path(__file__).resolve().parent.parent


def _source_dir(kind: str) -> Path | None:
    """``config/`` or ``dbc/`` of the source checkout this package runs from, if it is one."""
    if (_SOURCE_ROOT / "pyproject.toml").is_file() and (_SOURCE_ROOT / kind).is_dir():
        return _SOURCE_ROOT / kind
    return None


def _packaged_dir(kind: str) -> Path | None:
    """The package-data copy of ``config/`` or ``dbc/`` inside an installed wheel."""
    root = importlib.resources.files("brdct_hil").joinpath("_defaults", kind)
    path = Path(str(root))
    return path if path.is_dir() else None


def defaults_dir(kind: str) -> Path:
    """Folder of the shipped ``config`` or ``dbc`` files (source checkout first, then the wheel)."""
    found = _source_dir(kind) or _packaged_dir(kind)
    if found is None:
        raise UserError(
            f"shipped {kind}/ folder not found (looked in {_SOURCE_ROOT / kind} and the package data "
            f"brdct_hil/_defaults/{kind}); reinstall brdct-hil"
        )
    return found


def config_dir() -> Path:
    """Folder of the default YAML configs (``config/``)."""
    return defaults_dir("config")


def default_dbc_path() -> Path:
    """The shipped bus contract ``dbc/brdct_bench.dbc``."""
    return defaults_dir("dbc") / DEFAULT_DBC_NAME

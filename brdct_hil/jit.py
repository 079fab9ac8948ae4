"""Compiling plain-function kernels with numba (optional extra ``[fast]``).

A kernel (:mod:`sim_ecu.plant_kernel`, :mod:`sim_ecu.sensor_kernel`, the estimator product of
:mod:`brdct_hil.control.estimator`) is written once as
plain Python functions over flat sequences; it runs as it is (the reference path) or compiled
from that very source. :func:`compile_kernel` does the compiling for every kernel: the helper
functions are registered as jitable (inlined into the entry points), the entry points are
compiled with numba's on-disk cache, keyed by the source files so it is never stale.
``BRDCT_HIL_JIT=0`` forces the reference path. A failure to build (:func:`compile_kernel`) or to
compile or load at the first call (:func:`warm_up`, e.g. a corrupted cache file) is a slower run,
never a failed one (logged; the caller runs its reference path).
"""

from __future__ import annotations

import hashlib
import logging
import os
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

LOG = logging.getLogger(__name__)
_REGISTERED: set[Callable[..., Any]] = set()


def jit_requested() -> bool:
    """``False`` when ``BRDCT_HIL_JIT`` is 0 / false / no / off."""
    return os.environ.get("BRDCT_HIL_JIT", "1").strip().lower() not in ("0", "false", "no", "off")


def cache_root() -> Path:
    """Where the kernels' numba caches live (``$XDG_CACHE_HOME`` or ``~/.cache``, ``brdct-hil/numba``)."""
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "brdct-hil" / "numba"


def cache_dir(sources: Iterable[str | Path]) -> Path:
    """numba's on-disk cache directory for a kernel, keyed by the bytes of its source files."""
    digest = hashlib.sha256()
    for src in sources:
        digest.update(Path(src).read_bytes())
    return cache_root() / digest.hexdigest()[:16]


def compile_kernel(
    name: str,
    sources: Iterable[str | Path],
    jitable: Iterable[Callable[..., Any]],
    entries: dict[str, Callable[..., Any]],
) -> dict[str, Any] | None:
    """The compiled ``entries`` (name -> dispatcher) of kernel ``name``, or ``None`` (no numba,
    ``BRDCT_HIL_JIT=0``, or numba failing to build: logged)."""
    if not jit_requested():
        return None
    try:
        import numba
        from numba.extending import register_jitable
    except ImportError:
        LOG.debug("numba not installed: the %s runs its reference (pure-Python) path", name)
        return None
    before = numba.config.CACHE_DIR
    try:
        numba.config.CACHE_DIR = str(cache_dir(sources))  # read by numba when each entry is decorated
        for f in jitable:
            if f not in _REGISTERED:  # kernels share helpers (the ramp relations): register each once
                register_jitable(f)
                _REGISTERED.add(f)
        return {key: numba.njit(cache=True)(f) for key, f in entries.items()}
    except Exception as exc:  # noqa: BLE001 - numba failing to build is a slower run, never a failed one
        LOG.warning("numba could not compile the %s (%s): using the reference path", name, exc)
        return None
    finally:
        numba.config.CACHE_DIR = before  # a user's own cached functions keep their NUMBA_CACHE_DIR


def kernel_for(name: str, compiled_entries: Callable[[], dict[str, Any] | None], compiled: bool | None) -> dict[str, Any] | None:
    """The compiled entries a constructor runs: ``None`` for ``compiled=False`` (numba not even imported)
    or when they are not available (``compiled=None``); ``compiled=True`` without them is a RuntimeError."""
    if compiled is False:
        return None
    kernel = compiled_entries()
    if compiled and kernel is None:
        raise RuntimeError(f"the compiled {name} needs numba (pip install brdct-hil[fast]) and BRDCT_HIL_JIT not 0")
    return kernel


def warm_up(name: str, fn: Callable[..., Any], *args: Any, required: bool = False) -> bool:
    """Call the compiled ``fn(*args)`` once (numba compiles, or loads its cache, at the first call):
    False, logged, when that fails -- e.g. a corrupted cache file -- and the caller then runs its
    reference path; with ``required`` (``compiled=True``) a RuntimeError instead. ``args`` must be
    copies the call may change."""
    try:
        fn(*args)
    except Exception as exc:  # noqa: BLE001 - a slower run, never a failed one
        if required:
            raise RuntimeError(f"the compiled {name} could not be loaded or compiled ({type(exc).__name__}: {exc})") from exc
        LOG.warning("numba could not load or compile the %s (%s: %s): using the reference path; deleting %s "
                    "makes it compile anew", name, type(exc).__name__, exc, cache_root())  # fmt: skip
        return False
    return True

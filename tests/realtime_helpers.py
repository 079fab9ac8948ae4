"""Helpers of the tests that run realtime loops in the test process (real threads, 1 kHz)."""

from __future__ import annotations

import gc
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def frozen_gc() -> Iterator[None]:
    """The garbage collector frozen as a realtime node's (``realtime.gc: freeze``), undone after.

    In the full suite an automatic collection walks every earlier test's objects, tens of ms with the
    interpreter lock held, and a 1 kHz loop or publisher thread misses its ticks (2026-12-16: 51-65 of
    150 sets triggered, and in-process soft-HIL stalls, in full-suite runs only)."""
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()

"""The estimator's one-step product, compiled by numba when installed (optional extra ``[fast]``).

:class:`brdct_hil.control.estimator.DisturbanceKalman` advances its state by one ``10 x 17``
product per sample. In plain floats that is ``[sum(map(mul, row, v)) for row in m]``: each row
summed left to right from zero (:data:`plain_sum`: ``sum`` up to CPython 3.11; from 3.12 ``sum``
of floats compensates, so a plain ``reduce``). :func:`matvec` is the same product, written so
that numba can compile it (:mod:`brdct_hil.jit`): the same multiplications and additions in the
same order, no fused multiply-add, so both give the same floats bit for bit
(``tests/test_sensor_kernel.py``); the compiled one takes about a third of the time.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable
from functools import reduce
from operator import add
from typing import Any

from brdct_hil.jit import compile_kernel

if sys.version_info < (3, 12):
    plain_sum = sum  # a plain left-to-right double sum from 0 (CPython <= 3.11)
else:  # from 3.12 sum() of floats compensates (Neumaier): not the order of matvec below

    def plain_sum(values: Iterable[float]) -> float:
        """``((0.0 + v0) + v1) + ...``: each addition rounded, left to right."""
        return reduce(add, values, 0.0)


def matvec(m: Any, v: Any, out: Any) -> None:
    """``out[i] = sum_j m[i][j] v[j]``, each row summed left to right starting from zero."""
    for i in range(len(m)):
        row = m[i]
        acc = 0.0
        for j in range(len(row)):
            acc += row[j] * v[j]
        out[i] = acc


_compiled: dict[str, Any] | None = None


def compiled() -> dict[str, Any] | None:
    """The compiled entry point (``{"matvec": ...}``), or ``None`` (no numba, ``BRDCT_HIL_JIT=0``)."""
    global _compiled
    if _compiled is None:
        _compiled = compile_kernel("estimator product", (__file__,), (), {"matvec": matvec}) or {}
    return _compiled or None

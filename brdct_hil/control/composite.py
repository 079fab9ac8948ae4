"""Composite control law ``u = alpha(x) + beta(x) D_hat`` (paper eq. 22) and its gains.

``u = [T_ps, F_a]``, ``D = [T_v, d]``, ``C = [[1,0,0],[0,0,1]]``. Three choices of ``beta``:

* ``proposed`` (eq. 32): ``beta = -(C b_u)^-1 C b_d``, so that ``C b_u beta + C b_d = 0``: the
  estimated disturbances leave the outputs' derivatives ``C x'`` untouched (eq. 34-35);
* ``conventional`` ([28], eq. 24-25): ``beta = -b_u^+ b_d`` (``b_u`` is 3x2, not invertible,
  so the pseudo-inverse stands for ``1/b_u``); it cancels ``b_d D`` in the least-squares sense
  over all three states;
* ``matched`` ([28] read as a matched-disturbance law, eq. 20, 25): only ``d`` is compensated,
  ``beta = [0, -b_u^+ b_d,d]``; its ``d`` column is ``b_u``'s force column, so ``beta_d = [0, -1]``;
* ``none``: ``beta = 0`` (feedback only, the "no DOB" baseline).

Both gains depend on the actuator state through ``f1(theta)`` (eq. 18) and are evaluated
every sample. Plain Python floats: the 2x2 algebra is written out.

The Kalman filter's third estimate, the PMSM-shaft torque error ``e_ps``
(:mod:`brdct_hil.control.estimator`), extends ``D``: its column of ``b_d`` is ``b_u``'s ``T_ps``
column, so eq. 32 (and the pseudo-inverse of eq. 24 alike) gives ``beta_eps = [-1, 0]``: ``T_ps``
minus ``e_ps_hat``, no force. That column is a constant and is applied in the core
(:func:`brdct_hil.control.core_kernel.inertia_phase`) for the laws that read ``e_ps``
(:data:`~brdct_hil.params.LAW_ESTIMATES`: ``proposed``, ``conventional``; ``matched`` compensates
``d`` only, as the issue defines it).
"""

from __future__ import annotations

from collections.abc import Sequence

from brdct_hil.model.powertrain import LinearPowertrain
from brdct_hil.params import LAW_ESTIMATES

Mat2 = tuple[tuple[float, float], tuple[float, float]]


def _inv2(m: Sequence[Sequence[float]]) -> Mat2:
    det = m[0][0] * m[1][1] - m[0][1] * m[1][0]
    return ((m[1][1] / det, -m[0][1] / det), (-m[1][0] / det, m[0][0] / det))


def _mul2(a: Sequence[Sequence[float]], b: Sequence[Sequence[float]]) -> Mat2:
    return (
        (a[0][0] * b[0][0] + a[0][1] * b[1][0], a[0][0] * b[0][1] + a[0][1] * b[1][1]),
        (a[1][0] * b[0][0] + a[1][1] * b[1][0], a[1][0] * b[0][1] + a[1][1] * b[1][1]),
    )


class CompensationGain:
    """``beta(theta)`` of eq. 22 for one law, from the nominal :class:`LinearPowertrain`.

    ``f1`` scales the second column of both ``b_u`` and ``b_d`` (eq. 17c-d): with
    ``S = diag(1, f1)``, ``b_u = b_u|_(f1=1) S`` and ``b_d = b_d|_(f1=1) S``, so for both laws
    ``beta(f1) = S^-1 beta(1) S``. ``beta(1)`` is computed once; a call only rescales.

    Parameters
    ----------
    model : LinearPowertrain
        Nominal powertrain (eq. 16-17): ``b`` (3x2, columns ``T_ps`` and the actuator's
        torque path) and ``e`` (the ``T_v`` column).
    law : {"proposed", "matched", "conventional", "none"}
        ``proposed``: eq. 32, ``beta = -(C b_u)^-1 C b_d``; ``conventional``: eq. 24 with
        the pseudo-inverse, ``beta = -(b_u^T b_u)^-1 b_u^T b_d``; ``none``: ``beta = 0``.

    Raises
    ------
    ValueError
        An unknown ``law``.

    References
    ----------
    BR-DCT paper, eq. 17, 22, 24-25 (the law of [28]), 32 and 33-35 (why eq. 32 leaves
    ``C x'`` free of the estimated disturbances).
    """

    def __init__(self, model: LinearPowertrain, law: str) -> None:
        if law not in LAW_ESTIMATES:
            raise ValueError(f"unknown law {law!r}")
        self.law = law
        self._b1 = [float(v) for v in model.b[:, 0]]
        self._b2 = [float(v) for v in model.b[:, 1]]
        self._e = [float(v) for v in model.e]
        self._unit = self.evaluate(1.0)

    def _columns(self, f1: float) -> tuple[list[list[float]], list[list[float]]]:
        """``b_u`` and ``b_d`` (eq. 17c-d) as row lists for the current ``f1``."""
        bu = [[self._b1[i], -f1 * self._b2[i]] for i in range(3)]
        bd = [[self._e[i], -f1 * self._b2[i]] for i in range(3)]
        return bu, bd

    def evaluate(self, f1: float) -> Mat2:
        """``beta`` computed from scratch (the definition; :meth:`__call__` is the fast form).

        Parameters
        ----------
        f1 : float
            ``f1(theta)`` of eq. 18 in m (non-zero).

        Returns
        -------
        tuple of tuple of float
            ``beta`` (2x2, rows ``[T_ps, F_a]``, columns ``[T_v, d]``) by eq. 32 or eq. 24.

        Raises
        ------
        ZeroDivisionError
            A singular ``C b_u`` (``proposed``) or ``b_u^T b_u`` (``conventional``), e.g. ``f1 = 0``.
        """
        if self.law == "none":
            return ((0.0, 0.0), (0.0, 0.0))
        bu, bd = self._columns(f1)
        if self.law == "proposed":
            # eq. 32: beta = -(C b_u)^-1 C b_d with C selecting rows 0 and 2
            m = _mul2(_inv2((bu[0], bu[2])), (bd[0], bd[2]))
        else:
            # eq. 24 with the pseudo-inverse: beta = -(b_u^T b_u)^-1 b_u^T b_d
            gram = [[sum(bu[k][i] * bu[k][j] for k in range(3)) for j in range(2)] for i in range(2)]
            btd = [[sum(bu[k][i] * bd[k][j] for k in range(3)) for j in range(2)] for i in range(2)]
            m = _mul2(_inv2(gram), btd)
        if "t_v" not in LAW_ESTIMATES[self.law]:
            m = ((0.0, m[0][1]), (0.0, m[1][1]))  # matched: the T_v column is not compensated
        return ((-m[0][0], -m[0][1]), (-m[1][0], -m[1][1]))

    def __call__(self, f1: float) -> Mat2:
        """``beta`` at ``f1(theta)``: :meth:`evaluate` by the rescaling ``S^-1 beta(1) S``.

        Parameters
        ----------
        f1 : float
            As for :meth:`evaluate`.

        Returns
        -------
        tuple of tuple of float
            :meth:`evaluate` of ``f1`` up to rounding; units N m/N m and N m/N in the
            ``T_ps`` row, N/N m and N/N in the ``F_a`` row.

        Raises
        ------
        ZeroDivisionError
            ``f1 = 0`` (eq. 18 not invertible there: the caller checks it first).
        """
        u = self._unit
        return ((u[0][0], u[0][1] * f1), (u[1][0] / f1, u[1][1]))


def reference_feedforward(
    model: LinearPowertrain,
) -> tuple[Mat2, float, float]:
    """Constants of the nominal inverse along the reference (part of ``alpha(x)``).

    With the consistent reference state ``x_ref = [s_ref, T_d,ref'/k_d, T_d,ref]`` eq. 42
    gives ``C B u_ff = y_ref' - C A x_ref = [s_ref' - (R/J_eq2) T_d,ref, -A_33 T_d,ref]``.

    Parameters
    ----------
    model : LinearPowertrain
        Nominal powertrain of eq. 42-43 (``a``, ``b``).

    Returns
    -------
    cb_inv : tuple of tuple of float
        ``(C B)^-1`` (2x2), ``u_ff = (C B)^-1 [v0, v1]`` with ``u = [T_ps, T_c2]``.
    a13 : float
        ``A[0, 2]`` (slip row, ``T_d`` column of eq. 43's ``A``) in 1/(kg m^2).
    a33 : float
        ``A[2, 2]`` (``T_d`` row and column) in 1/s.

    Raises
    ------
    ZeroDivisionError
        A singular ``C B`` (no such powertrain has positive inertias).

    References
    ----------
    BR-DCT paper, eq. 22 (``alpha``), 42-43.
    """
    cb = ((float(model.b[0, 0]), float(model.b[0, 1])), (float(model.b[2, 0]), float(model.b[2, 1])))
    return _inv2(cb), float(model.a[0, 2]), float(model.a[2, 2])

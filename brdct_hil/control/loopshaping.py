"""Glover-McFarlane H-infinity loop-shaping synthesis on plain numpy/scipy.

Pure numerical module (no I/O).  The small :class:`StateSpace` container and
the interconnection helpers follow the style of python-control's
``statesp.py``; the synthesis follows

* [GM89] K. Glover, D. McFarlane, "Robust stabilization of normalized coprime
  factor plant descriptions with H-infinity bounded uncertainty",
  IEEE Trans. Automat. Control 34(8):821-830, 1989.
* [MG90] D. McFarlane, K. Glover, "Robust Controller Design Using Normalized
  Coprime Factor Plant Descriptions", LNCIS 138, Springer, 1990.
* [MG92] D. McFarlane, K. Glover, "A loop shaping design procedure using
  H-infinity synthesis", IEEE Trans. Automat. Control 37(6):759-769, 1992
  (the formulas implemented by SLICOT ``SB10ID``).
* [SP05] S. Skogestad, I. Postlethwaite, "Multivariable Feedback Control:
  Analysis and Design", 2nd ed., Wiley 2005, section 4.1.5 (normalised
  coprime factors) and section 9.4.1 (robust stabilisation, general D case)
  and 9.4.2 (loop-shaping design procedure, Example 9.3).

Equation references below are by name and section rather than by number
because the numbering differs between the editions/papers; where the BR-DCT
paper is meant it is said so explicitly.

Sign convention (the only one exposed by this module)
-----------------------------------------------------
All controllers returned here are for **negative feedback**::

    e = r - y,   u = K(s) e          (equivalently u = -K(s) y for r = 0)

[SP05] and MATLAB/SLICOT ``ncfsyn``/``SB10ID`` return the *positive*
feedback controller ``K_pos`` (u = K_pos y); here ``K_inf = -K_pos``.  The
robust-stabilisation criterion ([SP05] 9.4.1, [GM89]) written for negative
feedback reads::

    || [I; K_inf] (I + Gs K_inf)^-1 M~^-1 ||_inf
        = || [I; K_inf] (I + Gs K_inf)^-1 [I  Gs] ||_inf  <=  gamma

(the second form uses that [M~ N~] is co-inner), and ``1/||.||_inf`` is the
normalised-coprime-factor stability margin ``b(Gs, K_inf)`` returned by
:func:`ncf_margin` (MATLAB ``ncfmargin`` with its default sign = -1).
"""

from __future__ import annotations

import math
from operator import mul
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import scipy.linalg as la
import scipy.optimize as opt
import scipy.signal as sig

__all__ = [
    "StateSpace",
    "series",
    "append",
    "feedback_closed_loop",
    "is_stable",
    "normalized_left_coprime_factors",
    "hankel_norm",
    "hinf_norm",
    "ncf_margin",
    "ncfsyn",
    "LoopShapingDesign",
    "loopshape",
    "integral_weight",
    "discretize",
    "sensitivity",
    "DiscreteController",
]


def _as_matrix(value: object, name: str) -> np.ndarray:
    arr = np.array(value, dtype=float)
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    if arr.ndim != 2:
        raise ValueError(f"{name} must be a 2-D matrix, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite entries")
    return arr


def _same_dt(a: float | None, b: float | None) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return math.isclose(a, b, rel_tol=1e-12, abs_tol=0.0)


# --------------------------------------------------------------------------
# State-space container
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class StateSpace:
    """Linear time-invariant system in state-space form.

    Continuous time (``dt is None``)::   x' = a x + b u,       y = c x + d u
    Discrete time (``dt > 0`` s)::        x[k+1] = a x[k] + b u[k], y[k] = c x[k] + d u[k]

    Arrays are copied to read-only ``float`` arrays at construction; a system
    with zero states is a static gain (``a`` is 0x0, ``b`` 0xm, ``c`` px0).
    """

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: np.ndarray
    dt: float | None = None

    def __post_init__(self) -> None:
        d = _as_matrix(self.d, "d")
        p, m = d.shape
        a = np.array(self.a, dtype=float)
        if a.size == 0:
            n = 0
            a = np.zeros((0, 0))
        else:
            a = _as_matrix(a, "a")
            n = a.shape[0]
            if a.shape != (n, n):
                raise ValueError(f"a must be square, got {a.shape}")
        b = np.array(self.b, dtype=float).reshape(n, m) if n == 0 else _as_matrix(self.b, "b")
        c = np.array(self.c, dtype=float).reshape(p, n) if n == 0 else _as_matrix(self.c, "c")
        if b.shape != (n, m):
            raise ValueError(f"b must be {n}x{m}, got {b.shape}")
        if c.shape != (p, n):
            raise ValueError(f"c must be {p}x{n}, got {c.shape}")
        dt = self.dt
        if dt is not None:
            dt = float(dt)
            if not (dt > 0.0 and math.isfinite(dt)):
                raise ValueError(f"dt must be a positive finite sample time or None, got {dt}")
        for name, arr in (("a", a), ("b", b), ("c", c), ("d", d)):
            arr = arr.copy()
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "dt", dt)

    # -- constructors ------------------------------------------------------
    @classmethod
    def static(cls, gain: object, dt: float | None = None) -> "StateSpace":
        """Static gain ``y = gain u`` (scalar, 1-D diagonal or 2-D matrix)."""
        g = np.array(gain, dtype=float)
        if g.ndim == 1:
            g = np.diag(g)
        g = _as_matrix(g, "gain")
        p, m = g.shape
        return cls(np.zeros((0, 0)), np.zeros((0, m)), np.zeros((p, 0)), g, dt)

    # -- sizes -------------------------------------------------------------
    @property
    def n_states(self) -> int:
        return int(self.a.shape[0])

    @property
    def n_inputs(self) -> int:
        return int(self.d.shape[1])

    @property
    def n_outputs(self) -> int:
        return int(self.d.shape[0])

    @property
    def is_discrete(self) -> bool:
        return self.dt is not None

    # -- analysis ----------------------------------------------------------
    def poles(self) -> np.ndarray:
        """Eigenvalues of ``a`` (s-plane, or z-plane if discrete)."""
        if self.n_states == 0:
            return np.zeros(0, dtype=complex)
        return la.eigvals(self.a)

    def freqresp(self, w: Sequence[float] | np.ndarray) -> np.ndarray:
        """Frequency response ``G(jw)`` (or ``G(exp(jw dt))``), w in rad/s.

        Returns a complex array of shape ``(n_outputs, n_inputs, len(w))``.
        """
        w = np.atleast_1d(np.asarray(w, dtype=float))
        if self.dt is None:
            s = 1j * w
        else:
            s = np.exp(1j * w * self.dt)
        p, m, n = self.n_outputs, self.n_inputs, self.n_states
        out = np.broadcast_to(self.d.astype(complex)[:, :, None], (p, m, w.size)).copy()
        if n == 0 or m == 0 or p == 0:
            return out
        # batched solve of (s I - A) X = B
        lhs = s[:, None, None] * np.eye(n)[None, :, :] - self.a[None, :, :]
        rhs = np.broadcast_to(self.b.astype(complex), (w.size, n, m))
        x = np.linalg.solve(lhs, rhs)
        out += np.einsum("pn,knm->pmk", self.c, x)
        return out

    def dcgain(self) -> np.ndarray:
        """Steady-state gain (s = 0, or z = 1)."""
        if self.n_states == 0:
            return self.d.copy()
        shift = np.eye(self.n_states) if self.dt is not None else np.zeros_like(self.a)
        return self.c @ np.linalg.solve(shift - self.a, self.b) + self.d

    def __neg__(self) -> "StateSpace":
        return StateSpace(self.a, self.b, -self.c, -self.d, self.dt)


def series(first: StateSpace, second: StateSpace) -> StateSpace:
    """Cascade ``y = second(first(u))``, i.e. the transfer matrix ``second * first``.

    State vector of the result is ``[x_first; x_second]``.
    """
    if first.n_outputs != second.n_inputs:
        raise ValueError(
            f"series: first has {first.n_outputs} outputs but second has {second.n_inputs} inputs"
        )
    if not _same_dt(first.dt, second.dt):
        raise ValueError(f"series: sample times differ ({first.dt} vs {second.dt})")
    n1, n2 = first.n_states, second.n_states
    a = np.block(
        [
            [first.a, np.zeros((n1, n2))],
            [second.b @ first.c, second.a],
        ]
    )
    b = np.vstack([first.b, second.b @ first.d])
    c = np.hstack([second.d @ first.c, second.c])
    d = second.d @ first.d
    return StateSpace(a, b, c, d, first.dt)


def append(*systems: StateSpace) -> StateSpace:
    """Block-diagonal (parallel, unconnected) combination ``diag(G1, G2, ...)``."""
    if not systems:
        raise ValueError("append needs at least one system")
    dt = systems[0].dt
    if any(not _same_dt(s.dt, dt) for s in systems):
        raise ValueError("append: sample times differ")
    return StateSpace(
        la.block_diag(*[s.a for s in systems])
        if any(s.n_states for s in systems)
        else np.zeros((0, 0)),
        la.block_diag(*[s.b for s in systems]),
        la.block_diag(*[s.c for s in systems]),
        la.block_diag(*[s.d for s in systems]),
        dt,
    )


def feedback_closed_loop(
    plant: StateSpace, controller: StateSpace, *, include_u: bool = False
) -> StateSpace:
    """Negative-feedback loop ``e = r - y, u = K e, y = G u``; returns ``r -> y``.

    With ``include_u=True`` the outputs are ``[y; u]``.  State vector is
    ``[x_plant; x_controller]``.  Both systems must be continuous, or both
    discrete with the same ``dt``.  Direct feedthrough in both is allowed as
    long as ``I + D_K D_G`` is invertible (well-posed loop).
    """
    if not _same_dt(plant.dt, controller.dt):
        raise ValueError(
            f"feedback_closed_loop: sample times differ ({plant.dt} vs {controller.dt})"
        )
    if controller.n_inputs != plant.n_outputs or controller.n_outputs != plant.n_inputs:
        raise ValueError("feedback_closed_loop: controller must map plant outputs to plant inputs")
    ag, bg, cg, dg = plant.a, plant.b, plant.c, plant.d
    ak, bk, ck, dk = controller.a, controller.b, controller.c, controller.d
    m = plant.n_inputs
    ill = np.eye(m) + dk @ dg
    if np.linalg.cond(ill) > 1e12:
        raise ValueError("feedback_closed_loop: I + Dk Dg is singular (ill-posed loop)")
    phi = np.linalg.inv(ill)
    # u = phi (Ck xk + Dk r - Dk Cg xg)
    u_xg = -phi @ dk @ cg
    u_xk = phi @ ck
    u_r = phi @ dk
    # y = Cg xg + Dg u ;  e = r - y
    y_xg = cg + dg @ u_xg
    y_xk = dg @ u_xk
    y_r = dg @ u_r
    a = np.block(
        [
            [ag + bg @ u_xg, bg @ u_xk],
            [-bk @ y_xg, ak - bk @ y_xk],
        ]
    )
    b = np.vstack([bg @ u_r, bk @ (np.eye(plant.n_outputs) - y_r)])
    c = np.hstack([y_xg, y_xk])
    d = y_r
    if include_u:
        c = np.vstack([c, np.hstack([u_xg, u_xk])])
        d = np.vstack([d, u_r])
    return StateSpace(a, b, c, d, plant.dt)


def is_stable(sys: StateSpace, *, margin: float = 0.0) -> bool:
    """Asymptotic stability: continuous ``Re(p) < -margin``, discrete ``|z| < 1 - margin``."""
    p = sys.poles()
    if p.size == 0:
        return True
    if sys.dt is None:
        return bool(np.all(p.real < -margin))
    return bool(np.all(np.abs(p) < 1.0 - margin))


# --------------------------------------------------------------------------
# Norms
# --------------------------------------------------------------------------


def _default_grid(sys: StateSpace, n: int = 2000) -> np.ndarray:
    """Log grid spanning the pole magnitudes by two decades either side
    (discrete: equivalent s-plane magnitudes, capped at Nyquist)."""
    p = sys.poles()
    if sys.dt is not None:
        p = p[np.abs(p) > 0]
        p = np.log(p.astype(complex)) / sys.dt
    mags = np.abs(p)
    mags = mags[mags > 1e-12]
    lo = min(mags.min() / 100.0, 1e-3) if mags.size else 1e-3
    hi = max(mags.max() * 100.0, 1e3) if mags.size else 1e3
    if sys.dt is not None:
        hi = math.pi / sys.dt * (1.0 - 1e-9)
        lo = min(lo, hi * 1e-6)
    return np.logspace(math.log10(lo), math.log10(hi), n)


def _sigma_max(sys: StateSpace, w: np.ndarray) -> np.ndarray:
    h = sys.freqresp(w)  # (p, m, k)
    return np.linalg.svd(np.moveaxis(h, -1, 0), compute_uv=False)[:, 0]


def hinf_norm(
    sys: StateSpace, w: Sequence[float] | np.ndarray | None = None
) -> tuple[float, float]:
    """H-infinity norm by dense frequency gridding plus a local refinement.

    Returns ``(norm, w_peak)``.  Intended for *stable* systems; the result is
    a lower bound that is accurate to the refinement tolerance (~1e-9 rel)
    when the grid resolves the peak.  The value at infinite frequency
    (``sigma_max(D)``) is included for continuous systems.
    """
    w = _default_grid(sys) if w is None else np.asarray(w, dtype=float)
    s = _sigma_max(sys, w)
    k = int(np.argmax(s))
    best, w_best = float(s[k]), float(w[k])
    if 0 < k < w.size - 1 and w[k - 1] > 0:
        lo, hi = math.log(w[k - 1]), math.log(w[k + 1])
        res = opt.minimize_scalar(
            lambda lw: -float(_sigma_max(sys, np.array([math.exp(lw)]))[0]),
            bounds=(lo, hi),
            method="bounded",
            options={"xatol": 1e-10},
        )
        if -res.fun > best:
            best, w_best = float(-res.fun), float(math.exp(res.x))
    if sys.dt is None and sys.d.size:
        d_norm = float(np.linalg.norm(sys.d, 2))
        if d_norm > best:
            best, w_best = d_norm, math.inf
    return best, w_best


def _gang_of_four_ext(plant: StateSpace, controller: StateSpace) -> StateSpace:
    """``[I; K] (I + G K)^-1 [I  G]`` for negative feedback (inputs: output
    disturbance w1 and input disturbance w2; outputs: y-side and u-side)."""
    p = plant.n_outputs
    # z1 = (I + G K)^-1 (w1 + G w2) is the controller input, z2 = K z1, and the
    # plant input is w2 - z2 (negative feedback), so z1 = w1 + G (w2 - z2).
    ag, bg, cg, dg = plant.a, plant.b, plant.c, plant.d
    ak, bk, ck, dk = controller.a, controller.b, controller.c, controller.d
    ill = np.eye(p) + dg @ dk
    phi = np.linalg.inv(ill)
    # z1 = w1 + Cg xg + Dg (w2 - z2),  z2 = Ck xk + Dk z1
    # => (I + Dg Dk) z1 = w1 + Cg xg + Dg w2 - Dg Ck xk
    z1_xg = phi @ cg
    z1_xk = -phi @ dg @ ck
    z1_w1 = phi
    z1_w2 = phi @ dg
    z2_xg = dk @ z1_xg
    z2_xk = ck + dk @ z1_xk
    z2_w1 = dk @ z1_w1
    z2_w2 = dk @ z1_w2
    # xg' = Ag xg + Bg (w2 - z2) ; xk' = Ak xk + Bk z1
    a = np.block(
        [
            [ag - bg @ z2_xg, -bg @ z2_xk],
            [bk @ z1_xg, ak + bk @ z1_xk],
        ]
    )
    b = np.block([[-bg @ z2_w1, bg - bg @ z2_w2], [bk @ z1_w1, bk @ z1_w2]])
    c = np.block([[z1_xg, z1_xk], [z2_xg, z2_xk]])
    d = np.block([[z1_w1, z1_w2], [z2_w1, z2_w2]])
    return StateSpace(a, b, c, d, plant.dt)


def ncf_margin(
    plant: StateSpace,
    controller: StateSpace,
    w: Sequence[float] | np.ndarray | None = None,
) -> tuple[float, float]:
    """Normalised-coprime-factor stability margin ``b(G, K)`` (negative feedback).

    ``b = 1 / || [I; K] (I + G K)^-1 [I  G] ||_inf`` if the loop is internally
    stable, else 0.  Same quantity as MATLAB ``ncfmargin(P, C)`` (default
    sign -1).  Returns ``(b, w_peak)``.
    """
    cl = _gang_of_four_ext(plant, controller)
    if not is_stable(cl):
        return 0.0, float("nan")
    norm, wp = hinf_norm(cl, w)
    return 1.0 / norm, wp


# --------------------------------------------------------------------------
# Riccati solutions, normalised coprime factors
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class _GmRiccati:
    """Solutions of the two generalised algebraic Riccati equations of the
    normalised-coprime-factor robust stabilisation problem ([SP05] 9.4.1,
    general D case; [MG92] section III)."""

    x: np.ndarray  # control ARE
    z: np.ndarray  # filter ARE (left coprime factorisation)
    s: np.ndarray  # S = I + D^T D
    r: np.ndarray  # R = I + D D^T
    gamma_min: float


def _gm_riccati(g: StateSpace) -> _GmRiccati:
    if g.dt is not None:
        raise ValueError("ncfsyn: only continuous-time shaped plants are supported (dt=None)")
    if g.n_states == 0:
        raise ValueError("ncfsyn: the shaped plant has no states")
    a, b, c, d = g.a, g.b, g.c, g.d
    m, p = g.n_inputs, g.n_outputs
    s = np.eye(m) + d.T @ d
    r = np.eye(p) + d @ d.T
    # A_r = A - B S^-1 D^T C
    ar = a - b @ np.linalg.solve(s, d.T @ c)
    q_x = c.T @ np.linalg.solve(r, c)
    q_z = b @ np.linalg.solve(s, b.T)
    try:
        # X:  A_r^T X + X A_r - X B S^-1 B^T X + C^T R^-1 C = 0
        x = la.solve_continuous_are(ar, b, q_x, s)
        # Z:  A_r Z + Z A_r^T - Z C^T R^-1 C Z + B S^-1 B^T = 0
        z = la.solve_continuous_are(ar.T, c.T, q_z, r)
    except (np.linalg.LinAlgError, ValueError) as exc:  # pragma: no cover - message path
        raise ValueError(
            "ncfsyn: Riccati equations have no stabilising solution; the shaped plant must be "
            "stabilisable and detectable (check for unstable/imaginary-axis hidden modes)"
        ) from exc
    x = 0.5 * (x + x.T)
    z = 0.5 * (z + z.T)
    rho = float(np.max(np.real(la.eigvals(x @ z))))
    gamma_min = math.sqrt(1.0 + max(rho, 0.0))
    return _GmRiccati(x=x, z=z, s=s, r=r, gamma_min=gamma_min)


def normalized_left_coprime_factors(g: StateSpace) -> tuple[StateSpace, StateSpace]:
    """Normalised left coprime factors ``G = M~^-1 N~`` ([SP05] 4.1.5, general D).

    ``[N~ M~] = [A + H C | B + H D, H ; R^-1/2 C | R^-1/2 D, R^-1/2]`` with
    ``H = -(B D^T + Z C^T) R^-1`` and Z the stabilising solution of the filter
    ARE used by :func:`ncfsyn`.  Returns ``(N, M)``; ``N N* + M M* = I``.
    """
    ric = _gm_riccati(g)
    a, b, c, d = g.a, g.b, g.c, g.d
    r = ric.r
    h = -(b @ d.T + ric.z @ c.T) @ np.linalg.inv(r)
    r_mhalf = np.real(la.fractional_matrix_power(r, -0.5))
    r_mhalf = 0.5 * (r_mhalf + r_mhalf.T)
    a_f = a + h @ c
    n_sys = StateSpace(a_f, b + h @ d, r_mhalf @ c, r_mhalf @ d)
    m_sys = StateSpace(a_f, h, r_mhalf @ c, r_mhalf)
    return n_sys, m_sys


def hankel_norm(sys: StateSpace) -> float:
    """Hankel norm ``sqrt(lambda_max(P Q))`` of a stable continuous system
    from its controllability (P) and observability (Q) gramians."""
    if sys.dt is not None:
        raise ValueError("hankel_norm: continuous-time systems only")
    if not is_stable(sys):
        raise ValueError("hankel_norm: system must be stable")
    if sys.n_states == 0:
        return 0.0
    pc = la.solve_continuous_lyapunov(sys.a, -sys.b @ sys.b.T)
    qo = la.solve_continuous_lyapunov(sys.a.T, -sys.c.T @ sys.c)
    return math.sqrt(max(float(np.max(np.real(la.eigvals(pc @ qo)))), 0.0))


# --------------------------------------------------------------------------
# Synthesis
# --------------------------------------------------------------------------


def _descriptor_to_state_space(
    e: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray, rtol: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Convert ``E x' = A x + B u, y = C x + D u`` to a regular realisation.

    Uses the SVD ``E = U diag(S1, 0) V^T`` and eliminates the algebraic part
    (the procedure of SLICOT SB10JD); needed for the optimal (gamma =
    gamma_min) controller, where ``E = (1 - gamma^2) I + Z X`` is singular.
    """
    u, sv, vt = la.svd(e)
    tol = rtol * max(sv[0], 1.0) if sv.size else 0.0
    r = int(np.sum(sv > tol))
    n = e.shape[0]
    at = u.T @ a @ vt.T
    bt = u.T @ b
    ct = c @ vt.T
    if r == n:
        return np.linalg.solve(e, a), np.linalg.solve(e, b), c, d
    a11, a12, a21, a22 = at[:r, :r], at[:r, r:], at[r:, :r], at[r:, r:]
    b1, b2 = bt[:r], bt[r:]
    c1, c2 = ct[:, :r], ct[:, r:]
    # 0 = A21 z1 + A22 z2 + B2 u  ->  z2 = -A22^-1 (A21 z1 + B2 u)
    try:
        a22_a21 = np.linalg.solve(a22, a21)
        a22_b2 = np.linalg.solve(a22, b2)
    except np.linalg.LinAlgError as exc:
        raise ValueError(
            "ncfsyn: descriptor controller has an impulsive part (A22 singular)"
        ) from exc
    s1_inv = 1.0 / sv[:r]
    ak = s1_inv[:, None] * (a11 - a12 @ a22_a21)
    bk = s1_inv[:, None] * (b1 - a12 @ a22_b2)
    ck = c1 - c2 @ a22_a21
    dk = d - c2 @ a22_b2
    return ak, bk, ck, dk


def ncfsyn(shaped: StateSpace, factor: float = 1.1) -> tuple[StateSpace, float, float]:
    """Robust stabilisation of the normalised left coprime factors of ``shaped``.

    Implements the Glover-McFarlane central controller for a shaped plant
    ``Gs = [A, B; C, D]`` with arbitrary D: the ``K_inf`` of the BR-DCT paper's
    eq. 46, ``gamma = min || [I; K_inf] (I - Gs K_inf)^-1 [Gs I] ||_inf`` (written
    there for positive feedback), as in [SP05] 9.4.1 "the general case D != 0",
    [MG92] and SLICOT SB10ID:

    * ``S = I + D^T D``, ``R = I + D D^T``, ``A_r = A - B S^-1 D^T C``
    * X: ``A_r^T X + X A_r - X B S^-1 B^T X + C^T R^-1 C = 0``
    * Z: ``A_r Z + Z A_r^T - Z C^T R^-1 C Z + B S^-1 B^T = 0``
    * ``gamma_min = (1 + rho(X Z))^(1/2) = (1 - ||[N~ M~]||_H^2)^(-1/2)``
    * ``F = -S^-1 (D^T C + B^T X)``, ``L = (1 - gamma^2) I + X Z``
    * positive-feedback controller ([SP05] central controller)::

          K_pos = [ A + B F + gamma^2 L^-T Z C^T (C + D F) | gamma^2 L^-T Z C^T ]
                  [ B^T X                                  | -D^T               ]

    For ``factor == 1`` (optimal, ``L`` singular) the descriptor form
    ``L^T x' = ...`` is reduced to a regular state-space model of lower order.

    Parameters
    ----------
    shaped : StateSpace
        Continuous shaped plant ``Gs = W2 G W1`` (paper eq. 44), stabilisable and
        detectable; any feedthrough ``D``.
    factor : float, optional
        ``gamma / gamma_min >= 1`` (default 1.1: 10 % sub-optimal, the usual choice
        that keeps the controller order equal to the plant's).

    Returns
    -------
    K_inf : StateSpace
        Controller for **negative feedback** ``u = K_inf (r - y)`` (``K_inf = -K_pos``);
        it achieves ``|| [I; K_inf](I + Gs K_inf)^-1 [I Gs] ||_inf <= gamma``, i.e. a
        normalised coprime stability margin ``b(Gs, K_inf) >= 1/gamma``.
    gamma_min : float
        Smallest achievable ``gamma`` (``(1 + rho(X Z))^(1/2)``).
    gamma : float
        ``factor * gamma_min``; ``epsilon = 1/gamma`` is the paper's margin of eq. 45.

    Raises
    ------
    ValueError
        ``factor`` below 1 or not finite; a discrete or state-less ``shaped``; a
        Riccati equation without a stabilising solution (plant not
        stabilisable/detectable).

    References
    ----------
    BR-DCT paper, eq. 44-46; [GM89]; [MG92]; [SP05] 9.4.1.
    """
    if not (factor >= 1.0 and math.isfinite(factor)):
        raise ValueError(f"ncfsyn: factor must be >= 1, got {factor}")
    ric = _gm_riccati(shaped)
    a, b, c, d = shaped.a, shaped.b, shaped.c, shaped.d
    x, z, s = ric.x, ric.z, ric.s
    n = shaped.n_states
    gamma = factor * ric.gamma_min
    g2 = gamma * gamma
    f = -np.linalg.solve(s, d.T @ c + b.T @ x)
    e = (1.0 - g2) * np.eye(n) + z @ x  # = L^T
    bcp = g2 * z @ c.T
    acp = e @ (a + b @ f) + bcp @ (c + d @ f)
    ccp = b.T @ x
    dcp = -d.T
    rtol = 1e-8 if factor == 1.0 else 1e-13
    ak, bk, ck, dk = _descriptor_to_state_space(e, acp, bcp, ccp, dcp, rtol)
    k_inf = StateSpace(ak, bk, -ck, -dk)  # negative-feedback sign convention
    return k_inf, ric.gamma_min, gamma


@dataclass(frozen=True)
class LoopShapingDesign:
    """Result of :func:`loopshape`.

    ``shaped = w2 * plant * w1``; ``k_inf`` is the central controller for the
    shaped plant; ``controller = w1 * k_inf * w2`` is the final controller for
    the physical plant, used as ``u = controller(e)``, ``e = r - y``
    (negative feedback).  ``epsilon = 1/gamma`` is the guaranteed normalised
    coprime stability margin of ``(shaped, k_inf)``; ``epsilon_max =
    1/gamma_min`` the best achievable one.
    """

    plant: StateSpace
    w1: StateSpace
    shaped: StateSpace
    k_inf: StateSpace
    controller: StateSpace
    gamma_min: float
    gamma: float
    epsilon: float
    w2: StateSpace = field(default_factory=lambda: StateSpace.static(1.0))

    @property
    def epsilon_max(self) -> float:
        return 1.0 / self.gamma_min

    def closed_loop(self, *, include_u: bool = False) -> StateSpace:
        """Continuous closed loop ``r -> y`` (``[y; u]``) with the physical plant."""
        return feedback_closed_loop(self.plant, self.controller, include_u=include_u)


def _as_system(w: StateSpace | np.ndarray | float | None, size: int) -> StateSpace:
    if w is None:
        return StateSpace.static(np.eye(size))
    if isinstance(w, StateSpace):
        return w
    g = np.array(w, dtype=float)
    if g.ndim == 0:
        g = g * np.eye(size)
    return StateSpace.static(g)


def loopshape(
    plant: StateSpace,
    w1: StateSpace,
    factor: float = 1.1,
    *,
    w2: StateSpace | np.ndarray | Sequence[float] | float | None = None,
) -> LoopShapingDesign:
    """Glover-McFarlane loop-shaping design procedure ([SP05] 9.4.2, [MG92]).

    1. shaped plant ``Gs = W2 G W1`` (paper eq. 44; W1: dynamic pre-compensator,
       e.g. :func:`integral_weight`, including input scaling; W2: usually a
       constant output scaling/weighting, diagonal vector or matrix);
    2. ``K_inf, gamma_min, gamma = ncfsyn(Gs, factor)`` (eq. 45-46);
    3. final controller ``K = W1 K_inf W2`` (negative feedback, u = K e).

    Parameters
    ----------
    plant : StateSpace
        Continuous plant ``G`` (n_outputs x n_inputs).
    w1 : StateSpace or array_like or float
        Pre-compensator ``W1`` with ``n_inputs`` outputs; a matrix or a scalar is a
        static gain.
    factor : float, optional
        ``gamma / gamma_min`` passed to :func:`ncfsyn` (default 1.1).
    w2 : StateSpace or array_like or float, optional
        Post-compensator ``W2`` with ``n_outputs`` inputs (default identity).

    Returns
    -------
    LoopShapingDesign
        Shaped plant, ``K_inf``, the final controller and ``gamma_min``, ``gamma``,
        ``epsilon = 1/gamma``.

    Raises
    ------
    ValueError
        A discrete ``plant`` (design in continuous time, then :func:`discretize`);
        ``w1``/``w2`` whose sizes do not fit the plant; any error of :func:`ncfsyn`.

    References
    ----------
    BR-DCT paper, eq. 44-46; [MG92]; [SP05] 9.4.2.
    """
    if plant.dt is not None:
        raise ValueError("loopshape: design is done in continuous time; discretise afterwards")
    w1 = _as_system(w1, plant.n_inputs)
    w2s = _as_system(w2, plant.n_outputs)
    if w1.n_outputs != plant.n_inputs:
        raise ValueError("loopshape: w1 must have as many outputs as the plant has inputs")
    if w2s.n_inputs != plant.n_outputs:
        raise ValueError("loopshape: w2 must have as many inputs as the plant has outputs")
    shaped = series(series(w1, plant), w2s)
    k_inf, gamma_min, gamma = ncfsyn(shaped, factor)
    controller = series(series(w2s, k_inf), w1)
    return LoopShapingDesign(
        plant=plant,
        w1=w1,
        shaped=shaped,
        k_inf=k_inf,
        controller=controller,
        gamma_min=gamma_min,
        gamma=gamma,
        epsilon=1.0 / gamma,
        w2=w2s,
    )


def integral_weight(
    n: int,
    gain: float | Sequence[float],
    zero_rad_s: float | Sequence[float],
) -> StateSpace:
    """Diagonal PI pre-compensator ``W1(s) = diag(k_i (s + z_i) / s)``.

    Gives integral action in every channel with ``z_i > 0``; a channel with
    ``z_i == 0`` is a pure gain ``k_i`` (no integrator state).  Realisation:
    ``x_i' = u_i``, ``y_i = k_i z_i x_i + k_i u_i``.

    Parameters
    ----------
    n : int
        Number of channels (>= 1).
    gain : float or sequence of float
        ``k_i`` (non-zero), one for all channels or one per channel.
    zero_rad_s : float or sequence of float
        ``z_i >= 0`` in rad/s, one for all channels or one per channel.

    Returns
    -------
    StateSpace
        ``W1`` with one integrator state per channel with ``z_i > 0``.

    Raises
    ------
    ValueError
        ``n < 1``, a negative or non-finite zero, a zero or non-finite gain.

    References
    ----------
    The pre-compensator ``W(s)`` of the BR-DCT paper's eq. 44; [SP05] 9.4.2.
    """
    if n < 1:
        raise ValueError("integral_weight: n must be >= 1")
    k = np.broadcast_to(np.asarray(gain, dtype=float), (n,)).copy()
    z = np.broadcast_to(np.asarray(zero_rad_s, dtype=float), (n,)).copy()
    if np.any(z < 0) or not np.all(np.isfinite(z)) or not np.all(np.isfinite(k)):
        raise ValueError("integral_weight: zeros must be finite and >= 0")
    if np.any(k == 0):
        raise ValueError("integral_weight: gains must be non-zero")
    idx = np.flatnonzero(z > 0)
    ni = idx.size
    b = np.zeros((ni, n))
    c = np.zeros((n, ni))
    for j, i in enumerate(idx):
        b[j, i] = 1.0
        c[i, j] = k[i] * z[i]
    return StateSpace(np.zeros((ni, ni)), b, c, np.diag(k))


def discretize(
    sys: StateSpace,
    dt: float,
    method: str = "tustin",
    *,
    prewarp_rad_s: float | None = None,
) -> StateSpace:
    """Discretise a continuous system with ``scipy.signal.cont2discrete``.

    For Tustin, ``prewarp_rad_s = w0`` makes the discrete response match the
    continuous one exactly at ``w0``: ``s = w0 / tan(w0 dt / 2) * (z - 1)/(z + 1)``,
    realised as plain Tustin with the effective step ``2 tan(w0 dt/2) / w0``.

    Parameters
    ----------
    sys : StateSpace
        Continuous system (``sys.dt is None``).
    dt : float
        Sample time in s (> 0).
    method : str, optional
        ``"tustin"``/``"bilinear"`` (default), ``"zoh"``, ``"foh"``, ``"euler"``,
        ``"backward_diff"``, ``"impulse"``.
    prewarp_rad_s : float, optional
        Tustin pre-warping frequency ``w0`` in rad/s, ``0 < w0 dt < pi``.

    Returns
    -------
    StateSpace
        Discrete system with sample time ``dt`` (a static system stays static).

    Raises
    ------
    ValueError
        ``sys`` already discrete; ``dt`` not positive and finite; pre-warping with a
        method other than Tustin or at or above the Nyquist frequency.

    References
    ----------
    [SP05] (bilinear transformation); the BR-DCT paper runs the loop-shaping
    controller of eq. 46 at the controller's sample time.
    """
    if sys.dt is not None:
        raise ValueError("discretize: system is already discrete")
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError("discretize: dt must be positive")
    meth = method.lower()
    if meth == "tustin":
        meth = "bilinear"
    dt_eff = dt
    if prewarp_rad_s is not None:
        if meth != "bilinear":
            raise ValueError("discretize: prewarp only applies to the tustin method")
        w0 = float(prewarp_rad_s)
        if not (0 < w0 * dt < math.pi):
            raise ValueError("discretize: prewarp frequency must lie below Nyquist")
        dt_eff = 2.0 * math.tan(0.5 * w0 * dt) / w0
    if sys.n_states == 0:
        return StateSpace(sys.a, sys.b, sys.c, sys.d, dt)
    ad, bd, cd, dd, _ = sig.cont2discrete((sys.a, sys.b, sys.c, sys.d), dt_eff, method=meth)
    return StateSpace(ad, bd, cd, dd, dt)


def modal_form(sys: StateSpace, *, max_condition: float = 1e8) -> StateSpace:
    """Similar realisation with ``A`` in real block-diagonal (modal) form.

    Same transfer function; used for the runtime controller because a nearly diagonal ``A``
    needs far fewer multiplications per sample. Falls back to ``sys`` unchanged when the
    eigenvector matrix is ill-conditioned (defective or nearly repeated poles).
    """
    from scipy.linalg import cdf2rdf

    if sys.n_states == 0:
        return sys
    w, v = np.linalg.eig(sys.a)
    wr, vr = cdf2rdf(w, v)
    if not np.isfinite(np.linalg.cond(vr)) or np.linalg.cond(vr) > max_condition:
        return sys
    t_inv = np.linalg.inv(vr)
    a = t_inv @ sys.a @ vr
    b = t_inv @ sys.b
    c = sys.c @ vr
    tol = 1e-13 * max(1.0, float(np.max(np.abs(a))))
    a[np.abs(a) < tol] = 0.0
    return StateSpace(a, b, c, sys.d.copy(), sys.dt)


def sensitivity(
    plant: StateSpace, controller: StateSpace, w: Sequence[float] | np.ndarray
) -> np.ndarray:
    """Singular values of ``S(jw) = (I + G K)^-1`` (output sensitivity,
    negative feedback), shape ``(n_outputs, len(w))``, descending per column."""
    if not _same_dt(plant.dt, controller.dt):
        raise ValueError("sensitivity: sample times differ")
    w = np.atleast_1d(np.asarray(w, dtype=float))
    g = np.moveaxis(plant.freqresp(w), -1, 0)
    k = np.moveaxis(controller.freqresp(w), -1, 0)
    eye = np.eye(plant.n_outputs)[None]
    s = np.linalg.inv(eye + g @ k)
    return np.linalg.svd(s, compute_uv=False).T


# --------------------------------------------------------------------------
# Runtime controller
# --------------------------------------------------------------------------


class DiscreteController:
    """Runtime form of a discrete :class:`StateSpace` (1 ms loop).

    ``step(e)`` computes ``u[k] = C x[k] + D e[k]`` then
    ``x[k+1] = A x[k] + B e[k]`` with pure-Python floats only: the matrices
    are stored as tuples of tuples at construction, because at this size
    numpy call overhead dominates the arithmetic.
    """

    __slots__ = ("_ab", "_cd", "_ab_sparse", "_cd_sparse", "_diag", "_n", "_m", "_p", "_x", "dt")

    def __init__(self, sys: StateSpace):
        if sys.dt is None:
            raise ValueError("DiscreteController needs a discrete system (discretize() it first)")
        self.dt: float = float(sys.dt)
        self._n, self._m, self._p = sys.n_states, sys.n_inputs, sys.n_outputs
        # rows of [A B] and [C D] acting on the stacked vector [x; e]
        self._ab: tuple[tuple[float, ...], ...] = tuple(
            tuple(float(v) for v in row) for row in np.hstack([sys.a, sys.b])
        )
        self._cd: tuple[tuple[float, ...], ...] = tuple(
            tuple(float(v) for v in row) for row in np.hstack([sys.c, sys.d])
        )
        # the same rows with their exact zeros dropped: (index, value) pairs; a modal
        # realisation (see modal_form) makes A nearly diagonal, so step() does far less work
        self._ab_sparse = tuple(tuple((j, v) for j, v in enumerate(row) if v != 0.0) for row in self._ab)
        self._cd_sparse = tuple(tuple((j, v) for j, v in enumerate(row) if v != 0.0) for row in self._cd)
        # fast path for a diagonal A (modal form with real poles): a_i, columns of B, rows of C, D
        a = np.asarray(sys.a, dtype=float)
        self._diag = None
        if self._n and np.count_nonzero(a - np.diag(np.diag(a))) == 0:
            self._diag = (
                tuple(float(v) for v in np.diag(a)),
                tuple(tuple(float(v) for v in col) for col in np.asarray(sys.b, dtype=float).T),
                tuple(tuple(float(v) for v in row) for row in np.asarray(sys.c, dtype=float)),
                tuple(tuple(float(v) for v in row) for row in np.asarray(sys.d, dtype=float)),
            )
        self._x: tuple[float, ...] = (0.0,) * self._n

    @property
    def n_states(self) -> int:
        return self._n

    @property
    def n_inputs(self) -> int:
        return self._m

    @property
    def n_outputs(self) -> int:
        return self._p

    @property
    def state(self) -> tuple[float, ...]:
        return self._x

    @state.setter
    def state(self, x: Sequence[float]) -> None:
        if len(x) != self._n:
            raise ValueError(f"state must have {self._n} entries")
        self._x = tuple(float(v) for v in x)

    def reset(self) -> None:
        """Zero the controller state."""
        self._x = (0.0,) * self._n

    def output(self, e: Sequence[float]) -> tuple[float, ...]:
        """``u = C x + D e`` without advancing the state."""
        v = self._x + tuple(e)
        return tuple([sum([a * b for a, b in zip(row, v)]) for row in self._cd])

    def step(self, e: Sequence[float]) -> tuple[float, ...]:
        """One sample: return ``u[k]`` and advance the state to ``x[k+1]``."""
        if len(e) != self._m:
            raise ValueError(f"step: expected {self._m} inputs, got {len(e)}")
        if self._diag is not None and self._m == 2:
            ad, (b0, b1), c, d = self._diag
            e0, e1 = e
            xs = self._x
            u2 = tuple([sum(map(mul, row, xs)) + dr[0] * e0 + dr[1] * e1 for row, dr in zip(c, d)])
            self._x = tuple([ai * xi + p * e0 + q * e1 for ai, xi, p, q in zip(ad, xs, b0, b1)])
            return u2
        v = self._x + tuple(e)
        u = tuple([sum([c * v[j] for j, c in row]) for row in self._cd_sparse])
        self._x = tuple([sum([c * v[j] for j, c in row]) for row in self._ab_sparse])
        return u

    def set_state_for_output(
        self, u0: Sequence[float], e0: Sequence[float], *, hold: bool = True
    ) -> tuple[float, ...]:
        """Bumpless initialisation: choose x so that ``C x + D e0 = u0``.

        The output equation is satisfied in the least-squares sense (exactly
        if C has full row rank).  With ``hold=True`` the remaining freedom
        (null space of C) is used to minimise the state increment
        ``||(A - I) x + B e0||`` so that, for a constant error, the output
        also moves as little as possible on the following samples; with
        ``hold=False`` the minimum-norm state is taken.  numpy is used here
        (init time only).  Returns the resulting output ``C x + D e0``.
        """
        u0v = np.asarray(u0, dtype=float).reshape(self._p)
        e0v = np.asarray(e0, dtype=float).reshape(self._m)
        n = self._n
        if n == 0:
            return self.output(tuple(e0v))
        ab = np.array(self._ab)
        cd = np.array(self._cd)
        a, b = ab[:, :n], ab[:, n:]
        c, d = cd[:, :n], cd[:, n:]
        rhs = u0v - d @ e0v
        x_p, *_ = np.linalg.lstsq(c, rhs, rcond=None)
        if hold:
            _, sv, vt = np.linalg.svd(c)
            rank = int(np.sum(sv > 1e-12 * max(sv.max(initial=0.0), 1.0)))
            null = vt[rank:].T
            if null.shape[1]:
                m_inc = (a - np.eye(n)) @ null
                y, *_ = np.linalg.lstsq(m_inc, -((a - np.eye(n)) @ x_p + b @ e0v), rcond=None)
                x_p = x_p + null @ y
        self._x = tuple(float(v) for v in x_p)
        return self.output(tuple(float(v) for v in e0v))

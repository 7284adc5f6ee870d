"""Worst value of a function quadratic in the momenta over the momentum ellipsoid of a sublevel set of Hd.

Over a fixed q, the states of ``{Hd <= l}`` (Hd of eq. 4, ``1/2 p^T Md(q)^-1 p + Vd(q) - Vd(q_e)``)
have their momenta in the ellipsoid ``1/2 p^T Md^-1 p <= l - (Vd(q) - Vd(q_e))``.  With
``Md = L L^T`` (Cholesky) and ``r^2 = 2 (l - Vd(q) + Vd(q_e))``, ``p = r L w`` maps the unit ball
``|w| <= 1`` onto it.  The control law of eqs. 7-10 (and its q-derivatives, and the q-gradient
of Hd) is quadratic in p, ``f = a(q) + b(q)^T p + p^T C(q) p``: ``grad_q H`` and ``grad_q Hd``
hold ``1/2 p^T d(M^-1)/dq_i p`` and ``1/2 p^T d(Md^-1)/dq_i p``, ``J2 Md^-1 p`` is quadratic when
J2 is linear in p, and the damping term is linear.  So on the fibre

    f = a + beta^T w + w^T Q w,   beta = r L^T b,   Q = r^2 L^T C L,   |w| <= 1.

:func:`ball_max` bounds its maximum by Lagrangian duality (the trust-region subproblem, for
which the bound is exact): for every mu >= 0 with mu I - Q > 0,

    f(w) <= f(w) + mu (1 - |w|^2) = a + mu + beta^T w - w^T (mu I - Q) w
         <= a + mu + 1/4 beta^T (mu I - Q)^-1 beta                               (*)

(the maximum of a concave quadratic in w).  Any such mu gives a valid upper bound; the
smallest one over mu equals the maximum (strong duality of the trust-region subproblem).
In the eigenbasis of Q (eigenvalues k_i, beta~ = V^T beta) the bound is
``phi(mu) = a + mu + 1/4 sum beta~_i^2 / (mu - k_i)``, convex on mu > max(0, k_max), whose
minimiser is bisected on the sign of ``phi' = 1 - 1/4 sum beta~_i^2 / (mu - k_i)^2``
(increasing; the root lies below ``max(0, k_max) + |beta| / 2``).  The point
``w = 1/2 (mu I - Q)^-1 beta`` (scaled into the ball) gives a lower bound, so the bound's gap
is known at every node.  With Q = 0 (f affine in p) it is the closed form
``a + |beta| = a + r sqrt(b^T Md b)``.
"""

from __future__ import annotations

import numpy as np
import sympy as sp

from idapbc.core.lambdify import numpy_function
from idapbc.core.symbolic import Matrix

#: Bisection steps on the dual variable mu.  The bound is valid at every step; phi is convex with
#: its minimum at the root, so its excess is quadratic in the error of mu: about 2^-(2 steps) relative.
DUAL_STEPS = 30


def quadratic_parts(f: sp.Expr, p) -> tuple:
    """``(a, b, C)`` with ``f = a + b^T p + p^T C p`` when f is quadratic in p: the value, the
    gradient and half the Hessian in p, all at p = 0."""
    at0 = {pi: 0 for pi in p}
    a = f.xreplace(at0)
    grad = [sp.diff(f, pi) for pi in p]
    b = [g.xreplace(at0) for g in grad]
    C = [[sp.diff(g, pj).xreplace(at0) / 2 for pj in p] for g in grad]
    return a, b, C


def coefficient_function(exprs, q, p):
    """NumPy function ``q (..., n) -> (a (..., K), b (..., K, n), C (..., K, n, n))`` of the
    quadratic parts of the K expressions ``exprs`` (functions of q and p)."""
    n, K = len(q), len(exprs)
    entries = []
    for f in exprs:
        a, b, C = quadratic_parts(f, p)
        entries += [a, *b, *[c for row in C for c in row]]
    fn = numpy_function([q], Matrix(entries))
    width = 1 + n + n * n

    def call(qs):
        vals = np.asarray(fn(np.asarray(qs, float)), float).reshape(*np.shape(qs)[:-1], K, width)
        return vals[..., 0], vals[..., 1:1 + n], vals[..., 1 + n:].reshape(*vals.shape[:-1], n, n)

    return call


def quadratic_residual(exprs, q, p, coefficients, states: np.ndarray) -> float:
    """Worst relative difference between the K expressions and their quadratic parts at the
    (N, 2n) ``states``: zero (to rounding) exactly when every expression is quadratic in p."""
    n = len(q)
    exact = np.asarray(numpy_function([q, p], Matrix(list(exprs)))(states[:, :n], states[:, n:]), float)
    exact = exact.reshape(len(states), len(exprs))
    a, b, C = coefficients(states[:, :n])
    pp = states[:, n:]
    approx = a + np.einsum("ykn,yn->yk", b, pp) + np.einsum("yn,yknm,ym->yk", pp, C, pp)
    scale = 1.0 + np.abs(exact) + np.abs(a) + np.einsum("ykn,yn->yk", np.abs(b), np.abs(pp)) \
        + np.einsum("yn,yknm,ym->yk", np.abs(pp), np.abs(C), np.abs(pp))
    return float(np.max(np.abs(exact - approx) / scale)) if exact.size else 0.0


def ball_parts(b: np.ndarray, C: np.ndarray, L: np.ndarray) -> tuple:
    """Unit-level fibre data: ``(beta~_0, k_0, V)`` with ``L^T C L = V diag(k_0) V^T`` and
    ``beta~_0 = V^T L^T b``.  On the fibre of radius r, ``beta~ = r beta~_0`` and ``k = r^2 k_0``.
    Shapes: b (..., K, n), C (..., K, n, n), L (..., n, n) (lower Cholesky factor of Md)."""
    Lx = L[..., None, :, :]
    Q0 = np.swapaxes(Lx, -1, -2) @ (0.5 * (C + np.swapaxes(C, -1, -2))) @ Lx
    n = b.shape[-1]
    k0 = np.zeros(Q0.shape[:-1])
    V = np.broadcast_to(np.eye(n), Q0.shape).copy()
    quad = np.any(Q0 != 0, axis=(-2, -1))  # the affine rows keep k0 = 0, V = I
    if quad.any():
        k0[quad], V[quad] = np.linalg.eigh(Q0[quad])
    beta0 = np.einsum("...ji,...j->...i", V, np.einsum("...ji,...j->...i", np.broadcast_to(Lx, Q0.shape), b))
    return beta0, k0, V


def ball_max(a: np.ndarray, bt: np.ndarray, k: np.ndarray, steps: int = DUAL_STEPS) -> tuple:
    """Upper and lower bounds on ``max_{|w| <= 1} a + bt^T w + sum_i k_i w_i^2`` (module
    docstring, bound (*)), and the feasible w (eigenbasis) where the lower bound is attained.
    Shapes: a (...), bt and k (..., n).  The upper bound is rigorous for any number of
    ``steps``."""
    if not np.any(k):  # affine in w: the maximum a + |bt| at w = bt / |bt|, in closed form
        nb = np.sqrt(np.sum(bt * bt, axis=-1))
        w = np.where(nb[..., None] > 0, bt / np.where(nb > 0, nb, 1.0)[..., None], 0.0)
        return a + nb, a + np.sum(bt * w, axis=-1), w
    lo0 = np.maximum(0.0, k.max(axis=-1))
    gap = lo0[..., None] - k  # mu - k_i = t + gap_i >= t, computed without cancellation
    bt2 = bt * bt
    nb = np.sqrt(bt2.sum(axis=-1))

    def terms(t, power):
        # bt_i^2 / (mu - k_i)^power; a zero numerator contributes 0, a zero denominator +inf
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            return np.sum(np.where(bt2 > 0, bt2 / (t[..., None] + gap) ** power, 0.0), axis=-1)

    t_lo, t_hi = np.zeros_like(nb), 0.5 * nb  # phi'(t_hi) >= 0: every mu - k_i >= |bt| / 2
    for _ in range(steps):
        mid = 0.5 * (t_lo + t_hi)
        up = 1.0 - 0.25 * terms(mid, 2) >= 0
        t_hi = np.where(up, mid, t_hi)
        t_lo = np.where(up, t_lo, mid)
    # phi at the right bracket; phi(0) where it is finite and smaller (the minimum at the domain's edge)
    upper = np.minimum(a + lo0 + t_hi + 0.25 * terms(t_hi, 1), a + lo0 + 0.25 * terms(np.zeros_like(nb), 1))
    # a feasible point: the Lagrangian maximiser at mu, scaled into the ball, then pushed to the
    # sphere along the top eigenvector where k_max > 0 (raises both the linear and the quadratic term)
    d = t_hi[..., None] + gap
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.where((bt2 > 0) & (d > 0), bt / np.where(d > 0, 2.0 * d, 1.0), 0.0)
    norm = np.sqrt(np.sum(w * w, axis=-1))
    w = np.where(norm[..., None] > 1, w / np.maximum(norm, 1e-300)[..., None], w)
    top = np.argmax(k, axis=-1)[..., None]
    rest = np.maximum(0.0, 1.0 - np.sum(w * w, axis=-1))
    wt = np.take_along_axis(w, top, -1)[..., 0]
    sign = np.where(np.take_along_axis(bt, top, -1)[..., 0] < 0, -1.0, 1.0)
    bumped = np.take_along_axis(k, top, -1)[..., 0] > 0
    np.put_along_axis(w, top, np.where(bumped, sign * np.sqrt(wt * wt + rest), wt)[..., None], -1)
    lower = a + np.sum(bt * w, axis=-1) + np.sum(k * w * w, axis=-1)
    return np.maximum(upper, lower), lower, w


def abs_ball_max(a: np.ndarray, bt: np.ndarray, k: np.ndarray) -> tuple:
    """Upper and lower bounds on ``max_{|w| <= 1} |a + bt^T w + sum_i k_i w_i^2|`` (the larger of
    the bounds on the maximum of f and of -f), and the w attaining the lower bound."""
    up1, lo1, w1 = ball_max(a, bt, k)
    up2, lo2, w2 = ball_max(-a, -bt, -k)
    return np.maximum(up1, up2), np.maximum(lo1, lo2), np.where((lo1 >= lo2)[..., None], w1, w2)


def fibre_abs_max(a, beta0, k0, r) -> tuple:
    """:func:`abs_ball_max` over the fibre of radius ``r`` (shape ``a.shape[:-1]``, one per node)
    for the K functions of :func:`ball_parts` data ``a (..., K), beta0, k0 (..., K, n)``."""
    r = np.asarray(r, float)[..., None]
    return abs_ball_max(a, r[..., None] * beta0, (r * r)[..., None] * k0)

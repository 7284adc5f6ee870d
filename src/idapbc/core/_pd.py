"""Sampled positive-definiteness checks: one helper for the numerical code.

A symbolic matrix is checked at sampled coordinates: the first point is the origin (the
equilibrium of every system in the zoo), the others uniform in ``[low, high)^n`` from a seeded
generator, so a check is reproducible.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def sample_points(n: int, samples: int, *, seed: int = 0, low: float = -np.pi, high: float = np.pi) -> np.ndarray:
    """``(samples, n)`` points: the origin, then seeded uniform samples."""
    pts = np.random.default_rng(seed).uniform(low, high, size=(samples, n))
    pts[0] = 0.0
    return pts


def min_eigenvalue(mats: np.ndarray) -> np.ndarray:
    """Smallest eigenvalue of each symmetric matrix (last two axes); ``-inf`` where an entry is
    not finite, so ``min_eigenvalue(M) > 0`` is the positive-definiteness test."""
    mats = np.asarray(mats, dtype=float)
    finite = np.isfinite(mats).all(axis=(-2, -1))
    eig = np.linalg.eigvalsh(np.where(finite[..., None, None], mats, 0.0)).min(axis=-1)
    return np.where(finite, eig, -np.inf)


#: Positive definite means a smallest eigenvalue above this times the matrix's size (its largest
#: |eigenvalue| or entry, at least 1): a matrix conditioned worse than 1e12 is singular in double
#: precision, and its inverse (M^-1, Md^-1 in every law) would be noise.
PD_RTOL = 1e-12


def start_problem(mats, q0s, names: Sequence[str]) -> str | None:
    """``None`` when every matrix of ``mats`` (shape ``(k, n, n)``: M at the start coordinates, rows
    of ``q0s``) is positive definite by :data:`PD_RTOL`, else the one-line reason naming the first
    start where it is not.  A run must not start where M^-1 does not exist: the coordinate box the
    model was checked on need not contain x0."""
    mats = np.asarray(mats, dtype=float)
    q0s = np.atleast_2d(np.asarray(q0s, dtype=float))
    finite = np.all(np.isfinite(mats), axis=(-2, -1))
    eig = np.full(mats.shape[0], -np.inf)
    if finite.any():
        sym = (mats[finite] + np.swapaxes(mats[finite], -1, -2)) / 2
        eig[finite] = np.linalg.eigvalsh(sym)[:, 0]
    size = np.maximum(np.abs(np.where(np.isfinite(mats), mats, 0.0)).max(axis=(-2, -1), initial=0.0), 1.0)
    bad = np.flatnonzero(~(eig > PD_RTOL * size))
    if bad.size == 0:
        return None
    i = int(bad[0])
    where = ", ".join(f"{nm} = {v:.6g}" for nm, v in zip(names, q0s[min(i, q0s.shape[0] - 1)]))
    what = "not finite" if not np.isfinite(eig[i]) else f"smallest eigenvalue {eig[i]:.3g}"
    more = f" (and {bad.size - 1} more start(s))" if bad.size > 1 else ""
    return (f"x0: M(q) is not positive definite at the start {where} ({what}){more}; start where the "
            "inertia matrix is positive definite")


def require_definite_start(mats, q0s, names: Sequence[str]) -> None:
    """Raise :class:`SimulationInputError` with :func:`start_problem`'s reason, if it has one."""
    why = start_problem(mats, q0s, names)
    if why:
        from idapbc.errors import SimulationInputError

        raise SimulationInputError(why)

"""Sampled positive-definiteness checks: one helper for the numerical code.

A symbolic matrix is checked at sampled coordinates: the first point is the origin (the
equilibrium of every system in the zoo), the others uniform in ``[low, high)^n`` from a seeded
generator, so a check is reproducible.
"""

from __future__ import annotations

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

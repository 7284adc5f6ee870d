"""Small pure metric functions of sampled trajectories.

All functions take NumPy arrays with time along axis ``-2`` for states (``(..., T, n)``)
and axis ``-1`` for scalars (``(..., T)``), so they apply to one trajectory or to a batch.
NaN samples (after a solver failure) propagate as NaN, never as a silent number.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def wrap_angle(x):
    """Map angles to [-pi, pi)."""
    return (np.asarray(x) + np.pi) % (2 * np.pi) - np.pi


def coordinate_error(q, q_e: Sequence[float], angles: Sequence[bool]):
    """``q - q_e`` with angle coordinates wrapped to [-pi, pi) (shape of q)."""
    e = np.asarray(q, dtype=float) - np.asarray(q_e, dtype=float)
    mask = np.asarray(angles, dtype=bool)
    return np.where(mask, wrap_angle(e), e)


def error_norm(q, q_e, angles):
    """Euclidean norm of :func:`coordinate_error` at every time (shape ``(..., T)``)."""
    return np.linalg.norm(coordinate_error(q, q_e, angles), axis=-1)


def final_error(q, q_e, angles):
    """Norm of the coordinate error at the last sample."""
    return error_norm(q, q_e, angles)[..., -1]


def settling_time(t, err, band):
    """First time after which ``err`` stays within ``band`` until the end; NaN if it never does.

    ``t``: (T,), ``err``: (..., T), ``band``: scalar or broadcastable to ``err[..., 0]``.
    """
    t = np.asarray(t, dtype=float)
    err = np.asarray(err, dtype=float)
    band = np.broadcast_to(np.asarray(band, dtype=float), err.shape[:-1])[..., None]
    outside = ~(err <= band)
    # index of the last sample outside the band
    rev = outside[..., ::-1]
    any_out = outside.any(axis=-1)
    last_out = outside.shape[-1] - 1 - np.argmax(rev, axis=-1)
    idx = np.where(any_out, last_out + 1, 0)
    ok = idx < t.size
    return np.where(ok, t[np.minimum(idx, t.size - 1)], np.nan)


def overshoot(q, q_e, angles):
    """Largest excursion past the target, per coordinate, opposite to the initial offset.

    Returns an array (..., n) in the coordinates' units (0 when the target is approached
    from one side only).  A coordinate that starts on target reports its largest excursion.
    """
    e = coordinate_error(q, q_e, angles)
    e0 = e[..., :1, :]
    sign = np.sign(e0)
    beyond = np.where(sign == 0, np.abs(e), -sign * e)
    return np.maximum(np.nanmax(beyond, axis=-2), 0.0)


def control_energy(t, u):
    """``int |u|^2 dt`` by the trapezoidal rule (u: (..., T, m))."""
    t = np.asarray(t, dtype=float)
    sq = np.sum(np.asarray(u, dtype=float) ** 2, axis=-1)
    return np.trapezoid(sq, t, axis=-1) if hasattr(np, "trapezoid") else np.trapz(sq, t, axis=-1)


def max_abs_input(u):
    return np.max(np.abs(np.asarray(u, dtype=float)), axis=(-2, -1))


def max_increase(H):
    """Largest increase between consecutive samples of a storage function (<= 0 if monotone)."""
    H = np.asarray(H, dtype=float)
    return np.max(np.diff(H, axis=-1), axis=-1)


def nonincreasing(H, tol: float = 1e-7):
    """Whether H never increases by more than ``tol * max(1, |H(0)|)`` between samples."""
    H = np.asarray(H, dtype=float)
    scale = np.maximum(1.0, np.abs(H[..., 0]))
    return max_increase(H) <= tol * scale


def converged(q_end, p_end, q_e, angles, tol: float = 1e-2):
    """Final coordinate error and momentum both below ``tol`` (angles modulo 2 pi)."""
    e = np.linalg.norm(coordinate_error(q_end, q_e, angles), axis=-1)
    return (e <= tol) & (np.linalg.norm(np.asarray(p_end, dtype=float), axis=-1) <= tol)


def estimate_error(xi_end, theta_true):
    """``|theta_hat(T) - theta|`` (norm over estimated parameters)."""
    return np.linalg.norm(np.asarray(xi_end, dtype=float) - np.asarray(theta_true, dtype=float), axis=-1)

"""Deterministic, seeded, band-limited measurement noise as a function of a clock state.

``simulate`` integrates an ODE whose laws depend on the state only, so the noise is written as
a function of a clock state ``tau`` (``tau' = 1``): for every measured channel j (q then p)

    n_j(tau) = sum_{k=1..K} A_j sqrt(2 / K) sin(omega_jk tau + phi_jk)

with ``omega_jk`` uniform in ``band`` (rad/s) and ``phi_jk`` uniform in [0, 2 pi), both drawn from
``numpy.random.default_rng(seed)``.  Its mean-square value over long windows is ``A_j^2`` (RMS A_j),
its spectrum lies in ``band``.  The noise enters only the estimator's inputs (q, p it filters);
the control law uses the noise-free state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sympy as sp

from idapbc.core.symbolic import Matrix
from idapbc.errors import GainError


@dataclass(frozen=True)
class NoiseModel:
    """RMS ``sigma_q`` (rad) on every q, ``sigma_p`` (momentum units) on every p."""

    sigma_q: float = 0.0
    sigma_p: float = 0.0
    seed: int = 0
    modes: int = 8
    band: tuple = (5.0, 50.0)

    def __post_init__(self):
        for name in ("sigma_q", "sigma_p"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise GainError(f"{name} must be a finite number >= 0, got {v!r}")
        if not (isinstance(self.modes, int) and self.modes >= 1):
            raise GainError(f"modes must be a positive integer, got {self.modes!r}")
        lo, hi = self.band
        if not (0 < lo < hi < np.inf):
            raise GainError(f"band must be (low, high) rad/s with 0 < low < high, got {self.band!r}")

    def _draw(self, n: int):
        rng = np.random.default_rng(self.seed)
        omega = rng.uniform(self.band[0], self.band[1], size=(2 * n, self.modes))
        phase = rng.uniform(0.0, 2 * np.pi, size=(2 * n, self.modes))
        amp = np.array([self.sigma_q] * n + [self.sigma_p] * n) * np.sqrt(2.0 / self.modes)
        return omega, phase, amp

    def signals(self, tau: sp.Symbol, n: int) -> tuple[Matrix, Matrix]:
        omega, phase, amp = self._draw(n)
        rows = [sum(sp.Float(amp[j]) * sp.sin(sp.Float(omega[j, k]) * tau + sp.Float(phase[j, k]))
                    for k in range(self.modes)) for j in range(2 * n)]
        return Matrix(rows[:n]), Matrix(rows[n:])

    def values(self, t, n: int) -> tuple[np.ndarray, np.ndarray]:
        omega, phase, amp = self._draw(n)
        t = np.asarray(t, float)
        vals = (amp[:, None, None] * np.sin(omega[..., None] * t.reshape(1, 1, -1) + phase[..., None])).sum(axis=1)
        vals = vals.reshape(2 * n, *t.shape)
        return vals[:n], vals[n:]


def regressor_noise_floor(regression, noise: NoiseModel, q_e, subs: dict, factor: float = 100.0) -> float:
    """``factor * sum_ij (dPhi_ij/dx)^2 sigma_x^2`` at ``(q_e, p = 0)``: the mean-square regressor
    that the noise alone produces there (to first order), times ``factor``.  Used as the
    normalisation floor ``eps``: regressors below ~10 times the noise RMS count as no excitation."""
    s = regression.system
    x = list(s.q) + list(s.p)
    sig = np.array([noise.sigma_q] * s.n + [noise.sigma_p] * s.n)
    at = dict(zip(s.q, q_e)) | {p: 0.0 for p in s.p}
    J = np.array(regression.Phi.jacobian(x).subs(subs).subs(at), dtype=float).reshape(-1, len(x))
    return float(factor * ((J * sig) ** 2).sum())

"""Admissible gains of the adaptive controllers (Psi1 of Props. 1 and 3, Psi2 of Prop. 3).

Psi1 enters the closed loops (23) and (45) through the (1,1) block ``-M^-1 Psi1`` and the
matching conditions (31), (53).  Two requirements:

* matching: ``G_perp d/dt(Psi1 grad Vd) = 0`` along every trajectory, which holds when
  ``G_perp Psi1 = 0`` with G constant, i.e. ``Psi1 = G Xi`` (Remark 4);
* dissipation: the symmetric part of ``M^-1 Psi1`` must be positive semidefinite.

For m < n the paper's "Psi1 > 0" contradicts ``Psi1 = G Xi`` (rank m).  With m = 1,
``M^-1 G xi^T`` has a PSD symmetric part only if ``xi`` is a non-negative multiple of
``M^-1 G``; hence the admissible family used here, ``Psi1 = G K1 G^T M^-1(q)`` with
``K1 = K1^T >= 0`` (``M^-1 Psi1 = M^-1 G K1 G^T M^-1`` is symmetric PSD).  It depends on q
whenever M does (the Acrobot), so ``d/dt(Psi1 grad Vd)`` is taken as the full Jacobian of
``Psi1(q) grad Vd(q)`` times qdot.  ``K1 = 0`` (Psi1 = 0) is admissible.
See docs/adaptive-friction.md.
"""

from __future__ import annotations

import numpy as np
import sympy as sp

from idapbc.control.controllers.base import check_symmetric_pd
from idapbc.core.symbolic import Matrix, as_matrix
from idapbc.core.zerotest import simplify_residual
from idapbc.errors import GainError
from idapbc.model.systems.definiteness import GRID_POINTS, check_definite
from idapbc.model.systems.mechanical import MechanicalSystem


def psi1_matrix(system: MechanicalSystem, *, gain=None, psi1=None, subs: dict | None = None,
                samples: int = 64, seed: int = 0) -> Matrix:
    """Psi1 from the gain K1 (``G K1 G^T M^-1``) or an explicit matrix, validated.

    ``gain`` defaults to 0 (Psi1 = 0).  Raises :class:`GainError` if both are given, if
    ``G_perp Psi1 != 0`` or if ``sym(M^-1 Psi1)`` is not PSD at sampled q.
    """
    if psi1 is not None and gain is not None:
        raise GainError("give either psi1_gain (K1) or an explicit psi1 matrix, not both")
    if psi1 is None:
        K1 = check_symmetric_pd("psi1_gain (K1)", 0.0 if gain is None else gain, system.m, semidefinite=True)
        return Matrix(system.G * Matrix(K1.tolist()) * system.G.T * system.Minv)
    P = as_matrix(psi1, "psi1", (system.n, system.n))
    bad = P.free_symbols - set(system.q) - set(system.parameter_symbols)
    if bad:
        raise GainError(f"psi1 may depend on q and model parameters only; it uses {sorted(map(str, bad))}")
    for entry in system.G_perp * P:
        if not simplify_residual(entry, system.q).zero:
            raise GainError(
                "psi1 must satisfy G_perp Psi1 = 0 (Psi1 = G Xi, Remark 4), otherwise the matching condition "
                f"(31)/(53) fails; G_perp Psi1 has the entry {sp.simplify(entry)}")
    # Over the whole coordinate range (dense search + local minimisation), not only at samples.
    lo, hi = system.coordinate_box()
    res = check_definite((system.Minv * P).subs(subs or system.nominal_subs()), system.q, lo, hi,
                         semidefinite=True, tol=1e-12, seed=seed, grid=max(samples, GRID_POINTS))
    if not res.ok:
        where = {k: round(v, 3) for k, v in res.point.items()}
        raise GainError(
            "the symmetric part of M^-1 Psi1 must be positive semidefinite (the (1,1) block of (23)/(45) "
            f"dissipates); at q = {where} its smallest eigenvalue is {res.min_eig:.4g}. "
            "Use psi1_gain=K1 >= 0, i.e. Psi1 = G K1 G^T M^-1")
    return P


def psi2_matrix(system: MechanicalSystem, k: int, gain) -> Matrix:
    """Psi2 = G Xi2 of Prop. 3 (Remark 6), Xi2 an m x k matrix (a scalar when m = k = 1)."""
    try:
        Xi = np.atleast_2d(np.asarray(0.0 if gain is None else gain, dtype=float))
    except (TypeError, ValueError):
        raise GainError(f"psi2_gain must be a number or an {system.m}x{k} matrix, got {gain!r}") from None
    if Xi.shape == (1, 1) and (system.m, k) != (1, 1):
        Xi = Xi[0, 0] * np.ones((system.m, k))
    if Xi.shape != (system.m, k):
        raise GainError(f"psi2_gain must be {system.m}x{k}, got shape {Xi.shape}")
    if not np.all(np.isfinite(Xi)):
        raise GainError(f"psi2_gain must be finite, got {Xi.tolist()}")
    return Matrix(system.G * Matrix(Xi.tolist()))


def damping_matched_psi1_gain(design, q=None) -> float:
    """A scale for K1 in ``Psi1 = G K1 G^T M^-1`` (single input): the K1 for which the z1
    damping ``M^-1 Psi1 = K1 M^-1 G G^T M^-1`` has the same size, along G, as the injected
    damping seen from p, ``Md^-1 Rd Md^-1 = kv Md^-1 G G^T Md^-1``, at q_e:

        K1 = kv (G^T Md^-1 G)^2 / (G^T M^-1 G)^2.

    A documented heuristic (the paper gives no Psi1), not a tuned value.
    """
    s = design.system
    if s.m != 1:
        raise GainError("damping_matched_psi1_gain is defined for one input")
    sub = design.subs()
    at = dict(zip(s.q, design.q_e if q is None else q))
    G = np.array(s.G.subs(at).subs(sub), dtype=float)
    Minv = np.array(s.Minv.subs(at).subs(sub), dtype=float)
    Mdi = np.array(design.Md_inv.subs(at).subs(sub), dtype=float)
    kv = float(design.Kv[0, 0].subs(sub))
    return float(kv * (G.T @ Mdi @ G)[0, 0] ** 2 / (G.T @ Minv @ G)[0, 0] ** 2)

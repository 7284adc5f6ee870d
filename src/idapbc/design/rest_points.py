"""The kind of a critical point of Vd from its Hessian eigenvalues (NumPy only).

Kept apart from :mod:`idapbc.design.critical_points`, which imports SymPy, so that the C engine's
warm path and the outcome's rest-point check classify with the same function without it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

#: Relative threshold on Hessian eigenvalues for "degenerate".
EIG_TOL = 1e-8


def classify_hessian(eig: ArrayLike, eig_tol: float = EIG_TOL) -> str:
    """``minimum`` (all eigenvalues > eig_tol, relative to the largest |eigenvalue|), ``maximum``
    (all < -eig_tol), ``saddle`` (both signs) or ``degenerate`` (some |eigenvalue| <= eig_tol)."""
    eig = np.asarray(eig, dtype=float)
    scale = max(1.0, float(np.abs(eig).max(initial=0.0)))
    if np.any(np.abs(eig) <= eig_tol * scale):
        return "degenerate"
    if np.all(eig > 0):
        return "minimum"
    if np.all(eig < 0):
        return "maximum"
    return "saddle"

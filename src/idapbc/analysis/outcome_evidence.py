"""The evidence a verdict rests on besides the trajectory: the equilibrium's linearisation and Vd at rest points.

:func:`slowest_mode` and :func:`unstable_mode` summarise the eigenvalues of a closed loop
linearised at its equilibrium (structural zeros below :data:`ZERO_EIG_RTOL` left out);
:func:`equilibrium_eigs` computes them for a classical controller (cached per controller and
plant) and ``_plan_eigs`` reads the ones a warm path keeps beside its plan.  ``_critical_info``
locates and classifies a rest point on Vd with Vd, its gradient and Hessian lambdified once per
design (``_vd_fns``).  The verdicts themselves are :mod:`idapbc.analysis.outcome`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from idapbc.core._memo import Memo

#: Eigenvalues with |lambda| below this (relative to the largest) are structural zeros
#: (a continuum of equilibria, e.g. any estimate at rest) and carry no time constant.
ZERO_EIG_RTOL = 1e-9


def slowest_mode(eigs: Sequence[complex] | None, zero_rtol: float = ZERO_EIG_RTOL) -> dict | None:
    """Slowest decaying mode of a linearisation: eigenvalue with the smallest |Re| among the
    non-structural ones (|lambda| > zero_rtol * max |lambda|); None without eigenvalues."""
    if eigs is None:
        return None
    ev = np.asarray(eigs, dtype=complex).ravel()
    if ev.size == 0:
        return None
    scale = max(float(np.abs(ev).max()), 1e-300)
    keep = ev[np.abs(ev) > zero_rtol * scale]
    if keep.size == 0:
        return None
    k = int(np.argmin(np.abs(keep.real)))
    lam = keep[k]
    tau = math.inf if lam.real == 0 else 1.0 / abs(lam.real)
    return {"eigenvalue": [float(lam.real), float(lam.imag)], "time_constant": tau,
            "stable": bool(np.all(keep.real < 0)), "max_real_part": float(keep.real.max()),
            "structural_zeros": int(ev.size - keep.size)}


def unstable_mode(mode: Mapping | None, zero_rtol: float = ZERO_EIG_RTOL) -> bool:
    """Whether :func:`slowest_mode`'s summary shows a positive spectral abscissa (an unstable
    equilibrium); False without a linearisation.  A real part below ``zero_rtol`` times the
    slowest non-structural |lambda| is a marginal pair, not a growing one."""
    if mode is None:
        return False
    lam = mode["eigenvalue"]
    return bool(mode["max_real_part"] > zero_rtol * max(abs(complex(lam[0], lam[1])), 1e-300))


_lin_cache = Memo()


def equilibrium_eigs(controller, plant):
    """Eigenvalues of a classical controller's closed loop linearised at (q_e, 0) on ``plant``
    (:func:`idapbc.analysis.robustness.linearise`), None where there is no equilibrium or the controller
    has states (the adaptive loops' equilibrium depends on the estimate a run ends with).
    Cached per controller and plant: every converged run asks for it."""
    if getattr(controller, "n_states", 1) != 0:
        return None

    def build():
        from idapbc.analysis.robustness import linearise

        try:
            return plant, np.asarray(linearise(controller, plant)["eigenvalues"])
        except Exception:  # noqa: BLE001 - as outcome_for: the equilibrium may not exist for this plant
            return plant, None

    hit = _lin_cache.get(controller, ("classical", id(plant)), build)
    return hit[1] if hit[0] is plant else build()[1]


def _plan_eigs(design):
    """The linearisation a warm path keeps beside its plan, for a classical controller: the C
    engine's ``Plan.eigs`` (computed when the plan is built), the JAX exported plan's cached
    ``LIN_KIND`` entry (the one its not_settled verdicts read; built once per plan).  None for
    any other design (the traced path passes ``jacobian_eigs`` itself: :func:`outcome_for`)."""
    plan = getattr(design, "_plan", None) if "_plan" in getattr(design, "__dict__", {}) else None
    if plan is None:
        return None
    try:
        return plan.classical_eigs()  # each plan kind keeps its own (no engine imported here)
    except Exception:  # noqa: BLE001 - no linearisation: the verdict rests on the trajectory
        return None


_vd_cache = Memo()


def _vd_fns(design, vd_values: Mapping[str, float] | None):
    """``vd_functions`` of the design, built once per design and values (a sweep classifies
    many rest points; lambdifying Vd, its gradient and Hessian each time would dominate)."""
    return _vd_cache.get(design, tuple(sorted((vd_values or {}).items())), lambda: _build_vd_fns(design, vd_values))


def _build_vd_fns(design, vd_values):
    # a design may bring its own compiled functions (the C engine's, idapbc.sim.engine_c)
    custom = getattr(type(design), "critical_functions", None)
    if custom is not None:
        fns = custom(design, vd_values)
    else:
        from idapbc.design.critical_points import vd_functions

        fns = vd_functions(design, vd_values)[:3]
    vqe = fns[0](np.asarray(design.q_e, float))
    return (*fns, vqe)


def _critical_info(design, q, vd_values: Mapping[str, float] | None) -> dict:
    """As :func:`idapbc.design.critical_points.critical_point_at`, with cached functions."""
    from idapbc.design.rest_points import classify_hessian as kind_of

    f, g, h, vqe = _vd_fns(design, vd_values)
    q = np.asarray(q, dtype=float)
    grad, H = g(q), h(q)
    eig = np.linalg.eigvalsh((H + H.T) / 2)
    try:
        step = float(np.linalg.norm(np.linalg.solve(H, grad)))
    except np.linalg.LinAlgError:
        step = math.inf
    vd = f(q)
    return {"Vd": vd, "Vd_minus_Vd_qe": vd - vqe, "grad_Vd_norm": float(np.linalg.norm(grad)),
            "newton_step": step, "hessian_eigenvalues": eig.tolist(), "critical_kind": kind_of(eig)}

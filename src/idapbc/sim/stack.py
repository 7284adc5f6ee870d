"""Concurrent learning's recorded-data stack, driven between :func:`idapbc.sim.runner` segments.

The stack holds at most ``stack_size`` recorded pairs ``(phi_j, y_j)`` of the *normalised*
regression (``phi = Phi_f^T / m``, ``y / m``).  Every ``record_every`` seconds the current pair is
offered; the **point-keeping rule** (Chowdhary & Johnson's singular-value-maximising rule):

* while the stack is not full, the point is kept if it raises ``lambda_min(S)``, or (before S is
  full rank) if it raises ``trace(S)`` by more than 1e-9, where ``S = sum_j phi_j phi_j^T``;
* when full, the point replaces the stored point whose replacement gives the largest
  ``lambda_min(S)``, and only if that exceeds the current ``lambda_min(S)``.

The sums ``S`` and ``S_y = sum_j phi_j y_j`` are states of the controller with zero rate; the
driver writes them at the recording instants and restarts the integration (a sampled-data
memory, which a single ODE solve cannot represent).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from idapbc.core.lambdify import numpy_function
from idapbc.core.symbolic import Matrix
from idapbc.errors import SimulationInputError
from idapbc.sim.runner import Solution, simulate

#: The most recording periods :func:`simulate_with_stack` integrates (one solve each).
MAX_SEGMENTS = 20_000


def _lam_min(S):
    return float(np.linalg.eigvalsh(S).min()) if S.size else 0.0


def keep_point(stack: list, phi: np.ndarray, y: np.ndarray, size: int) -> tuple[list, bool]:
    """Apply the point-keeping rule (module docstring); returns the new stack and whether it changed."""
    def S_of(points):
        return sum((p @ p.T for p, _ in points), np.zeros((phi.shape[0], phi.shape[0])))

    cur = S_of(stack)
    cur_min = _lam_min(cur)
    if len(stack) < size:
        new = cur + phi @ phi.T
        if _lam_min(new) > cur_min * (1 + 1e-9) + 1e-15 or (cur_min <= 1e-15 and np.trace(new) > np.trace(cur) + 1e-9):
            return stack + [(phi, y)], True
        return stack, False
    best, best_val = None, cur_min
    for j in range(len(stack)):
        trial = stack[:j] + stack[j + 1:] + [(phi, y)]
        val = _lam_min(S_of(trial))
        if val > best_val * (1 + 1e-9):
            best, best_val = trial, val
    return (best, True) if best is not None else (stack, False)


def simulate_with_stack(plant, controller, x0, t1: float, *, xi0=None, samples_per_segment: int = 3, **kw) -> tuple[Solution, dict]:
    """Simulate a concurrent-learning controller (``controller.estimator == 'concurrent'``) with its
    stack updated every ``record_every`` seconds.  Returns the joined :class:`Solution` (one sample
    per recording instant and segment end) and the stack history (times, lambda_min(S), size)."""
    est = getattr(controller, "estimator_object", None)
    if est is None or est.name != "concurrent":
        raise SimulationInputError("simulate_with_stack needs an EstimatedController with estimator='concurrent'")
    s = controller.system
    n, nt = s.n, est.n_theta
    xs = [list(s.q), list(s.p), list(controller.state_symbols)]
    phi_fn = numpy_function(xs, Matrix(est.Phi_f.T))
    y_fn = numpy_function(xs, est.y)
    names = [v.name for v in controller.state_symbols]
    iS = [names.index(v.name) for v in est.S]
    iSy = [names.index(v.name) for v in est.S_y]
    dt = est.record_every
    segments = (t1 - 0.0) / dt
    if segments > MAX_SEGMENTS:  # one integration per recording period: more is hours of work
        from idapbc.errors import GainError

        raise GainError(f"record_every = {dt:g} s gives {segments:.3g} recording periods over [0, {t1:g}]; at most "
                        f"{MAX_SEGMENTS} are run: give a larger record_every (e.g. {t1 / 1000:g})")
    t, x, xi = 0.0, np.asarray(x0, float), np.asarray(controller.default_xi0() if xi0 is None else xi0, float)
    stack: list = []
    parts: list = []
    hist: dict[str, list] = {"t": [], "lambda_min": [], "size": []}
    while t < t1 - 1e-12:
        t_next = min(t + dt, t1)
        sol = simulate(plant, controller, list(x), t_next, xi0=list(xi), t0=t, samples=samples_per_segment, **kw)
        parts.append(sol)
        if not sol.success:
            break
        x = np.concatenate([sol.q[-1], sol.p[-1]])
        xi = sol.xi[-1].copy()
        q, p = sol.q[-1][None], sol.p[-1][None]
        phi = np.asarray(phi_fn(q, p, xi[None])).reshape(nt, n)
        y = np.asarray(y_fn(q, p, xi[None])).reshape(n, 1)
        stack, changed = keep_point(stack, phi, y, est.stack_size)
        if changed:
            S = sum((a @ a.T for a, _ in stack), np.zeros((nt, nt)))
            Sy = sum((a @ b for a, b in stack), np.zeros((nt, 1)))
            xi[iS] = S.ravel()
            xi[iSy] = Sy.ravel()
        hist["t"].append(t_next)
        hist["lambda_min"].append(_lam_min(xi[iS].reshape(nt, nt)))
        hist["size"].append(len(stack))
        t = t_next
    return _join(parts), hist


def _join(parts: list[Solution]) -> Solution:
    from dataclasses import fields, replace

    keep = [np.ones(p.t.size, bool) for p in parts]
    for k in range(1, len(parts)):
        keep[k][0] = False  # the first sample repeats the previous segment's last (before the stack write)
    last = parts[-1]
    # every per-sample array field (t, y = (q, p, xi), u, H, the storage...), whatever its name
    timed = [f.name for f in fields(last) if isinstance(getattr(last, f.name), np.ndarray)
             and getattr(last, f.name).ndim >= 1 and getattr(last, f.name).shape[0] == last.t.size]
    cat: dict[str, Any] = {f: np.concatenate([getattr(p, f)[m] for p, m in zip(parts, keep)]) for f in timed}
    return replace(last, steps=int(sum(p.steps for p in parts)), **cat)

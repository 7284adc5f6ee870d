"""Certificate monitor: does the storage along a run behave as the controller claims?

Every controller claims a closed loop ``z' = (J - R) grad H_z`` (eqs. 3, 23, 38, 45) and
hence ``dH_z/dt = -grad H_z^T R grad H_z`` (eqs. 11, 27, 51).  Along a sampled trajectory
:func:`monitor` computes

* the measured ``dH/dt = grad_x H(x) . f(x)`` with the exact gradient of the compiled
  storage (``jax.grad``) and the actual closed-loop field of *this* plant (friction and true
  parameters included), and a finite-difference check from the sampled storage;
* the claimed dissipation ``-grad H^T R grad H`` (:attr:`ClosedLoopPCH.dissipation`, compiled
  with :func:`idapbc.core.lambdify.numpy_function`, true theta);
* the largest increase of the storage (rise above its running minimum) and the smallest
  eigenvalue of sym(R) along the run, per block (the z3 block of Prop. 3 is
  ``Gamma Psi4 Gamma``);
* a flag: "certificate violated from t = ..., storage rose by ...".

A classical IDA-PBC run on a plant with friction has
``dHd/dt = -p^T Md^-1 Rd Md^-1 p - p^T Md^-1 R_f M^-1 p``: the friction term is not a
square when Md != M, so no sign is certified; the monitor says so (``notes``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from idapbc.core._memo import Memo

#: A storage rise above its running minimum of more than this times max(|H|) is a violation.
RISE_RTOL = 1e-6


def _jax_parts(loop):
    import jax
    import jax.numpy as jnp

    def hdot(y, prm):
        g = jax.grad(lambda yy: loop.storage(yy, prm))(y)
        return jnp.dot(g, loop.rhs(0.0, y, prm))

    return (jax.jit(jax.vmap(lambda y, prm: loop.storage(y, prm), in_axes=(0, None))),
            jax.jit(jax.vmap(hdot, in_axes=(0, None))), jax.jit(loop.theta))


_cache = Memo()


def _claimed_functions(controller):
    return _cache.get(controller, "claimed", lambda: _build_claimed(controller))


def _build_claimed(controller):
    from idapbc.core.lambdify import numpy_function

    pch = controller.closed_loop()
    sub = controller.subs()
    groups = [pch.x, pch.theta]
    diss = numpy_function(groups, pch.dissipation.subs(sub))
    R = numpy_function(groups, pch.R.subs(sub))
    return pch, diss, R


def md_equals_m(design) -> bool:
    """Whether the design's Md equals the plant model's M (both constant): only then is the
    friction term -p^T Md^-1 R_f M^-1 p of dHd/dt a (negative) square."""
    s = design.system
    if not design.Md_constant or (s.M.free_symbols & set(s.q)):
        return False
    return bool(np.allclose(np.array(design.numeric(design.Md), float), np.array(design.numeric(s.M), float)))


def _notes(controller, plant) -> list[str]:
    notes = []
    fr = np.concatenate([np.atleast_1d(plant.friction), np.atleast_1d(plant.joint_friction)])
    if np.any(fr != 0):
        if controller.key == "ida-pbc":
            same = md_equals_m(controller.design)
            notes.append("classical IDA-PBC on a plant with friction: dHd/dt gains -p^T Md^-1 R_f M^-1 p, "
                         + ("a square since Md = M" if same else
                            "which has no sign when Md != M, so the certificate dHd/dt <= 0 does not hold"))
        if np.any(np.atleast_1d(plant.joint_friction) != 0):
            notes.append("joint friction on an unactuated coordinate is unmatched; no controller of the paper "
                         "accounts for it")
    if plant.coulomb and np.any(plant.coulomb_friction != 0):
        notes.append("the plant has Coulomb friction cf atan(s qdot): dHd/dt gains -p^T Md^-1 F_c(M^-1 p), which "
                     "has no sign unless Md = M, and on an unactuated coordinate it is unmatched; no controller of "
                     "the paper accounts for it")
    if plant.u_max is not None:
        notes.append(CLIP_NOTE + f" ({', '.join(f'{v:g}' for v in np.atleast_1d(plant.u_max))}): where the law asks "
                     "for more, the applied input is not the law's and dH/dt departs from the claimed dissipation")
    return notes


#: The start of the note that names the input clip (:func:`report` words its mismatch note by it).
CLIP_NOTE = "the plant clips the input at |u| <= u_max"


def monitor(controller, plant, t, x, *, series: bool = True) -> dict[str, Any]:
    """Certificate monitor along one sampled trajectory (see module docstring).

    ``t``: (T,) times; ``x``: (T, D) states (q, p, xi) of a run of ``controller`` on ``plant``.
    Returns a JSON-ready dict; ``certificate_holds`` is False and ``message`` starts with
    "certificate violated" when the storage rose (beyond RISE_RTOL) or the measured dH/dt
    exceeded the claim.  ``series=False`` leaves out the per-sample arrays.
    """
    from idapbc.control.compile import compile_loop
    from idapbc.model.systems.plant import Plant

    if not isinstance(plant, Plant):
        plant = Plant.of(plant)
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    loop = compile_loop(plant, controller)
    prm = np.asarray(plant.parameter_vector())
    fin = np.all(np.isfinite(x), axis=1)
    xs = np.where(fin[:, None], x, 0.0)
    S_fn, hdot_fn, th_fn = _jax_parts(loop)
    S = np.where(fin, np.asarray(S_fn(xs, prm)), np.nan)
    measured = np.where(fin, np.asarray(hdot_fn(xs, prm)), np.nan)
    theta = np.asarray(th_fn(prm), dtype=float)
    pch, diss_fn, R_fn = _claimed_functions(controller)
    th_rows = np.broadcast_to(theta, (x.shape[0], theta.size))
    claimed = np.where(fin, np.asarray(diss_fn(xs, th_rows), dtype=float), np.nan)
    Rm = np.asarray(R_fn(xs, th_rows), dtype=float)
    return report(controller.key, pch.equation, pch.blocks, _notes(controller, plant), t, fin, S, measured, claimed,
                  Rm, series=series)


def report(controller_key: str, equation: str, blocks_spec, notes: list, t, fin, S, measured, claimed, Rm, *,
           series: bool = True) -> dict[str, Any]:
    """The monitor's verdict from its sampled arrays (NumPy only; :func:`monitor` computes them
    with JAX, :mod:`idapbc.sim.engine_c` with the generated C): ``fin`` finite rows, ``S`` storage,
    ``measured`` dH/dt, ``claimed`` dissipation (NaN where not finite), ``Rm`` (T, dz, dz) R."""
    Rs = (Rm + np.swapaxes(Rm, -1, -2)) / 2
    eig_min = np.where(fin, np.linalg.eigvalsh(Rs).min(axis=-1), np.nan)
    blocks = {}
    for name, idx, conditional in blocks_spec:
        idx = list(idx)
        b = Rs[:, idx][:, :, idx]
        be = np.where(fin, np.linalg.eigvalsh(b).min(axis=-1), np.nan)
        k = int(np.nanargmin(be)) if np.any(np.isfinite(be)) else 0
        blocks[name] = {"min_eigenvalue": float(np.nanmin(be)), "at_t": float(t[k]), "conditional": bool(conditional),
                        "negative_fraction": float(np.mean(be[fin] < -1e-12 * max(1.0, np.nanmax(np.abs(b)))))}
    fd = np.gradient(S, t) if t.size > 2 else np.full_like(S, np.nan)
    with np.errstate(invalid="ignore"):
        run_min = np.fmin.accumulate(np.where(np.isfinite(S), S, np.inf))
        rise = S - run_min
    scale = float(np.nanmax(np.abs(S))) if np.any(np.isfinite(S)) else 1.0
    rise_tol = RISE_RTOL * max(scale, 1e-300)
    max_rise = float(np.nanmax(rise)) if np.any(np.isfinite(rise)) else float("nan")
    hscale = max(float(np.nanmax(np.abs(measured))) if np.any(np.isfinite(measured)) else 0.0, 1e-300)
    mismatch = float(np.nanmax(np.abs(measured - claimed)) / max(hscale, float(np.nanmax(np.abs(claimed)))))
    violated_rise = bool(max_rise > rise_tol)
    positive_claim = bool(np.nanmax(claimed) > 1e-9 * hscale)
    holds = not violated_rise and mismatch <= 1e-6 and not positive_claim
    t_from = None
    message = "certificate holds along the run: the storage never rose and dH/dt matches the claimed dissipation"
    if violated_rise:
        k = int(np.argmax(rise > rise_tol))
        j = k
        while j > 0 and measured[j - 1] > 0:
            j -= 1
        t_from = float(t[j])
        message = (f"certificate violated from t = {t_from:.4g}: storage rose by {max_rise:.4g} "
                   f"({100 * max_rise / max(np.nanmax(S) - np.nanmin(S), 1e-300):.3g}% of its range over the run)")
    elif not holds:
        why = ("the claimed dissipation is positive somewhere (a conditional block of R is indefinite)"
               if positive_claim else f"measured dH/dt differs from the claimed dissipation (relative {mismatch:.3g})")
        message = f"certificate not confirmed: {why}"
    notes = list(notes)
    if mismatch > 1e-6 and not positive_claim:
        clipped = any(str(n).startswith(CLIP_NOTE) for n in notes)
        notes.append(f"measured dH/dt differs from the claimed -grad H^T R grad H by up to {mismatch:.3g} "
                     "(relative): " + ("the input clip (see above), or a plant that differs from the model the "
                                       "claim assumes" if clipped else "the plant is not the model the claim assumes"))
    fdm = np.abs(fd - measured)[1:-1]
    out = {
        "controller": controller_key, "equation": equation, "certificate_holds": bool(holds),
        "message": message, "violated_from": t_from, "storage_max_rise": max_rise,
        "storage_max_step_increase": float(np.nanmax(np.diff(S))) if S.size > 1 else 0.0,
        "storage_initial": float(S[0]), "storage_final": float(S[fin][-1]) if fin.any() else None,
        "storage_range": float(np.nanmax(S) - np.nanmin(S)),
        "dHdt_measured_max": float(np.nanmax(measured)), "dHdt_claimed_max": float(np.nanmax(claimed)),
        "claim_mismatch": mismatch,
        # Only meaningful when the sampling resolves the dynamics (np.gradient of the samples).
        "finite_difference_discrepancy": float(np.nanmax(fdm) / hscale) if fdm.size else None,
        "R_sym_min_eigenvalue": float(np.nanmin(eig_min)), "R_blocks": blocks, "notes": notes,
        "series": {"t": t.tolist(), "storage": S.tolist(), "dHdt_measured": measured.tolist(),
                   "dHdt_claimed": claimed.tolist(), "R_sym_min_eigenvalue": eig_min.tolist()},
    }
    if not series:
        out.pop("series")
    return _clean(out)


def _clean(v):
    """NaN/inf -> None (JSON), recursively."""
    if isinstance(v, float):
        return v if np.isfinite(v) else None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    return v


def monitor_solution(solution, controller, plant=None, *, series: bool = True) -> dict[str, Any]:
    """:func:`monitor` for an :class:`idapbc.Solution` (plant rebuilt from its values if not given)."""
    from idapbc.model.systems.plant import Plant

    if plant is None:
        plant = Plant.of(controller.system, values=solution.plant_values)
    return monitor(controller, plant, solution.t, solution.x, series=series)

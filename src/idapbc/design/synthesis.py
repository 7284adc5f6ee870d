"""IDA-PBC synthesis with a constant Md for underactuation degree one, with feasibility diagnostics.

(Md(q_r) with J2(q, p), for M depending on the unactuated coordinate, is
:mod:`idapbc.design.acosta`; :func:`synthesise` dispatches to it for ``method="acosta2005"`` and,
for ``method="auto"``, when no constant-Md root is feasible.)

Method (the §6.1 route, generalised):

1. Kinetic-energy matching.  With constant Md and J2 = 0 it reads ``G_perp grad_q(p^T M^-1 p) = 0``:
   M may depend on actuated coordinates only.  Otherwise the method is infeasible (the Pendubot).
2. Direction conditions.  Md = [[md11, md12], [md12, md22]] (n = 2); md11 is solved so that
   ``G_perp Md M^-1`` has a constant direction w (:func:`solve_direction_conditions`); when the
   direction is constant already (constant M), every Md qualifies.
3. Potential-energy matching.  ``Vd = Vd_p + Phi(z)`` with z the linear form constant along w
   (:func:`solve_potential_matching`).
4. Feasibility, for each root: Md > 0 for some values of the free entries, and a strict minimum of
   Vd at q_e.  Phi(z) is constant along w, so it cannot change the curvature of Vd along w: a
   minimum needs ``kappa = w^T Hess(Vd_p)(q_e) w = w^T grad f(q_e) > 0`` (f the right-hand side of
   ``w^T grad Vd = f``), and then ``Phi = k (z - z_e)^2 / 2`` with k large enough gives one (or
   the paper's swing-up family ``k0 cos(z - z_e) + ku (z - z_e)^2 / 2`` with ``ku - k0`` large
   enough: :data:`POTENTIALS`).
   ``grad Vd(q_e) = 0`` is possible only if ``G_perp grad V(q_e) = 0`` (q_e assignable).

The free entries are searched over a small grid of values of both signs (:data:`GRID`), then
at random (log-uniform magnitudes).  Gains
(k_z or k0, ku, and kv) are a default, not a tuning: they make Vd have a minimum and inject damping
(kv maximises the linearised decay rate, :func:`tune_kv`); check the closed loop by simulation.
:func:`synthesise` has the defaults of ``idapbc design``.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import sympy as sp

from idapbc.core.symbolic import Matrix, gradient, hessian
from idapbc.core.zerotest import simplify_residual
from idapbc.design.ida_pbc import IDAPBCDesign
from idapbc.design.matching import solve_direction_conditions, solve_potential_matching
from idapbc.errors import DesignError
from idapbc.model.systems.mechanical import MechanicalSystem
from idapbc.model.systems.parameters import Parameter

#: Values tried for each free entry of Md after the direction condition.
GRID = (1.0, -1.0, 2.0, -2.0, 0.5, -0.5, 5.0, -5.0, 10.0, -10.0, 0.1, -0.1)

_SRC = "idapbc.design.synthesis (constant-Md synthesis)"


@dataclass(frozen=True)
class RootDiagnosis:
    """Feasibility of one root of the direction conditions.

    ``m1``: the root; ``kappa``: the curvature ``w^T Hess(Vd_p)(q_e) w`` (symbolic, in the free
    entries); ``feasible``: whether some grid point gives Md > 0 and kappa > 0; ``choice``: the
    values of the free entries used; ``reason``: why not, in words.
    """

    m1: sp.Expr
    direction: tuple
    kappa: sp.Expr
    feasible: bool
    choice: dict
    reason: str


def _ke_check(system: MechanicalSystem) -> None:
    p = Matrix(system.p)
    ke = system.G_perp * gradient((p.T * system.Minv * p)[0, 0], system.q)
    for entry in ke:
        if not simplify_residual(entry, system.q).zero:
            deps = sorted(str(q) for q in system.M.free_symbols & set(system.q))
            raise DesignError(
                f"constant-Md synthesis is infeasible for {system.name}: the kinetic-energy matching equation "
                f"G_perp grad_q(p^T M^-1 p) = 0 fails (M depends on {', '.join(deps)}, which the input does not "
                "actuate); this needs Md(q): method 'acosta2005' (Acosta et al. 2005, idapbc.design.acosta)")


def _diagnose_root(system, Md, m1_expr, free, q_e, sub) -> tuple[RootDiagnosis, object]:
    sol = solve_potential_matching(system, Md)
    at = dict(zip(system.q, q_e))
    w = sol.direction
    kappa = sp.simplify(((w.T * gradient(sol.rhs, system.q))[0]).subs(at))
    kfun = sp.lambdify(free, kappa.subs(sub), "numpy")
    mfun = sp.lambdify(free, Md.subs(sub), "numpy")
    seen = {"md": 0, "kappa": 0}
    best = None
    for combo in _candidates(len(free)):
        try:
            with np.errstate(all="ignore"):
                Mnum = np.array(mfun(*combo), dtype=float)
                if not np.all(np.isfinite(Mnum)) or np.linalg.eigvalsh(Mnum).min() <= 0:
                    continue
                seen["md"] += 1
                kv = float(kfun(*combo))
        except (ZeroDivisionError, OverflowError):
            continue
        if not np.isfinite(kv) or kv <= 0:
            continue
        seen["kappa"] += 1
        best = dict(zip(free, (float(c) for c in combo)))
        break
    direction = tuple(w)
    if best is not None:
        return RootDiagnosis(m1_expr, direction, kappa, True, best, "feasible"), sol
    if seen["md"] == 0:
        reason = (f"Md = {Md.tolist()} is not positive definite for any tried value of "
                  f"{', '.join(map(str, free)) or 'its entries'} (md11 = {m1_expr} = "
                  f"{_value(m1_expr, free, sub)})")
    else:
        reason = (f"wherever Md > 0 the particular part of Vd has curvature kappa = w^T Hess(Vd_p)(q_e) w = "
                  f"{kappa} <= 0 along the characteristic direction w = {list(direction)}; Phi(z) is constant "
                  "along w, so no Phi gives Vd a minimum at q_e")
    return RootDiagnosis(m1_expr, direction, kappa, False, {}, reason), sol


def _candidates(k: int, samples: int = 4000, seed: int = 0):
    """The grid first, then random values sign * 10^U(-3, 3) (feasible sets can be thin wedges,
    e.g. the disk-on-disk needs md12 < -7.9 md22)."""
    yield from itertools.product(GRID, repeat=k)
    rng = np.random.default_rng(seed)
    for _ in range(samples):
        yield tuple(rng.choice([-1.0, 1.0], k) * 10.0 ** rng.uniform(-3, 3, k))


def _value(expr, free, sub) -> str:
    e = sp.sympify(expr).subs(sub)
    if e.free_symbols:
        return str(sp.N(e, 4))
    return f"{float(e):.4g}"


def _acrobot_hint(system: MechanicalSystem) -> str:
    """The Acrobot family's feasibility condition in model terms (derived; tests/test_zoo.py).

    For md11 = md12 (1 - sqrt(c1/c2)), ``kappa = g (sqrt(c1 c2) - c3)(c4 sqrt c2 - c5 sqrt c1) /
    (sqrt(c2) md12)`` and Md > 0 needs ``md12 (sqrt c2 - sqrt c1) > 0``; since c1 c2 > c3^2 (M > 0)
    the family is feasible iff ``(sqrt c2 - sqrt c1)(c4 sqrt c2 - c5 sqrt c1) > 0``.  For the other
    root kappa is -g (positive terms) / (sqrt(c2) md12) with md12 > 0: never feasible.
    """
    names = set(system.parameter_names)
    if not ({"c1", "c2", "c3", "c4", "c5"} <= names and system.G == sp.Matrix([0, 1])):
        return ""
    v = system.values()
    r1, r2 = np.sqrt(v["c1"]), np.sqrt(v["c2"])
    a, b = r2 - r1, v["c4"] * r2 - v["c5"] * r1
    return (f"; for the Acrobot the constant-Md family needs (sqrt c2 - sqrt c1)(c4 sqrt c2 - c5 sqrt c1) > 0 "
            f"(with c4/c5 > sqrt(c1/c2), as for most arms, that is c1 < c2); here the factors are {a:.4g} and "
            f"{b:.4g}")


#: The families of Phi(z), the free part of Vd (``potential`` of :func:`synthesise`,
#: ``idapbc design --potential``), with their gains.
POTENTIALS = {
    "quadratic": "Phi(z) = k_lin (z - z_e) + k_z (z - z_e)^2 / 2 (gains k_z, kv)",
    "swing-up": "Phi(z) = k_lin (z - z_e) + k0 cos(z - z_e) + ku (z - z_e)^2 / 2, the family of the paper's "
                "Acrobot Vd (§6.1, eq. 57), z scaled so that its coefficient of the unactuated coordinate is 1 "
                "(gains k0, ku, kv)",
}
#: Gains of each family (besides kv, and k_lin, which grad Vd(q_e) = 0 fixes).
POTENTIAL_GAINS = {"quadratic": ("k_z",), "swing-up": ("k0", "ku")}
#: ``ku / (ku - k0)`` of the swing-up family's default gains: the paper's §6.2 ratio (k0 = -350, ku = 10).
SWING_UP_KU_SHARE = 10.0 / 360.0


def gain_rules(potential: str = "quadratic", given=()) -> dict[str, str]:
    """How each gain of a constant-Md design was chosen, in words (``rules`` of ``idapbc design
    --json``): ``given`` names the gains the caller set."""
    if potential not in POTENTIALS:
        raise DesignError(f"unknown potential family {potential!r}; the families are {', '.join(POTENTIALS)}")
    user = "user (--gain)"
    rules = {"k_lin": "fixed by grad Vd(q_e) = 0"}
    if potential == "quadratic":
        rules["k_z"] = user if "k_z" in given else "default: twice the smallest k_z with Hess Vd(q_e) > 0"
    else:
        rules["k0"] = user if "k0" in given else ("default: -(1 - 1/36) x twice the smallest Phi''(z_e) with "
                                                  "Hess Vd(q_e) > 0 (the paper's ratio k0 : ku = -350 : 10)")
        rules["ku"] = user if "ku" in given else ("default: 1/36 x twice the smallest Phi''(z_e) with Hess Vd(q_e) "
                                                  "> 0 (the paper's ratio k0 : ku = -350 : 10)")
    rules["kv"] = user if "kv" in given else \
        "default: maximises the decay rate of the linearised closed loop (log grid 0.01..1000)"
    return rules


def synthesise(system: MechanicalSystem, *, q_e: Sequence[float] | None = None, method: str = "auto",
               kv: float | None = None, k_z: float | None = None, gains: dict | None = None,
               potential: str = "quadratic", ode: str = "auto") -> IDAPBCDesign:
    """IDA-PBC for a system with n = 2, m = 1: the Python route to ``idapbc design``, with the
    command's defaults (the same call gives the same design as the command without options).

    Parameters
    ----------
    system: the :class:`MechanicalSystem` (n = 2 coordinates, m = 1 input).
    q_e: the target equilibrium (default the origin); it must be assignable
        (``G_perp grad V(q_e) = 0``).
    method: ``"auto"`` (default, as ``idapbc design``: constant Md when a root of the direction
        conditions is feasible, else acosta2005), ``"constant-md"`` (the module docstring; raises
        when no root is feasible) or ``"acosta2005"`` (Md(q_r) and J2(q, p),
        :func:`idapbc.design.acosta.acosta_design`).
    kv: the damping-injection gain Kv.  Default None: the value of :data:`KV_GRID` that maximises
        the decay rate of the closed loop linearised at (q_e, 0) (:func:`tune_kv`; acosta2005
        tunes it with its other gains).
    k_z: the stiffness of the quadratic Phi (default: twice the smallest value that gives Vd a
        strict minimum at q_e; a smaller value raises :class:`DesignError` naming the bound).
    gains: overrides by name, as ``idapbc design --gain NAME=VALUE``: ``k_z``, ``kv`` (quadratic),
        ``k0``, ``ku``, ``kv`` (swing-up), or acosta2005's ``kappa``, ``m0``, ``k_z``, ``kv``;
        ``kv`` and ``k_z`` above are shorthands for the same entries.
    potential: the family of Phi(z), the free part of Vd (:data:`POTENTIALS`): ``"quadratic"``
        (default) or ``"swing-up"``, the paper's ``k0 cos(z) + ku z^2 / 2``, whose default gains
        split twice the smallest admissible curvature ``Phi''(z_e) = ku - k0`` in the paper's ratio
        ``k0 : ku = -350 : 10``.  Constant Md only (acosta2005 builds its own quadratic Phi).
    ode: acosta2005 only: how the kinetic-energy ODE is solved (``"auto"``, ``"symbolic"``,
        ``"numeric"``; ``idapbc design --ode``).

    Returns the :class:`IDAPBCDesign` (a :class:`~idapbc.design.acosta.BoxedDesign` for
    acosta2005).  Call :func:`diagnose` for the per-root report of the constant-Md method.
    Raises :class:`DesignError` with the reasons when no design is feasible.
    """
    if method in ("acosta2005", "auto"):
        return synthesise_auto(system, q_e=q_e, method=method, kv=kv, k_z=k_z, gains=gains, potential=potential,
                               ode=ode)[0]
    design, _ = _synthesise(system, q_e=q_e, method=method, gains=_merged(gains, kv, k_z), potential=potential)
    return design


def _merged(gains, kv, k_z) -> dict:
    out = dict(gains or {})
    for name, v in (("kv", kv), ("k_z", k_z)):
        if v is not None:
            out.setdefault(name, v)
    return out


def synthesise_auto(system: MechanicalSystem, *, q_e: Sequence[float] | None = None, method: str = "auto",
                    kv: float | None = None, k_z: float | None = None, gains: dict | None = None,
                    potential: str = "quadratic", ode: str = "auto"):
    """``(design, method_used, constant_md_reason, acosta_report)`` for ``method`` "auto" or
    "acosta2005" (parameters as :func:`synthesise`); ``constant_md_reason`` is why constant Md was
    not used (None when it was, or when acosta2005 was asked for)."""
    from idapbc.design.acosta import acosta_design

    if potential not in POTENTIALS:
        raise DesignError(f"unknown potential family {potential!r}; the families are {', '.join(POTENTIALS)}")
    allg = _merged(gains, kv, k_z)
    reason = None
    if method == "auto":
        try:
            design, _ = _synthesise(system, q_e=q_e, method="constant-md", gains=allg, potential=potential)
            return design, "constant-md", None, None
        except DesignError as exc:
            reason = str(exc)
    acosta_gains = {k: v for k, v in allg.items() if k in ("kappa", "m0", "k_z", "kv")}
    try:
        if potential != "quadratic":
            raise DesignError(f"the {potential} family of Phi applies to the constant-Md method only; acosta2005 "
                              "builds its own quadratic Phi (give potential 'quadratic')")
        design, report = acosta_design(system, q_e=q_e, gains=acosta_gains, ode=ode)
    except DesignError as exc:
        if reason is None:
            raise
        raise DesignError(f"no IDA-PBC for {system.name}: constant Md: {reason}; Md(q) (acosta2005): {exc}") from None
    return design, "acosta2005", reason, report


def linearised_matrix(design: IDAPBCDesign, kv: float | None = None) -> np.ndarray:
    """The closed loop (eq. 3, J2 = 0) linearised at (q_e, 0):
    ``A = [[0, M^-1], [-Md M^-1 Hess Vd, -G Kv G^T Md^-1]]`` (the p-quadratic terms vanish there).

    ``kv`` (m = 1) replaces the design's Kv."""
    at = dict(zip(design.system.q, design.q_e))
    num = lambda e: np.array(design.numeric(Matrix(e).subs(at)), dtype=float)  # noqa: E731
    Minv, Md, H = num(design.system.Minv), num(design.Md), num(hessian(design.Vd, design.system.q))
    G = num(design.system.G)
    Kv = np.array([[kv]]) if kv is not None else num(design.Kv)
    n = design.system.n
    return np.block([[np.zeros((n, n)), Minv], [-Md @ Minv @ H, -G @ Kv @ G.T @ np.linalg.inv(Md)]])


#: Kv values searched by :func:`tune_kv` (log-spaced).
KV_GRID = tuple(float(v) for v in np.logspace(-2, 3, 51))


def tune_kv(design: IDAPBCDesign, grid: Sequence[float] = KV_GRID) -> tuple[float, np.ndarray]:
    """The default damping gain: the Kv of ``grid`` that maximises the decay rate
    ``min(-Re lambda)`` of :func:`linearised_matrix` (m = 1).  Returns (kv, eigenvalues).

    A pole-placement rule on the linearisation: it says nothing about the basin of attraction;
    check large initial errors by simulation."""
    if design.system.m != 1:
        raise DesignError("tune_kv handles one input (m = 1)")
    best = None
    for kv in grid:
        eig = np.linalg.eigvals(linearised_matrix(design, kv))
        rate = float(-eig.real.max())
        if best is None or rate > best[0] * (1 + 1e-9):
            best = (rate, kv, eig)
    assert best is not None  # the grid is not empty
    return best[1], best[2]


def diagnose(system: MechanicalSystem, *, q_e: Sequence[float] | None = None) -> list[RootDiagnosis]:
    """Feasibility of every root of the direction conditions (never raises for infeasibility)."""
    return _roots(system, _qe(system, q_e))[0]


def _qe(system, q_e):
    q_e = tuple(float(v) for v in (q_e if q_e is not None else (0.0,) * system.n))
    if len(q_e) != system.n:
        raise DesignError(f"q_e must have {system.n} entries, got {len(q_e)}")
    return q_e


def _roots(system, q_e):
    if system.n != 2 or system.m != 1:
        raise DesignError(f"constant-Md synthesis handles n = 2, m = 1; {system.name} has n = {system.n}, "
                          f"m = {system.m}")
    _ke_check(system)
    at = dict(zip(system.q, q_e))
    assign = (system.G_perp * system.grad_V)[0].subs(at).subs(system.nominal_subs())
    if abs(float(assign)) > 1e-9:
        raise DesignError(f"q_e = {q_e} cannot be an equilibrium of any IDA-PBC closed loop: G_perp grad V(q_e) = "
                          f"{float(assign):.4g} != 0 (the unactuated force does not vanish there)")
    m1, m2, m3 = sp.symbols("md11 md12 md22", real=True)  # names that cannot clash with model parameters
    Md_free = sp.Matrix([[m1, m2], [m2, m3]])
    sols = solve_direction_conditions(system, Md_free, [m1])
    sub = system.nominal_subs()
    out = []
    for s in sols:
        m1_expr = s.get(m1, m1)
        Md = Md_free.subs(m1, m1_expr)
        free = sorted(Md.free_symbols & {m1, m2, m3}, key=lambda x: x.name)
        diag, sol = _diagnose_root(system, Md, m1_expr, free, q_e, sub)
        out.append((diag, sol, Md, free))
    return [d for d, *_ in out], out


def _synthesise(system, *, q_e, method, gains=None, potential="quadratic"):
    if method != "constant-md":
        raise DesignError(f"method must be 'auto', 'constant-md' or 'acosta2005', got {method!r}")
    if potential not in POTENTIALS:
        raise DesignError(f"unknown potential family {potential!r}; the families are {', '.join(POTENTIALS)}")
    gains = dict(gains or {})
    known = POTENTIAL_GAINS[potential] + ("kv",)
    wrong = sorted(set(gains) - set(known))
    if wrong:
        raise DesignError(f"gain(s) {', '.join(wrong)} do not belong to the constant-Md design with the {potential} "
                          f"Phi, whose gains are {', '.join(known)}")
    for name, v in gains.items():
        if not np.isfinite(v):
            raise DesignError(f"gain {name} must be a finite number, got {v!r}")
    q_e = _qe(system, q_e)
    diags, full = _roots(system, q_e)
    feasible = [item for item in full if item[0].feasible]
    if not feasible:
        lines = "; ".join(f"root md11 = {d.m1}: {d.reason}" for d in diags)
        raise DesignError(f"no constant-Md IDA-PBC for {system.name} at q_e = {q_e}: {lines}{_acrobot_hint(system)}")
    diag, sol, Md, free = feasible[0]
    params = [Parameter(s.name, v, "1", f"free entry {s.name} of Md", _SRC) for s, v in diag.choice.items()]
    psub = {sp.Symbol(p.name, real=True): p.symbol for p in params}
    Md = Md.xreplace(psub)
    Vd_p = sol.particular.xreplace(psub)
    z = sol.homogeneous[0]
    num = system.nominal_subs() | {p.symbol: p.value for p in params}
    if potential == "swing-up":  # cos(z) is not scale-free: z's coefficient of the unactuated coordinate is 1
        gp = np.array(system.G_perp.subs(system.nominal_subs()), dtype=float).ravel()
        order = sorted(range(system.n), key=lambda i: -abs(gp[i]))
        coef = next((sp.diff(z, system.q[i]) for i in order if float(sp.diff(z, system.q[i]).subs(num)) != 0), 1)
        z = sp.expand(z / coef)
    at = dict(zip(system.q, q_e))
    a = np.array([float(sp.diff(z, q).subs(num)) for q in system.q])
    z_e = float(z.subs(at).subs(num))
    g_p = np.array(gradient(Vd_p, system.q).subs(at).subs(num), dtype=float).ravel()
    H_p = np.array(hessian(Vd_p, system.q).subs(at).subs(num), dtype=float)
    k1 = -float(a @ g_p) / float(a @ a)  # Phi'(z_e): grad Vd_p(q_e) is parallel to a (q_e assignable)
    adj = np.array([[H_p[1, 1], -H_p[0, 1]], [-H_p[1, 0], H_p[0, 0]]])
    k_min = max(0.0, -np.linalg.det(H_p) / float(a @ adj @ a))
    k = 2.0 * k_min if k_min > 0 else max(abs(np.trace(H_p)), 1e-6)
    bound = (f"(the Hessian of Vd is positive definite iff Phi''(z_e) > {k_min:.6g} and Phi''(z_e) > 0)")
    if potential == "quadratic":
        if "k_z" in gains:
            k_z = float(gains["k_z"])
            if not (k_z > k_min and k_z > 0):
                raise DesignError(f"k_z = {k_z:g} gives Vd no strict minimum at q_e: it must be > "
                                  f"{max(k_min, 0.0):.6g} (the Hessian of Vd is positive definite iff k_z > "
                                  f"{k_min:.6g} and k_z > 0)")
            k = k_z
        params += [Parameter("k_z", k, "J", "gain of Phi(z) = k_z (z - z_e)^2 / 2 (twice the minimum)", _SRC,
                             "positive")]
    else:
        k0 = float(gains.get("k0", -(1.0 - SWING_UP_KU_SHARE) * k))
        ku = float(gains.get("ku", SWING_UP_KU_SHARE * k))
        if not (ku - k0 > k_min and ku - k0 > 0):
            raise DesignError(f"k0 = {k0:g}, ku = {ku:g} give Vd no strict minimum at q_e: Phi''(z_e) = ku - k0 = "
                              f"{ku - k0:g} must be > {max(k_min, 0.0):.6g} {bound}")
        params += [Parameter("k0", k0, "J", "gain of the cos(z - z_e) term of Phi (swing-up family, eq. 57)", _SRC),
                   Parameter("ku", ku, "J", "gain of the (z - z_e)^2 / 2 term of Phi (swing-up family, eq. 57)",
                             _SRC)]
    kv = gains.get("kv")
    if kv is not None and not kv > 0:
        raise DesignError(f"kv = {kv:g}: the damping gain must be > 0")
    params += [Parameter("k_lin", k1, "J", "linear term of Phi, from grad Vd(q_e) = 0", _SRC),
               Parameter("kv", 1.0 if kv is None else float(kv), "1", "damping injection gain Kv", _SRC, "positive")]
    k1s, kvs = params[-2].symbol, params[-1].symbol
    dz = z - z_e
    if potential == "quadratic":
        Vd = Vd_p + k1s * dz + params[-3].symbol * dz ** 2 / 2
    else:
        k0s, kus = params[-4].symbol, params[-3].symbol
        Vd = Vd_p + k1s * dz + k0s * sp.cos(dz) + kus * dz ** 2 / 2
    consts = (("md11", Md[0, 0]), ("kappa", diag.kappa.xreplace(psub)))
    consts += (("k_z_min", sp.Float(k_min)),)
    design = IDAPBCDesign(system, Md, Vd, sp.Matrix([[kvs]]), None, q_e, tuple(params), consts,
                          name=f"constant-Md IDA-PBC for {system.name} (synthesised"
                               + (", swing-up Phi)" if potential == "swing-up" else ")"))
    if kv is None:
        import dataclasses

        tuned, _ = tune_kv(design)
        design = dataclasses.replace(design, parameters=tuple(
            dataclasses.replace(p, value=float(tuned)) if p.name == "kv" else p for p in design.parameters))
    return design, diags


def j2_from_kinetic_matching(system: MechanicalSystem, Md: sp.MatrixBase) -> tuple[Matrix, Matrix, sp.Expr]:
    """J2 = [[0, j], [-j, 0]], j = alpha^T Md^-1 p, solving the KE matching for n = 2, G_perp = [1, 0].

    In pt = Md^-1 p the kinetic-energy matching equation is ``pt^T Q pt + 2 (alpha^T pt) pt2 = 0`` with
    ``Q = Md d(M^-1)/dq1 Md + sum_i (Md M^-1)_1i dMd/dq_i``: alpha = (-Q12, -Q22 / 2), and the
    remaining condition Q11 = 0 (an ODE for Md, Acosta et al. 2005) is returned for the caller to
    check.  Returns (J2, alpha, Q11).
    """
    if system.n != 2 or system.G_perp != sp.Matrix([[1, 0]]):
        raise DesignError("j2_from_kinetic_matching handles n = 2 with G_perp = [1, 0] (input on q2)")
    Md = Matrix(Md)
    q1 = system.q[0]
    row = Md * system.Minv
    Q = Md * sp.diff(system.Minv, q1) * Md + sum((row[0, i] * sp.diff(Md, qi) for i, qi in enumerate(system.q)),
                                               sp.zeros(2, 2))
    alpha = Matrix([sp.cancel(-Q[0, 1]), sp.cancel(-Q[1, 1] / 2)])
    j = (alpha.T * Md.inv() * Matrix(system.p))[0]
    return Matrix([[0, j], [-j, 0]]), alpha, sp.cancel(Q[0, 0])

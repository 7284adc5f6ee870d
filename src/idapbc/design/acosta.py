"""IDA-PBC with Md(q_r) and J2(q, p) for n = 2, one input: the constructive route of Acosta,
Ortega, Astolfi & Mahindrakar (IEEE TAC 50(12), 2005), derived here for a generic model.

**Class.**  n = 2, m = 1, G a constant multiple of a unit vector e_a (so G_perp is a multiple of
e_r, r the unactuated coordinate), and M = M(q_r): it depends on the unactuated coordinate only.
Anything else raises :class:`DesignError` naming the assumption.

**Kinetic energy.**  Let ``N = [n_r, n_a](q_r)`` be row r of ``Md M^-1`` (so row r of Md is
``N M``), ``J2 = [[0, j], [-j, 0]]`` and ``j = alpha^T pt`` with ``pt = Md^-1 p``.  Since M and Md
depend on q_r only, the KE matching equation ``G_perp{grad(p^T M^-1 p) - Md M^-1 grad(p^T Md^-1 p)
+ 2 J2 Md^-1 p} = 0`` is the quadratic form ``pt^T Q pt + 2 s (alpha^T pt) pt_a = 0`` with
``Q = Md dM^-1/dq_r Md + n_r dMd/dq_r`` and ``s = e_r^T J2 e_a / j = +1 (r = 1) or -1 (r = 2)``:

* pt_r^2: ``Q_rr = 0``, which involves row r of Md only, i.e. N: one ODE in q_r,
  ``M_rr n_r n_r' + M_ra n_r n_a' - M_ra' n_r n_a - M_aa' n_a^2 = 0``;
* pt_r pt_a and pt_a^2: ``alpha_r = -s Q_ra``, ``alpha_a = -s Q_aa / 2`` (J2 from the construction).

**Free choice** (documented, not the publication's wording): the ratio ``u = n_a / n_r``, which is
the slope dq_a/dq_r of the characteristics of the PE matching PDE, is chosen as
``u = lambda M_rr / M_ra`` (``lambda`` = :data:`RATIOS`, default -3).  With n_a = u n_r the ODE
is linear and homogeneous in n_r (a quadrature, also when M_aa depends on q_r, where fixing n_a
instead would give an Abel equation), and its leading coefficient ``M_rr + u M_ra = (1 + lambda)
M_rr`` never vanishes.  For the cart-pole, lambda = -3 gives exactly the hand design's
``n2 = kappa cos^2 q1`` (idapbc.design.cart_pole).  The scale is fixed by ``n_a(q_e) = sigma kappa``
(kappa > 0, sigma = +-1 chosen so that Md_rr(q_e) > 0), and ``Md_aa = Md_ra^2 / Md_rr + m0``
(``det Md = Md_rr m0``), so Md > 0 exactly where Md_rr > 0.

**Potential energy.**  ``N grad Vd = dV/dq_r`` has characteristics ``dq_a/dq_r = u``; they are the
level sets of ``z = q_a - int u dq_r``.  A particular solution is integrated along them (in the
coordinates (q_r, z)), and ``Vd = Vd_p + k_lin (z - z_e) + k_z (z - z_e)^2 / 2`` (k_lin from
grad Vd(q_e) = 0).  Phi(z) is constant along the characteristic direction w = N^T, so a strict
minimum needs ``w^T Hess(Vd_p + k_lin z)(q_e) w > 0``; then every k_z above ``k_z_min`` gives one.

**Where the design holds.**  N is defined where M_ra != 0 and the quadrature is finite; the
declared coordinate box is :data:`MARGIN` times the distance from q_e to the first point where
n_r, Md_rr, z or Vd_p stops being finite, real and of its sign at q_e (for the cart-pole
|q1| < 0.75 pi/2).  :class:`BoxedDesign` samples and checks Md > 0 there.

**Gains** (``kappa``, ``m0``, ``k_z``, ``kv``): by default the point of :func:`gain_grid` that
maximises the decay rate ``min(-Re lambda)`` of the closed loop linearised at (q_e, 0) (J2 and the
p-quadratic terms do not enter there).  A rule on the linearisation, not a basin estimate.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import sympy as sp

from idapbc.core.symbolic import gradient, hessian
from idapbc.design.acosta_derive import (  # noqa: F401  (MARGIN, ODE_MODES, derive: this route's public names)
    _SRC,
    GAIN_NAMES,
    MARGIN,
    ODE_MODES,
    Attempt,
    Derivation,
    _gain_parameters,
    check_class,
    derive,
)
from idapbc.design.acosta_symbolic import _exact
from idapbc.design.boxed import BoxedDesign
from idapbc.errors import DesignError, NoClosedForm  # noqa: F401  (NoClosedForm re-exported)
from idapbc.model.systems.mechanical import MechanicalSystem

#: Values of lambda in u = lambda M_rr / M_ra tried in order (the first feasible is used).
RATIOS = (-3, -2, -5, sp.Rational(-3, 2), -10, 2, sp.Rational(1, 2))




@dataclass(frozen=True)
class AcostaReport:
    """What :func:`acosta_design` chose and why (the JSON summary of ``idapbc design``)."""

    unactuated: str
    ratio: str
    attempts: tuple
    ode: str
    ode_solution: str
    n: tuple
    z: str
    Vd_particular: str
    box: tuple
    k_z_min: float
    rules: dict
    gains: dict
    eigenvalues: tuple = field(default=())
    numeric: dict | None = None

    def as_dict(self) -> dict:
        return {"ke_ode_method": "numeric" if self.numeric else "symbolic (sympy.dsolve)", "numeric": self.numeric,
                "unactuated_coordinate": self.unactuated, "ratio_lambda": self.ratio,
                "free_choice": f"u = n_a/n_r = lambda M_rr/M_ra with lambda = {self.ratio}",
                "attempts": [a.__dict__ for a in self.attempts], "ke_ode": self.ode,
                "ke_ode_solution": self.ode_solution, "N": list(self.n), "z": self.z,
                "Vd_particular": self.Vd_particular, "box": [list(b) for b in self.box],
                "k_z_min": self.k_z_min, "rules": dict(self.rules), "gains": dict(self.gains),
                "linearised_eigenvalues": [list(e) for e in self.eigenvalues]}


def _qe(system, q_e):
    q_e = tuple(float(v) for v in (q_e if q_e is not None else (0.0,) * system.n))
    if len(q_e) != system.n:
        raise DesignError(f"q_e must have {system.n} entries, got {len(q_e)}")
    at = dict(zip(system.q, q_e))
    assign = float((system.G_perp * system.grad_V)[0].subs(at).subs(system.nominal_subs()))
    if abs(assign) > 1e-9:
        raise DesignError(f"q_e = {q_e} cannot be an equilibrium of any IDA-PBC closed loop: G_perp grad V(q_e) = "
                          f"{assign:.4g} != 0 (the unactuated force does not vanish there)")
    return q_e


class _Numeric:
    """Numeric views of a derivation at the nominal system parameters (functions of the gains)."""

    def __init__(self, system: MechanicalSystem, d: Derivation):
        self.system, self.d = system, d
        sub = system.nominal_subs()
        ks, m0s, kzs, _ = (p.symbol for p in d.params)
        q = system.q
        at = dict(zip(q, d.q_e))
        self.Minv = np.array(system.Minv.subs(sub).subs(at), dtype=float)
        self.G = np.array(system.G.subs(sub), dtype=float)
        self.Md_e = sp.lambdify((ks, m0s), d.Md.subs(sub).subs(at), "numpy")
        Hp = hessian(d.Vd_p + d.k_lin * d.z, q).subs(sub).subs(at)
        self.Hp = sp.lambdify((ks,), Hp, "numpy")
        self.a = np.array(gradient(d.z, q).subs(sub).subs(at), dtype=float).ravel()
        self.w = np.array([float(sp.N(e.subs(sub).subs(at).subs(ks, 1)))
                           for e in ((d.n_r, d.n_a) if d.r == 0 else (d.n_a, d.n_r))])
        scan = [d.n_r, d.Md[d.r, d.r], d.z, d.Vd_p, d.u]
        self.scan = sp.lambdify((q[d.r],), [e.subs(sub).subs({ks: 1, m0s: 1}).subs(q[d.a], d.q_e[d.a])
                                            for e in scan], "numpy")

    def curvature(self) -> float:
        H = np.array(self.Hp(1.0), dtype=float)
        return float(self.w @ H @ self.w)

    def k_z_min(self, kappa: float) -> float:
        H = np.array(self.Hp(kappa), dtype=float)
        adj = np.array([[H[1, 1], -H[0, 1]], [-H[1, 0], H[0, 0]]])
        return max(0.0, -float(np.linalg.det(H)) / float(self.a @ adj @ self.a))

    def box(self) -> tuple:
        """Box around q_e (module docstring): MARGIN times the distance to the first singularity
        (the numeric path fixed it before fitting)."""
        d, s = self.d, self.system
        if d.box:
            return d.box
        lo_sys, hi_sys = s.coordinate_box()
        r = d.r
        qe = d.q_e[r]
        out = []
        ref = None
        for direction, limit in ((-1, lo_sys[r]), (1, hi_sys[r])):
            span = abs(limit - qe) if (limit - qe) * direction > 0 else 0.0
            grid = qe + direction * np.linspace(0.0, span, 4001)[1:] if span > 0 else np.array([])
            with np.errstate(all="ignore"):
                vals = [np.broadcast_to(np.asarray(v, dtype=complex), grid.shape) for v in self.scan(grid)] \
                    if grid.size else []
                if ref is None:
                    ref = [complex(np.asarray(v)) for v in self.scan(np.array(qe))]
            dist = span
            if grid.size:
                bad = np.zeros(grid.shape, bool)
                for k, v in enumerate(vals):
                    bad |= ~np.isfinite(v) | (np.abs(v.imag) > 1e-9 * np.maximum(1.0, np.abs(v.real)))
                    if k < 2:  # n_r and Md_rr keep their sign at q_e
                        bad |= np.sign(v.real) != np.sign(ref[k].real)
                    if k == 4:  # u: a sign change means M_ra crossed zero
                        bad |= np.sign(v.real) != np.sign(ref[k].real)
                if bad.any():
                    dist = MARGIN * abs(grid[int(np.argmax(bad))] - qe)
            out.append(qe + direction * dist)
        # the other coordinate: the system's range, centred on q_e
        box = [(float(lo_sys[i] + d.q_e[i]), float(hi_sys[i] + d.q_e[i])) for i in range(s.n)]
        box[r] = (float(out[0]), float(out[1]))
        return tuple(box)

    def A(self, kappa, m0, kz, kv) -> np.ndarray:
        Md = np.array(self.Md_e(kappa, m0), dtype=float)
        H = np.array(self.Hp(kappa), dtype=float) + kz * np.outer(self.a, self.a)
        n = 2
        return np.block([[np.zeros((n, n)), self.Minv],
                         [-Md @ self.Minv @ H, -kv * self.G @ self.G.T @ np.linalg.inv(Md)]])


#: Grids of :func:`gain_grid` (kappa log-spaced, m0 relative to M_aa(q_e), k_z relative to its scale).
KAPPA_GRID = tuple(float(v) for v in np.logspace(-2, 1, 7))
M0_GRID = (0.3, 1.0, 3.0)
KZ_GRID = (0.3, 1.0, 3.0, 10.0, 30.0)
KV_GRID = tuple(float(v) for v in np.logspace(-2, 3, 26))


def gain_grid(num: _Numeric, fixed: Mapping[str, float]) -> tuple[dict, np.ndarray, float]:
    """The default gains: over the grids above (a gain in ``fixed`` is held), the point that
    maximises the decay rate min(-Re lambda) of the linearised closed loop.  Returns
    (gains, eigenvalues, k_z_min at the chosen kappa)."""
    sys = num.system
    d = num.d
    at = dict(zip(sys.q, d.q_e))
    maa = abs(float(sys.M[d.a, d.a].subs(sys.nominal_subs()).subs(at)))
    grids = {"kappa": [fixed["kappa"]] if "kappa" in fixed else KAPPA_GRID,
             "m0": [fixed["m0"]] if "m0" in fixed else [maa * v for v in M0_GRID],
             "kv": [fixed["kv"]] if "kv" in fixed else KV_GRID}
    best = None
    for kappa in grids["kappa"]:
        H = np.array(num.Hp(kappa), dtype=float)
        kmin = num.k_z_min(kappa)
        if "k_z" in fixed:
            kzs = [fixed["k_z"]]
        else:
            scale = max(2 * kmin, abs(np.trace(H)) / max(float(num.a @ num.a), 1e-12), 1e-9)
            kzs = [scale * v for v in KZ_GRID if scale * v > kmin]
        for m0, kz, kv in itertools.product(grids["m0"], kzs, grids["kv"]):
            eig = np.linalg.eigvals(num.A(kappa, m0, kz, kv))
            rate = float(-eig.real.max())
            if best is None or rate > best[0] * (1 + 1e-9):
                best = (rate, dict(kappa=kappa, m0=m0, k_z=kz, kv=kv), eig, kmin)
    if best is None:
        raise DesignError("no gains on the default grid give Vd a strict minimum (k_z > k_z_min); give --gain k_z")
    return best[1], best[2], best[3]


def acosta_design(system: MechanicalSystem, *, q_e: Sequence[float] | None = None, ratio=None,
                  gains: Mapping[str, float] | None = None, ode: str = "auto") -> tuple[BoxedDesign, AcostaReport]:
    """Md(q_r), J2(q, p) IDA-PBC for the class of the module docstring.

    ``ratio`` fixes lambda (default: the first feasible of :data:`RATIOS`); ``gains`` overrides
    any of kappa, m0, k_z, kv (else :func:`gain_grid`); ``ode`` as in :func:`derive` (the numeric
    path returns a :class:`~idapbc.design.acosta_numeric.NumericDesign`).  Returns (design,
    report).  Raises :class:`DesignError` with the reason for every ratio tried when none is
    feasible."""
    if ode not in ODE_MODES:
        raise DesignError(f"ode must be one of {', '.join(ODE_MODES)}, got {ode!r}")
    qe = _qe(system, q_e)
    check_class(system)
    gains = dict(gains or {})
    unknown = set(gains) - set(GAIN_NAMES)
    if unknown:
        raise DesignError(f"unknown gain(s) {sorted(unknown)}; acosta2005's gains are {', '.join(GAIN_NAMES)}")
    for k, v in gains.items():
        if not (np.isfinite(v) and v > 0):
            raise DesignError(f"gain {k} must be a finite number > 0, got {v:g}")
    attempts = []
    chosen = None
    for lam in ((ratio,) if ratio is not None else RATIOS):
        try:
            d = derive(system, qe, lam, ode)
            num = _Numeric(system, d)
            curv = num.curvature()
        except DesignError as exc:
            attempts.append(Attempt(str(lam), False, str(exc)))
            if "M_ra(q_e)" in str(exc) or "curved" in str(exc):
                break  # the same for every lambda
            continue
        if not curv > 0:
            attempts.append(Attempt(str(lam), False, (
                f"wherever Md > 0 the particular part of Vd has curvature w^T Hess(Vd_p)(q_e) w = {curv:.4g} <= 0 "
                "along the characteristic direction w = N^T; Phi(z) is constant along it, so no Phi gives Vd a "
                "minimum at q_e"), curv))
            continue
        attempts.append(Attempt(str(lam), True, "feasible", curv))
        chosen = (d, num)
        break
    if chosen is None:
        lines = "; ".join(f"lambda = {a.ratio}: {a.reason}" for a in attempts)
        raise DesignError(f"no Md(q) IDA-PBC (acosta2005) for {system.name} at q_e = {qe}: {lines}")
    d, num = chosen
    box = num.box()
    choice, eig, kmin = gain_grid(num, gains)
    if "k_z" in gains and not gains["k_z"] > kmin:
        raise DesignError(f"k_z = {gains['k_z']:g} gives Vd no strict minimum at q_e: it must be > {kmin:.6g}")
    kappa, m0, kz, kv = (p.with_value(float(choice[k])) for k, p in zip(GAIN_NAMES, d.params))
    params = (kappa, m0, kz, kv)
    at = dict(zip(system.q, (_exact(v) for v in qe)))
    z_e = sp.simplify(d.z.subs(at))
    Vd = d.Vd_p + d.k_lin * (d.z - z_e) + kz.symbol * (d.z - z_e) ** 2 / 2
    consts = (("lambda", d.ratio), ("sigma", sp.Integer(d.sigma)),
              ("n_r(q_e)", sp.simplify(d.n_r.subs(at))), ("n_a(q_e)", sp.simplify(d.n_a.subs(at))),
              ("alpha_r(q_e)", sp.simplify(d.alpha[d.r].subs(at))),
              ("alpha_a(q_e)", sp.simplify(d.alpha[d.a].subs(at))),
              ("k_lin", d.k_lin), ("k_z_min", sp.Float(kmin)))
    if d.numeric:
        from idapbc.design.acosta_numeric import NumericDesign

        design: BoxedDesign = NumericDesign(
            system, d.Md, Vd, sp.Matrix([[kv.symbol]]), d.J2, qe, params, consts,
            name=f"Md(q) IDA-PBC for {system.name} (acosta2005, numeric KE ODE, synthesised)", box=box,
            fits=tuple(ft["name"] for ft in d.numeric["fits"]))
    else:
        design = BoxedDesign(system, d.Md, Vd, sp.Matrix([[kv.symbol]]), d.J2, qe, params, consts,
                             name=f"Md(q) IDA-PBC for {system.name} (acosta2005, synthesised)", box=box)
    edges = {"kappa": (KAPPA_GRID[0], KAPPA_GRID[-1]), "kv": (KV_GRID[0], KV_GRID[-1])}
    rules = {}
    for k in GAIN_NAMES:
        rules[k] = "user (--gain)" if k in gains else \
            "default: maximises the decay rate of the linearised closed loop over a grid"
        if k not in gains and k in edges and any(np.isclose(choice[k], e) for e in edges[k]):
            rules[k] += " (at the grid's edge: the rate may improve beyond it; override with --gain)"
    rules["k_lin"] = "fixed by grad Vd(q_e) = 0"
    report = AcostaReport(
        str(system.q[d.r]), str(d.ratio), tuple(attempts), f"{d.ode} = 0", str(d.ode_solution),
        (str(d.n_r), str(d.n_a)) if d.r == 0 else (str(d.n_a), str(d.n_r)), str(d.z), str(d.Vd_p), box, kmin,
        rules, {k: float(v) for k, v in choice.items()},
        tuple((float(e.real), float(e.imag)) for e in sorted(eig, key=lambda e: (e.real, e.imag))), d.numeric)
    return design, report

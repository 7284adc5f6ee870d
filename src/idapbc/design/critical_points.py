"""Global analysis of the desired potential Vd (eq. 4): all its critical points in a box.

Eq. (5) only asks for a strict *local* minimum of Vd at q_e.  A closed loop whose storage
decreases (eqs. 11, 27) can still come to rest at any other minimum of Vd, so this module
finds every critical point of Vd in a box by a multi-start root search on grad Vd
(``scipy.optimize.root`` with the analytic Hessian as Jacobian; starts on a scrambled Sobol
set plus a regular grid; roots merged when closer than ``dedup_tol``) and classifies each by
the eigenvalues of the Hessian:

* ``minimum``: all eigenvalues > ``eig_tol`` (relative to the largest |eigenvalue|);
* ``maximum``: all < -``eig_tol``;
* ``saddle``: both signs;
* ``degenerate``: some |eigenvalue| <= ``eig_tol``.

Default box: |q_i| <= 4 pi for angle coordinates and |q_i| <= 10 for the others (units of
the coordinate), centred on q_e.  A multi-start search cannot prove that no critical point
was missed; the number of starts and the residuals are reported so the reader can judge.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import sympy as sp

from idapbc.core.lambdify import numpy_function
from idapbc.core.symbolic import gradient, hessian
from idapbc.design.rest_points import EIG_TOL, classify_hessian
from idapbc.errors import DesignError

#: Default half-widths of the search box: angles and other coordinates.
ANGLE_HALF_WIDTH = 4 * math.pi
LINEAR_HALF_WIDTH = 10.0
#: Default number of Sobol starts (a power of two) and grid points per coordinate.
SOBOL_STARTS = 1024
GRID_PER_AXIS = 17
#: A root is accepted when |grad Vd| <= GRAD_TOL * max(1, |Hessian|).
GRAD_TOL = 1e-9


@dataclass(frozen=True)
class CriticalPoint:
    """A critical point of Vd: position, value, Hessian eigenvalues and kind."""

    q: tuple
    Vd: float
    Vd_shifted: float
    eigenvalues: tuple
    kind: str
    residual: float
    is_target: bool = False

    def to_dict(self) -> dict:
        return {"q": list(self.q), "Vd": self.Vd, "Vd_minus_Vd_qe": self.Vd_shifted,
                "hessian_eigenvalues": list(self.eigenvalues), "kind": self.kind,
                "grad_residual": self.residual, "is_target": self.is_target}


@dataclass(frozen=True)
class VdAnalysis:
    """Result of :func:`analyse_vd`: the critical points of Vd in ``box`` and warnings."""

    design_name: str
    coordinate_names: tuple
    q_e: tuple
    Vd_qe: float
    box: tuple  # ((lo, hi), ...) per coordinate
    points: tuple  # CriticalPoint, sorted by Vd
    starts: int
    box_min: dict  # lowest sampled Vd on the box boundary: {"q": ..., "Vd": ...}
    warnings: tuple = field(default_factory=tuple)

    @property
    def minima(self) -> list[CriticalPoint]:
        return [p for p in self.points if p.kind == "minimum"]

    @property
    def lower_minima(self) -> list[CriticalPoint]:
        """Minima other than q_e with Vd <= Vd(q_e)."""
        return [p for p in self.minima if not p.is_target and p.Vd <= self.Vd_qe + 1e-12 * max(1.0, abs(self.Vd_qe))]

    @property
    def target(self) -> CriticalPoint | None:
        for p in self.points:
            if p.is_target:
                return p
        return None

    @property
    def global_minimum_at_target(self) -> bool:
        return not self.lower_minima and not self.unbounded_below

    @property
    def unbounded_below(self) -> bool:
        """Vd is lower somewhere on the box boundary than at every critical point in it."""
        lowest = min((p.Vd for p in self.points), default=math.inf)
        return self.box_min["Vd"] < lowest

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for p in self.points:
            out[p.kind] = out.get(p.kind, 0) + 1
        return out

    def to_dict(self) -> dict:
        return {
            "design": self.design_name, "coordinates": list(self.coordinate_names), "q_e": list(self.q_e),
            "Vd_qe": self.Vd_qe, "box": [list(b) for b in self.box], "starts": self.starts,
            "counts": self.counts(), "critical_points": [p.to_dict() for p in self.points],
            "lower_minima": [p.to_dict() for p in self.lower_minima],
            "global_minimum_at_target": self.global_minimum_at_target,
            "unbounded_below_in_box": self.unbounded_below, "box_boundary_min": self.box_min,
            "warnings": list(self.warnings),
        }

    def format(self) -> str:
        box = " x ".join(f"[{lo:.4g}, {hi:.4g}]" for lo, hi in self.box)
        lines = [f"critical points of Vd in {box} ({self.starts} starts): "
                 + ", ".join(f"{v} {k}" for k, v in self.counts().items())]
        for w in self.warnings:
            lines.append(f"  WARNING: {w}")
        for p in self.points:
            mark = "  <- q_e" if p.is_target else ""
            q = ", ".join(f"{v:.4f}" for v in p.q)
            eig = ", ".join(f"{v:.4g}" for v in p.eigenvalues)
            lines.append(f"  {p.kind:>10} q = ({q})  Vd = {p.Vd:.6g}  Hessian eig = ({eig}){mark}")
        return "\n".join(lines)


def default_box(design, half_widths: Sequence[float] | None = None) -> tuple:
    """The documented default box around q_e (see module docstring)."""
    s = design.system
    if half_widths is None:
        half_widths = [ANGLE_HALF_WIDTH if a else LINEAR_HALF_WIDTH for a in s.angles]
    box = tuple((float(c - h), float(c + h)) for c, h in zip(design.q_e, half_widths))
    local = getattr(design, "box", ())  # a local design (design.acosta.BoxedDesign) is defined on its box only
    return tuple((max(lo, a), min(hi, b)) for (lo, hi), (a, b) in zip(box, local)) if local else box


def _check_box(box, n: int) -> tuple:
    try:
        out = tuple((float(lo), float(hi)) for lo, hi in box)
    except (TypeError, ValueError):
        raise DesignError(f"box must be {n} (lo, hi) pairs, got {box!r}") from None
    if len(out) != n:
        raise DesignError(f"box must have one (lo, hi) pair per coordinate ({n}), got {len(out)}")
    for lo, hi in out:
        if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
            raise DesignError(f"box intervals must be finite with hi > lo, got {out}")
    return out


def vd_functions(design, overrides: Mapping[str, float] | None = None):
    """NumPy functions ``Vd(q)``, ``grad Vd(q)`` (n,), ``Hessian(q)`` (n, n) at parameter values."""
    s = design.system
    Vd = design.numeric(design.Vd, overrides)
    f = numpy_function([s.q], Vd)
    grad, hess = gradient(Vd, s.q), hessian(Vd, s.q)
    # abs, sign, Heaviside...: derivatives with distributions (DiracDelta) have no value to compute
    odd = sorted({type(a).__name__ for e in list(grad) + list(hess) for a in e.atoms(sp.Function)
                  if isinstance(a, (sp.DiracDelta, sp.Heaviside, sp.sign))})
    if odd:
        from idapbc.errors import DesignError

        raise DesignError(f"Vd is not twice differentiable everywhere (its derivatives contain {', '.join(odd)}, "
                          "from abs or sign): the critical-point analysis needs a smooth Vd; use a smooth one "
                          "(e.g. sqrt(q**2 + eps**2) instead of abs(q))")
    g = numpy_function([s.q], grad)
    h = numpy_function([s.q], hess)
    return (lambda q: float(f(np.asarray(q, float))), lambda q: np.asarray(g(np.asarray(q, float))).reshape(-1),
            lambda q: np.asarray(h(np.asarray(q, float))), f, g, h)


def critical_point_at(design, q, overrides: Mapping[str, float] | None = None, *, eig_tol: float = EIG_TOL) -> dict:
    """Gradient, Hessian eigenvalues and kind of Vd at one point ``q``; ``newton_step`` is
    |H^-1 grad Vd|, the distance to the nearest critical point to first order."""
    f, g, h, *_ = vd_functions(design, overrides)
    q = np.asarray(q, dtype=float)
    grad = g(q)
    H = h(q)
    eig = np.linalg.eigvalsh((H + H.T) / 2)
    try:
        step = float(np.linalg.norm(np.linalg.solve(H, grad)))
    except np.linalg.LinAlgError:
        step = math.inf
    vqe = f(np.asarray(design.q_e, float))
    return {"q": q.tolist(), "Vd": f(q), "Vd_minus_Vd_qe": f(q) - vqe, "grad": grad.tolist(),
            "grad_norm": float(np.linalg.norm(grad)), "newton_step": step,
            "hessian_eigenvalues": eig.tolist(), "kind": classify_hessian(eig, eig_tol)}


def _starts(box: tuple, count: int, grid: int, seed: int) -> np.ndarray:
    from scipy.stats import qmc

    n = len(box)
    lo = np.array([b[0] for b in box])
    hi = np.array([b[1] for b in box])
    m = max(1, int(math.ceil(math.log2(max(count, 1)))))
    sob = qmc.Sobol(d=n, scramble=True, seed=seed).random_base2(m)
    pts = [lo + sob * (hi - lo)]
    if grid and grid ** n <= 20000:
        axes = [np.linspace(a, b, grid) for a, b in box]
        pts.append(np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, n))
    return np.vstack(pts)


def _boundary_min(fvec, box: tuple, per_edge: int = 801) -> dict:
    """Lowest Vd on a dense sampling of the box boundary (faces: one coordinate at a bound)."""
    n = len(box)
    best = (math.inf, None)
    rng = np.random.default_rng(0)
    for i in range(n):
        for bound in box[i]:
            if n <= 2:
                others = [np.linspace(a, b, per_edge) for j, (a, b) in enumerate(box) if j != i]
                pts = np.stack(np.meshgrid(*others, indexing="ij"), axis=-1).reshape(-1, n - 1) if others else \
                    np.zeros((1, 0))
            else:
                pts = np.column_stack([rng.uniform(a, b, 20000) for j, (a, b) in enumerate(box) if j != i])
            full = np.insert(pts, i, bound, axis=1)
            vals = np.asarray(fvec(full), dtype=float)
            k = int(np.nanargmin(vals))
            if vals[k] < best[0]:
                best = (float(vals[k]), full[k])
    return {"q": None if best[1] is None else best[1].tolist(), "Vd": best[0]}


def find_critical_points(design, box=None, *, starts: int = SOBOL_STARTS, grid: int = GRID_PER_AXIS,
                         seed: int = 0, overrides: Mapping[str, float] | None = None,
                         grad_tol: float = GRAD_TOL, dedup_tol: float = 1e-6,
                         eig_tol: float = EIG_TOL) -> tuple[list[CriticalPoint], int, tuple]:
    """Multi-start root search on grad Vd in ``box``; returns (points sorted by Vd, starts, box)."""
    from scipy.optimize import root

    s = design.system
    box = _check_box(default_box(design) if box is None else box, s.n)
    f, g, h, fvec, _gvec, _hvec = vd_functions(design, overrides)
    q_e = np.asarray(design.q_e, float)
    vqe = f(q_e)
    X0 = np.vstack([q_e[None, :], _starts(box, starts, grid, seed)])
    lo = np.array([b[0] for b in box])
    hi = np.array([b[1] for b in box])
    width = hi - lo
    found: list[np.ndarray] = []
    for x0 in X0:
        with np.errstate(all="ignore"):
            sol = root(g, x0, jac=h, method="hybr", options={"xtol": 1e-13})
        x = np.asarray(sol.x, float)
        if not np.all(np.isfinite(x)) or np.any(x < lo - 1e-9 * width) or np.any(x > hi + 1e-9 * width):
            continue
        # A few Newton polishing steps with the exact Hessian.
        for _ in range(3):
            try:
                x = x - np.linalg.solve(h(x), g(x))
            except np.linalg.LinAlgError:
                break
        Hx = h(x)
        res = float(np.linalg.norm(g(x)))
        if not np.isfinite(res) or res > grad_tol * max(1.0, float(np.abs(Hx).max())):
            continue
        if any(np.linalg.norm((x - y) / width) <= dedup_tol for y in found):
            continue
        found.append(x)
    points = []
    for x in found:
        Hx = h(x)
        eig = np.linalg.eigvalsh((Hx + Hx.T) / 2)
        is_target = bool(np.linalg.norm((x - q_e) / width) <= dedup_tol)
        points.append(CriticalPoint(tuple(float(v) for v in x), f(x), f(x) - vqe, tuple(float(v) for v in eig),
                                    classify_hessian(eig, eig_tol), float(np.linalg.norm(g(x))), is_target))
    points.sort(key=lambda p: p.Vd)
    return points, int(X0.shape[0]), box


def analyse_vd(design, box=None, *, starts: int = SOBOL_STARTS, grid: int = GRID_PER_AXIS, seed: int = 0,
               overrides: Mapping[str, float] | None = None) -> VdAnalysis:
    """All critical points of Vd in ``box`` (default :func:`default_box`), classified, with
    warnings when q_e is not the unique global minimum of Vd in the box (eq. 5 asks only
    for a local minimum)."""
    points, nstarts, box = find_critical_points(design, box, starts=starts, grid=grid, seed=seed,
                                                overrides=overrides)
    f, _g, _h, fvec, *_ = vd_functions(design, overrides)
    vqe = f(np.asarray(design.q_e, float))
    bmin = _boundary_min(fvec, box)
    names = tuple(v.name for v in design.system.q)
    an = VdAnalysis(design.name, names, tuple(design.q_e), vqe, box, tuple(points), nstarts, bmin)
    warnings = []
    tgt = an.target
    if tgt is None or tgt.kind != "minimum":
        warnings.append(f"q_e = {list(design.q_e)} is not a strict minimum of Vd "
                        f"({'not a critical point' if tgt is None else tgt.kind})")
    for p in an.lower_minima:
        q = ", ".join(f"{v:.4f}" for v in p.q)
        warnings.append(f"another minimum of Vd at q = ({q}) has Vd = {p.Vd:.6g} <= Vd(q_e) = {vqe:.6g}: "
                        "q_e is only a local minimum, and a closed loop may come to rest there")
    if an.unbounded_below:
        q = ", ".join(f"{v:.4f}" for v in bmin["q"])
        warnings.append(f"Vd on the box boundary reaches {bmin['Vd']:.6g} at q = ({q}), below every critical "
                        "value in the box: Vd may be unbounded below (enlarge the box to see)")
    return VdAnalysis(design.name, names, tuple(design.q_e), vqe, box, tuple(points), nstarts, bmin, tuple(warnings))

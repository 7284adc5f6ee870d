"""IDA-PBC for the planar VTOL aircraft with a constant Md and J2 = 0: derived here.

Acosta, Ortega, Astolfi & Mahindrakar (IEEE TAC 50(12), 2005, §VI) design the VTOL with their
constructive method; this module derives a design independently, not transcribed from the printed
one (docs/systems/vtol.md).  With M = I and V = g y (:func:`idapbc.model.systems.vtol.vtol`):

* G_perp(theta) = [cos theta, sin theta, -eps] (up to a factor), and the kinetic-energy matching
  ``G_perp {grad_q(p^T M^-1 p) - Md M^-1 grad_q(p^T Md^-1 p)} = 0`` holds for every constant Md
  with J2 = 0: both gradients vanish (M and Md constant).  G(q) enters only the potential part.
* Take ``Md = [[a, 0, c], [0, d, 0], [c, 0, f]]`` with ``c = f eps / k`` and
  ``k = (1 - tau^2) / (1 + tau^2)``, tau in (0, 1) (rational sqrt(1 - k^2), which keeps the
  symbolic residuals small enough to be proven zero).  The potential-energy matching
  ``G_perp (grad V - Md grad Vd) = 0`` is the linear PDE ``w(theta)^T grad Vd = g sin theta``
  with ``w = Md G_perp^T = (a cos theta - c eps, d sin theta, c (cos theta - k))``, ``k = f eps / c``.
* Its characteristics ``dx/dtheta = w1/w3``, ``dy/dtheta = w2/w3`` give the invariants

      z1 = x - (a/c) theta - eps (a f - c^2) / c^2 F(theta),
      z2 = y + (d/c) L(theta),
      F(theta) = ln((1 - k cos theta + sqrt(1 - k^2) sin theta) / (cos theta - k)) / sqrt(1 - k^2),
      L(theta) = ln((cos theta - k) / (1 - k)),

  (``F' = 1/(cos theta - k)``, F(0) = L(0) = 0) and the particular solution
  ``Vd_p = -(g/c) L(theta)`` (``w3 Vd_p' = g sin theta``), so

      Vd = -(g/c) L(theta) + kx z1^2 / 2 + ky z2^2 / 2.

* Conditions: Md > 0 iff a, d, f > 0 and a f > c^2; Vd has a strict minimum at q = 0 iff
  c > f eps (k < 1: Vd_p'' (0) = g / (c - f eps) is the curvature along the characteristic,
  the one direction z1, z2 leave flat).  A constant Md cannot do better than this: with
  c <= f eps the characteristic direction at hover has curvature <= 0 for every Phi(z1, z2).

The design is defined on the strip cos theta > k, |theta| < arccos(k), where Vd tends to
+infinity at the edges: a trajectory with Hd non-increasing never leaves it.  Every equation is
re-checked by :meth:`IDAPBCDesign.verify`, symbolically, on that strip.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache
from typing import ClassVar

import sympy as sp

from idapbc.design.local import LocalDesign, zoo_info
from idapbc.errors import DesignError
from idapbc.model.systems.mechanical import MechanicalSystem
from idapbc.model.systems.parameters import Parameter
from idapbc.model.systems.vtol import vtol

_SRC = "derived here (docs/systems/vtol.md)"

#: Fraction of the half-width arccos(k) of the strip on which the design is sampled and checked.
STRIP_FRACTION = 0.95

ZOO_INFO = zoo_info(
    "vtol", "planar VTOL aircraft with G(theta), constant Md (derived)", (1.0, -0.5, 0.3, 0.0, 0.0, 0.0), 30.0,
    ("ida-pbc", "adaptive-friction-ce"), source="Acosta, Ortega, Astolfi, Mahindrakar, IEEE TAC 50(12) 2005, §VI "
    "(model); design derived in idapbc.design.vtol")


@dataclass(frozen=True)
class VTOLDesign(LocalDesign):
    """An IDA-PBC design defined on |theta| < arccos(k) only: checks sample theta inside it."""

    LOCAL_INDEX: ClassVar[int] = 2

    def theta_limit(self) -> float:
        """``STRIP_FRACTION * arccos(k)``, k = f eps / c at the design's values."""
        k = float(self.constant_values()["k"])
        return STRIP_FRACTION * math.acos(k)

    def local_limit(self) -> float:
        return self.theta_limit()


@cache
def vtol_design(system: MechanicalSystem | None = None, *, a: float = 0.8, d: float = 0.8, f: float = 3.4,
                tau: float = 0.76, kx: float = 6.0, ky: float = 2.0, kv1: float = 1.2,
                kv2: float = 6.0) -> VTOLDesign:
    """Constant-Md, J2 = 0 IDA-PBC of the VTOL (module docstring).

    ``a, d, f`` are entries of Md and ``tau`` in (0, 1) sets ``k = (1 - tau^2) / (1 + tau^2)``,
    hence ``c = f eps / k`` (c > f eps: a strict minimum of Vd at hover) and the rational
    ``sqrt(1 - k^2) = 2 tau / (1 + tau^2)``; ``kx, ky`` are the gains of Phi(z1, z2) and
    ``Kv = diag(kv1, kv2)``.  Raises :class:`DesignError` when tau is not in (0, 1) or Md is not
    positive definite (a f <= c^2)."""
    system = system or vtol()
    x, y, th = system.q
    eps, g = system.symbol("eps"), system.symbol("g")
    params = (
        Parameter("a", a, "1", "Md[0, 0]", _SRC, "positive"),
        Parameter("d", d, "1", "Md[1, 1]", _SRC, "positive"),
        Parameter("f", f, "1", "Md[2, 2]", _SRC, "positive"),
        Parameter("tau", tau, "1", "in (0, 1): k = (1 - tau^2)/(1 + tau^2) = f eps / Md[0, 2]; the design "
                  "lives on |theta| < arccos(k)", _SRC, "positive"),
        Parameter("kx", kx, "1/s^2", "gain of Phi = kx z1^2 / 2 + ky z2^2 / 2 on z1", _SRC, "positive"),
        Parameter("ky", ky, "1/s^2", "gain of Phi on z2", _SRC, "positive"),
        Parameter("kv1", kv1, "1/s", "damping injection on the thrust channel, Kv[0, 0]", _SRC, "positive"),
        Parameter("kv2", kv2, "1/s", "damping injection on the moment channel, Kv[1, 1]", _SRC, "positive"),
    )
    A, D, Fm, T, KX, KY, KV1, KV2 = (p.symbol for p in params)
    if not tau < 1:
        raise DesignError(f"vtol design: tau must be in (0, 1), got {tau:g} (tau >= 1 makes k <= 0: Md[0, 2] "
                          "negative or infinite)")
    k = (1 - T ** 2) / (1 + T ** 2)
    r = 2 * T / (1 + T ** 2)  # sqrt(1 - k^2), rational in tau
    C = Fm * eps / k
    c_val = float(C.subs({Fm: f, T: tau, eps: system.values()["eps"]}))
    if not a * f > c_val ** 2:
        raise DesignError(f"vtol design: Md is not positive definite (a f = {a * f:g} <= Md[0, 2]^2 = "
                          f"{c_val ** 2:.6g}, Md[0, 2] = f eps (1 + tau^2)/(1 - tau^2)); raise a, or lower f or tau")
    cs, sn = sp.cos(th), sp.sin(th)
    F = sp.log((1 - k * cs + r * sn) / (cs - k)) / r
    L = sp.log((cs - k) / (1 - k))
    if sp.simplify(sp.diff(F, th) - 1 / (cs - k)) != 0:  # pragma: no cover - guards the closed form
        raise DesignError("internal error: F is not a primitive of 1/(cos theta - k)")
    z1 = x - A / C * th - eps * (A * Fm - C ** 2) / C ** 2 * F
    z2 = y + D / C * L
    Vd = -g / C * L + KX * z1 ** 2 / 2 + KY * z2 ** 2 / 2
    Md = sp.Matrix([[A, 0, C], [0, D, 0], [C, 0, Fm]])
    consts = (("k", k), ("c", C), ("theta_max", sp.acos(k)), ("curvature_theta", g / (C - Fm * eps)))
    return VTOLDesign(system, Md, Vd, sp.diag(KV1, KV2), None, (0.0, 0.0, 0.0), params, consts,
                      name="vtol IDA-PBC (constant Md, J2 = 0; derived)")

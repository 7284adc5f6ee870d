"""Linear parametrisation of the potential energy (eqs. 33-34), found by the library.

For uncertain parameters theta (named parameters of the system that appear in V only)

    grad V  = F(q) theta + grad V0(q)        (eq. 33; V0 is the known part, often 0)
    grad Vd = F_d(q) theta + S(q)            (eq. 34 generalised)

Assumption 4 takes F_d = F (and F symmetric); the disk-on-disk design of §7.1 has
``Vd = -alpha4 theta cos q2 + ...`` so F_d = -alpha4 F != F (alpha4 = 2.66).  What Props. 2 and 3 really need
are the two matching identities

    G_perp (F - Md M^-1 F_d) = 0      and      G_perp (grad V0 - Md M^-1 S) = 0,

i.e. the PE matching equation for every theta; they are checked here.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import sympy as sp

from idapbc.core.symbolic import Matrix
from idapbc.core.zerotest import simplify_residual
from idapbc.design.ida_pbc import IDAPBCDesign
from idapbc.errors import MatchingError, ParameterError, ParametrisationError


@dataclass(frozen=True, eq=False)
class LinearParametrisation:
    """F, F_d, S and grad V0 of a design with uncertain parameters ``theta``."""

    design: IDAPBCDesign
    theta: tuple  # parameter symbols
    F: Matrix
    Fd: Matrix
    S: Matrix
    grad_V0: Matrix

    @property
    def names(self) -> tuple:
        return tuple(t.name for t in self.theta)

    @property
    def assumption4(self) -> bool:
        """Whether F_d = F (the paper's Assumption 4)."""
        return all(simplify_residual(e, self.design.system.q).zero for e in (self.Fd - self.F))


def linear_parametrisation(design: IDAPBCDesign, names: Sequence[str]) -> LinearParametrisation:
    """Extract F, F_d, S for the uncertain parameters ``names`` and check the identities.

    Raises :class:`ParametrisationError` when V or Vd is not linear in theta or when theta
    appears in M (the controller must know the inertia), and :class:`MatchingError` when
    the matching identities fail.
    """
    s = design.system
    if not names:
        raise ParametrisationError("name at least one uncertain potential parameter")
    theta = []
    for name in names:
        if name not in s.parameter_names:
            raise ParameterError(f"{s.name} has no parameter {name!r} to treat as uncertain; known: "
                                 f"{', '.join(s.parameter_names)}")
        theta.append(s.symbol(name))
    for t in theta:
        if s.M.has(t):
            raise ParametrisationError(
                f"{t} appears in the inertia matrix; Props. 2-3 cover uncertainty in V only. Introduce a "
                "separate parameter for the potential term (MechanicalSystem.with_potential_parameters)")
        if design.Md.has(t) or design.Kv.has(t):
            raise ParametrisationError(f"{t} appears in Md or Kv; the design must not depend on the unknown")
    grad_V = s.grad_V
    grad_Vd = design.grad_Vd
    for what, vec in (("grad V", grad_V), ("grad Vd", grad_Vd)):
        for t in theta:
            for entry in vec:
                if not simplify_residual(sp.diff(entry, t, 2), s.q).zero:
                    raise ParametrisationError(
                        f"{what} is not linear in {t} (eq. 33/34): d^2/d{t}^2 of {entry} is not zero. The "
                        "adaptive potential controllers need V = V0(q) + sum_i theta_i V_i(q)")
            for other in theta:
                for entry in vec:
                    if other != t and not simplify_residual(sp.diff(entry, t, other), s.q).zero:
                        raise ParametrisationError(f"{what} has a product of {t} and {other}: not linear")
    zero = {t: 0 for t in theta}
    F = Matrix(grad_V.jacobian(theta))
    Fd = Matrix(grad_Vd.jacobian(theta))
    S = Matrix(grad_Vd.subs(zero))
    grad_V0 = Matrix(grad_V.subs(zero))
    for t in theta:
        if F.has(t) or Fd.has(t):  # pragma: no cover - excluded by the linearity test
            raise ParametrisationError("internal: F depends on theta")
    MdMinv = design.Md * s.Minv
    for label, expr in (("G_perp (F - Md M^-1 F_d)", s.G_perp * (F - MdMinv * Fd)),
                        ("G_perp (grad V0 - Md M^-1 S)", s.G_perp * (grad_V0 - MdMinv * S))):
        for entry in expr:
            test = simplify_residual(entry, s.q)
            if not test.zero:
                raise MatchingError(f"the matching identity {label} = 0 fails: residual {test.residual}",
                                    residual=test.residual)
    return LinearParametrisation(design, tuple(theta), F, Fd, S, grad_V0)

"""Adaptive IDA-PBC with friction estimation (Prop. 1, eqs. 19-28), derived for M(q).

Plant (eq. 12-13): ``pdot = -grad_q H - G diag(r) G^T M^-1 p + G u`` with unknown r (m entries).
Writing ``R_f M^-1 p = Psi2 r`` with ``Psi2 = G diag(G^T M^-1 p)`` (the conformable form of
eq. 21's ``G diag{grad_p H} G^T``) and the change of coordinates (24)
``z1 = q, z2 = p + Psi1 grad Vd(q), z3 = r_hat - r``, the closed loop is (23):

    z1' = -M^-1 Psi1 grad Vd + M^-1 Md Md^-1 z2
    z2' = -Md M^-1 grad Vd - Rd Md^-1 z2 + Psi2 Gamma Gamma^-1 z3
    z3' = -Gamma Psi2^T Md^-1 z2

with storage ``H_z = 1/2 z2^T Md^-1 z2 + 1/2 z3^T Gamma^-1 z3 + Vd(z1)`` (eq. 22).  Solving
``pdot = z2' - d/dt(Psi1 grad Vd)`` for u gives

    u = G^+ [grad_q H - Md M^-1 grad Vd - Rd Md^-1 (p + Psi1 grad Vd) - D_q(Psi1 grad Vd) M^-1 p + Psi2 r_hat]
    r_hat' = -Gamma Psi2^T Md^-1 (p + Psi1 grad Vd)

Departures from the printed (19)-(21): grad_q H keeps its kinetic term (M depends on q2 for
the Acrobot, Remark 1); ``Psi1 diag{grad^2 Vd} M^-1 p`` is replaced by the exact time
derivative ``D_q(Psi1 grad Vd) qdot`` (full Hessian, plus the dPsi1/dt term); Psi2 is n x m
and the update law uses Psi2^T; Gamma > 0 is an adaptation gain (the paper: identity).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING, Any

import numpy as np
import sympy as sp

from idapbc.control.controllers.base import ClosedLoopPCH, Controller, check_symmetric_pd, require_valid_design
from idapbc.control.controllers.gains import psi1_matrix
from idapbc.core.symbolic import Matrix, jacobian
from idapbc.design.ida_pbc import IDAPBCDesign
from idapbc.errors import DesignError
from idapbc.model.systems.plant import friction_parameters

#: Why Prop. 1's Psi1 term needs Assumption 1 (docs/adaptive-general.md, "Where Psi1 fails").
PSI1_MD_TERM = ("with Md(q) the q-row of (23)/(50) needs M^-1 Psi1 grad_q(z2^T Md^-1(q) z2)/2 = 0 (grad_z1 H_z has this "
                "kinetic term), which no input can supply")
PSI1_J2_TERM = "with J2 != 0 the unactuated rows of (23)/(50) leave G_perp J2 Md^-1 Psi1 grad Vd, which no input can cancel"
PSI1_G_TERM = "with G(q) the unactuated rows of (23)/(50) leave G_perp(q) d/dt(Psi1 grad Vd) != 0, which no input can cancel"
CE_HINT = "; use adaptive-friction-ce (Prop. 1 with Psi1 = 0, derived for Md(q), J2(q, p), G(q))"


def require_constant_md(design: IDAPBCDesign, who: str, *, md_reason: str = PSI1_MD_TERM,
                        j2_reason: str = PSI1_J2_TERM, hint: str = "") -> None:
    """Refuse Md(q) or J2 != 0 with a one-line error that names the assumption and the term
    of the derivation that needs it (``md_reason``, ``j2_reason``; docs/adaptive-general.md)."""
    if not design.Md_constant:
        raise DesignError(f"{who} needs a constant Md (Assumption 1 for Md: {md_reason}); this design's Md "
                          f"depends on {', '.join(sorted(str(v) for v in design.Md.free_symbols & set(design.system.q)))}"
                          f"{hint}")
    assert design.J2 is not None  # set by IDAPBCDesign.__post_init__
    if any(e != 0 for e in design.J2):
        raise DesignError(f"{who} is derived for J2 = 0 ({j2_reason}); this design has J2 != 0{hint}")


def require_constant_g_for_psi1(design: IDAPBCDesign, who: str) -> None:
    """Assumption 1 (constant G) for Prop. 1, naming the term that needs it and the CE variant."""
    system = design.system
    if not system.constant_input:
        raise DesignError(
            f"{who} needs a constant input matrix G (Assumption 1 of Ryalat et al. 2021) for its Psi1 term: {PSI1_G_TERM}; "
            f"{system.name}'s G depends on {', '.join(sorted(str(v) for v in system.G.free_symbols & set(system.q)))}"
            f"{CE_HINT} or ida-pbc")


@dataclass(frozen=True, eq=False)
class FrictionAdaptation(Controller):
    """What Prop. 1 and its certainty-equivalence variant share: the gain Gamma, the estimate
    ``r_hat`` of the matched viscous friction r and the regressor ``Psi2`` (eqs. 15-17, 21).

    Subclasses give the laws and the claim; :meth:`_refuse_design` the designs they refuse.
    """

    design: IDAPBCDesign
    gamma: Any = 1.0  # an SPD ndarray after __post_init__

    def __post_init__(self):
        self._refuse_design()
        object.__setattr__(self, "gamma", check_symmetric_pd("gamma (adaptation gain)", self.gamma, self.system.m))

    def _refuse_design(self) -> None:
        """Raise for a design this controller is not derived for (one-line error)."""
        require_valid_design(self.design, self.key)

    # ------------------------------------------------------------------ symbols
    @cached_property
    def _friction(self):
        return friction_parameters(self.system)[0]

    @property
    def uncertain_names(self):
        return tuple(p.name for p in self._friction)

    @property
    def uncertain_symbols(self):
        return tuple(p.symbol for p in self._friction)

    @cached_property
    def state_symbols(self):
        return tuple(sp.Symbol(f"{p.name}_hat", real=True) for p in self._friction)

    def default_theta_range(self):
        return [(0.0, 5.0)] * self.system.m

    def gain_values(self):
        return {"gamma": self.gamma.tolist()}

    def default_xi0(self) -> np.ndarray:
        return np.zeros(self.system.m)

    # ------------------------------------------------------------------ building blocks
    @cached_property
    def _v(self) -> Matrix:
        """``G^T M^-1 p`` (the actuated velocities)."""
        s = self.system
        return Matrix(s.G.T * s.grad_p_H)

    @cached_property
    def Psi2(self) -> Matrix:
        """``G diag(G^T M^-1 p)``: ``R_f M^-1 p = G diag(r) G^T M^-1 p = Psi2 r`` (eqs. 15-17, 21)."""
        return Matrix(self.system.G * sp.diag(*list(self._v)))

    @cached_property
    def _Gamma(self) -> Matrix:
        return Matrix(self.gamma.tolist())

    def _field_with_laws(self, u: Matrix, xi_dot: Matrix) -> Matrix:
        s = self.system
        r = sp.diag(*self.uncertain_symbols)
        R_f = s.G * r * s.G.T
        return Matrix.vstack(s.vector_field(list(u), R_f), xi_dot)

    def _claim_symbols(self) -> tuple[tuple, tuple, tuple]:
        """``(x, theta, z)`` of the claim: the state (q, p, r_hat), the true r and ``z1 .. z_{2n+m}``."""
        s = self.system
        z = tuple(sp.Symbol(f"z{i + 1}", real=True) for i in range(2 * s.n + s.m))
        return s.x + self.state_symbols, self.uncertain_symbols, z


@dataclass(frozen=True, eq=False)
class AdaptiveFriction(FrictionAdaptation):
    """Prop. 1: IDA-PBC plus an estimate ``r_hat`` of the matched viscous friction.

    Parameters
    ----------
    design: a verified IDA-PBC design with constant Md and J2 = 0.
    gamma: adaptation gain Gamma (m x m, symmetric positive definite; scalar allowed).
    psi1_gain: K1 >= 0 of the admissible ``Psi1 = G K1 G^T M^-1(q)`` (default 0).
    psi1: alternatively an explicit Psi1 (n x n, ``G_perp Psi1 = 0``, ``sym(M^-1 Psi1) >= 0``).
    """

    psi1_gain: object = None
    psi1: object = None
    if TYPE_CHECKING:  # set in __post_init__; declared for mypy only, so not dataclass fields at run time
        _psi1: Matrix = field(init=False, repr=False)
    key = "adaptive-friction"
    storage_name = "H_z"
    storage_label = "H_z (eq. 22)"
    equations = "Prop. 1, eqs. 19-28"

    def __post_init__(self):
        super().__post_init__()
        P = psi1_matrix(self.system, gain=self.psi1_gain, psi1=self.psi1, subs=self.system.nominal_subs())
        object.__setattr__(self, "_psi1", P)

    def _refuse_design(self) -> None:
        if isinstance(self.design, IDAPBCDesign):
            require_constant_g_for_psi1(self.design, f"the {self.key} controller")
        require_valid_design(self.design, self.key)
        require_constant_md(self.design, f"the {self.key} controller", hint=CE_HINT)

    def gain_values(self):
        return {**super().gain_values(), "Psi1": str(self._psi1)}

    # ------------------------------------------------------------------ building blocks
    @cached_property
    def Psi1(self) -> Matrix:
        return self._psi1

    @cached_property
    def _z2(self) -> Matrix:
        return Matrix(Matrix(self.system.p) + self.Psi1 * self.design.grad_Vd)

    # ------------------------------------------------------------------ laws
    def u_law(self) -> Matrix:
        s, d = self.system, self.design
        rhat = Matrix(self.state_symbols)
        v = self.Psi1 * d.grad_Vd
        dv_dt = jacobian(v, s.q) * s.grad_p_H
        bracket = (s.grad_q_H - d.Md * s.Minv * d.grad_Vd - d.Rd * d.Md_inv * self._z2 - dv_dt
                   + self.Psi2 * rhat)
        return Matrix(s.G_dagger * bracket)

    def xi_dot_law(self) -> Matrix:
        return Matrix(-self._Gamma * self.Psi2.T * self.design.Md_inv * self._z2)

    # ------------------------------------------------------------------ claim (23)
    def closed_loop(self) -> ClosedLoopPCH:
        s, d = self.system, self.design
        n, m = s.n, s.m
        x, theta, z = self._claim_symbols()
        z1, z2, z3 = Matrix(z[:n]), Matrix(z[n:2 * n]), Matrix(z[2 * n:])
        Gi = self._Gamma.inv()
        Vd = d.Vd_shifted.xreplace(dict(zip(s.q, z1)))
        Hz = (z2.T * d.Md_inv * z2)[0, 0] / 2 + (z3.T * Gi * z3)[0, 0] / 2 + Vd
        z_map = Matrix.vstack(Matrix(s.q), self._z2, Matrix(self.state_symbols) - Matrix(theta))
        Minv = s.Minv
        F = Matrix(sp.BlockMatrix([
            [-Minv * self.Psi1, Minv * d.Md, sp.zeros(n, m)],
            [-d.Md * Minv, -d.Rd, self.Psi2 * self._Gamma],
            [sp.zeros(m, n), -self._Gamma * self.Psi2.T, sp.zeros(m, m)],
        ]).as_explicit())
        blocks = (("z1 (M^-1 Psi1)", tuple(range(n)), False), ("z2 (Rd)", tuple(range(n, 2 * n)), False),
                  ("z3", tuple(range(2 * n, 2 * n + m)), False))
        return ClosedLoopPCH(x, theta, z, z_map, Hz, F, blocks, "eq. 23")

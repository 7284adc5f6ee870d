"""Adaptive IDA-PBC for an uncertain potential with state transformation (Prop. 3, eqs. 42-52).

Change of coordinates (46), generalised to F_d != F and written with an adaptation gain:

    z1 = q,  z2 = p + Psi1 grad Vd(q, theta) + Psi2 theta_tilde,  z3 = theta_tilde = theta_hat - theta

Target (45), with ``grad H_z = (grad Vd, Md^-1 z2, Gamma^-1 z3)``:

    F = [[-M^-1 Psi1,            M^-1 Md,        -M^-1 Psi2 Gamma],
         [-Md M^-1,              -Rd,            -Psi3 Gamma     ],
         [Gamma Psi2^T M^-1,     Gamma Psi3^T,   -Gamma Psi4 Gamma]]

Requiring the momentum equation to hold without knowing theta fixes (47), and requiring the
update law not to depend on theta fixes (48):

    N    = sum_j d(Psi1 F_d)/dq_j (M^-1 p)_j,   P = sum_j dPsi2/dq_j (M^-1 p)_j
    Psi3 = (Rd Md^-1 Psi1 + Md M^-1) F_d - F + N - Rd Md^-1 Psi2 - P
    Psi4 = Psi3^T Md^-1 Psi2 - (Psi2^T M^-1 + Psi3^T Md^-1 Psi1) F_d
    theta_hat' = Gamma [(Psi2^T M^-1 + Psi3^T Md^-1 Psi1) grad Vd(q, theta_hat) + Psi3^T Md^-1 p]
    u = G^+ [grad_q K + grad V0 + Gamma1 theta_hat - (Md M^-1 + Rd Md^-1 Psi1) S - Rd Md^-1 p
             - D_q(Psi1 S) M^-1 p - Psi2 theta_hat'],   Gamma1 = F - Md M^-1 F_d - Rd Md^-1 Psi1 F_d - N

dH_z/dt = -grad Vd^T M^-1 Psi1 grad Vd - z2^T Md^-1 Rd Md^-1 z2 - theta_tilde^T Psi4 theta_tilde.
Psi4 depends on the state: at (q_e, 0) with F_d(q_e) = 0, Psi4 = -Psi2^T Md^-1 Rd Md^-1 Psi2 <= 0,
so "Psi4 > 0" (the paper's condition) cannot hold there; it is monitored, not assumed.
With Psi1 = Psi2 = 0 this controller reduces exactly to Prop. 2.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING

import sympy as sp

from idapbc.control.controllers.adaptive_potential import AdaptivePotential
from idapbc.control.controllers.base import ClosedLoopPCH
from idapbc.control.controllers.gains import psi1_matrix, psi2_matrix
from idapbc.core.symbolic import Matrix, jacobian


def _directional(mat: Matrix, coords, qdot: Matrix) -> Matrix:
    """``sum_j d(mat)/dq_j qdot_j`` for a matrix-valued function of q."""
    out = sp.zeros(mat.rows, mat.cols)
    for j, qj in enumerate(coords):
        out += sp.diff(mat, qj) * qdot[j]
    return Matrix(out)


@dataclass(frozen=True, eq=False)
class AdaptivePotentialST(AdaptivePotential):
    """Prop. 3 controller (see module docstring).

    Parameters, besides those of :class:`AdaptivePotential`:
    psi1_gain: K1 >= 0 of ``Psi1 = G K1 G^T M^-1`` (default 0), or ``psi1`` explicitly.
    psi2_gain: Xi2 of ``Psi2 = G Xi2`` (m x k; default 0).
    """

    psi1_gain: object = None
    psi1: object = None
    psi2_gain: object = None
    if TYPE_CHECKING:  # set in __post_init__; declared for mypy only, so not dataclass fields at run time
        _psi1: Matrix = field(init=False, repr=False)
        _psi2: Matrix = field(init=False, repr=False)
    key = "adaptive-potential-st"
    storage_name = "H_z"
    storage_label = "H_z (eq. 47)"
    equations = "Prop. 3, eqs. 42-52"

    def __post_init__(self):
        super().__post_init__()
        s = self.system
        object.__setattr__(self, "_psi1", psi1_matrix(s, gain=self.psi1_gain, psi1=self.psi1,
                                                      subs=self.subs()))
        object.__setattr__(self, "_psi2", psi2_matrix(s, len(self._lp.theta), self.psi2_gain))

    def gain_values(self):
        return {"gamma": self.gamma.tolist(), "Psi1": str(self._psi1), "Psi2": str(self._psi2)}

    @property
    def Psi1(self) -> Matrix:
        return self._psi1

    @property
    def Psi2(self) -> Matrix:
        return self._psi2

    @cached_property
    def _qdot(self) -> Matrix:
        return self.system.grad_p_H

    @cached_property
    def N(self) -> Matrix:
        return _directional(Matrix(self.Psi1 * self._lp.Fd), self.system.q, self._qdot)

    @cached_property
    def P(self) -> Matrix:
        return _directional(self.Psi2, self.system.q, self._qdot)

    @cached_property
    def Psi3(self) -> Matrix:
        """eq. 47, generalised (see module docstring)."""
        s, d, lp = self.system, self.design, self._lp
        RdMdi = d.Rd * d.Md_inv
        return Matrix((RdMdi * self.Psi1 + d.Md * s.Minv) * lp.Fd - lp.F + self.N - RdMdi * self.Psi2 - self.P)

    @cached_property
    def Psi4(self) -> Matrix:
        """eq. 48, generalised; must be PSD for dH_z/dt <= 0 (state dependent)."""
        s, d, lp = self.system, self.design, self._lp
        return Matrix(self.Psi3.T * d.Md_inv * self.Psi2
                      - (self.Psi2.T * s.Minv + self.Psi3.T * d.Md_inv * self.Psi1) * lp.Fd)

    @cached_property
    def Gamma1(self) -> Matrix:
        s, d, lp = self.system, self.design, self._lp
        return Matrix(lp.F - d.Md * s.Minv * lp.Fd - d.Rd * d.Md_inv * self.Psi1 * lp.Fd - self.N)

    def xi_dot_law(self) -> Matrix:
        s, d = self.system, self.design
        grad_vd_hat = self._hat(d.grad_Vd)
        return Matrix(self._Gamma * ((self.Psi2.T * s.Minv + self.Psi3.T * d.Md_inv * self.Psi1) * grad_vd_hat
                                     + self.Psi3.T * d.Md_inv * Matrix(s.p)))

    def u_law(self) -> Matrix:
        s, d, lp = self.system, self.design, self._lp
        th_hat = Matrix(self.state_symbols)
        p = Matrix(s.p)
        dS = jacobian(Matrix(self.Psi1 * lp.S), s.q) * self._qdot
        bracket = (s.grad_kinetic_q + lp.grad_V0 + self.Gamma1 * th_hat
                   - (d.Md * s.Minv + d.Rd * d.Md_inv * self.Psi1) * lp.S - d.Rd * d.Md_inv * p - dS
                   - self.Psi2 * self.xi_dot)
        return Matrix(s.G_dagger * bracket)

    def closed_loop(self) -> ClosedLoopPCH:
        s, d, lp = self.system, self.design, self._lp
        n, k = s.n, len(lp.theta)
        x = s.x + self.state_symbols
        theta = lp.theta
        z = tuple(sp.Symbol(f"z{i + 1}", real=True) for i in range(2 * n + k))
        z1, z2, z3 = Matrix(z[:n]), Matrix(z[n:2 * n]), Matrix(z[2 * n:])
        G_ = self._Gamma
        Hz = ((z2.T * d.Md_inv * z2)[0, 0] / 2 + (z3.T * G_.inv() * z3)[0, 0] / 2
              + d.Vd_shifted.xreplace(dict(zip(s.q, z1))))
        theta_tilde = Matrix(self.state_symbols) - Matrix(theta)
        z2_map = Matrix(s.p) + self.Psi1 * d.grad_Vd + self.Psi2 * theta_tilde
        z_map = Matrix.vstack(Matrix(s.q), z2_map, theta_tilde)
        Minv = s.Minv
        F = Matrix(sp.BlockMatrix([
            [-Minv * self.Psi1, Minv * d.Md, -Minv * self.Psi2 * G_],
            [-d.Md * Minv, -d.Rd, -self.Psi3 * G_],
            [G_ * self.Psi2.T * Minv, G_ * self.Psi3.T, -G_ * self.Psi4 * G_],
        ]).as_explicit())
        blocks = (("z1 (M^-1 Psi1)", tuple(range(n)), False), ("z2 (Rd)", tuple(range(n, 2 * n)), False),
                  ("z3 (Gamma Psi4 Gamma)", tuple(range(2 * n, 2 * n + k)), True))
        return ClosedLoopPCH(x, theta, z, z_map, Hz, F, blocks, "eq. 45")

    def psi4_function(self):
        """NumPy function ``Psi4(q, p)`` (k x k) at nominal parameters, for monitoring."""
        from idapbc.core.lambdify import numpy_function

        return numpy_function([self.system.q, self.system.p], self.Psi4.subs(self.subs()))

"""Prop. 1 generalised to Md(q), J2(q, p) and G(q): certainty-equivalence friction compensation.

Plant (eq. 12-13 with the library's friction model): ``pdot = -grad_q H - G diag(r) G^T M^-1 p + G u``,
r unknown (m entries); G may depend on q.  With the classical IDA-PBC law ``u_IDA = u_es + u_di``
(eqs. 7-10) of a verified design (matching holds for Md(q), J2(q, p), G(q)) and the
regressor ``Psi2 = G diag(G^T M^-1 p)`` (``G diag(r) G^T M^-1 p = Psi2 r``):

    u      = u_IDA + G^+ Psi2 r_hat = u_IDA + diag(G^T M^-1 p) r_hat
    r_hat' = -Gamma Psi2^T Md^-1 p = -Gamma (G^T M^-1 p) o (G^T Md^-1 p)      (o: entrywise product)

Closed loop in ``z = (q, p, r_hat - r)`` with ``H_z = Hd(q, p) + 1/2 z3^T Gamma^-1 z3``:

    [q', p', z3'] = [[0, M^-1 Md, 0], [-Md M^-1, J2 - Rd, Psi2 Gamma], [0, -Gamma Psi2^T, 0]] grad H_z

so ``dH_z/dt = -(Md^-1 p)^T G Kv G^T (Md^-1 p) <= 0``.  This is the paper's (23) with Psi1 = 0;
Psi1 != 0 does not carry over to Md(q), J2 != 0 or G(q) (docs/adaptive-general.md, which also
gives the derivation and the SymPy check).
"""

from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

from idapbc.control.controllers.adaptive_friction import FrictionAdaptation
from idapbc.control.controllers.base import ClosedLoopPCH
from idapbc.core.symbolic import Matrix


@dataclass(frozen=True, eq=False)
class AdaptiveFrictionCE(FrictionAdaptation):
    """Certainty-equivalence adaptive friction compensation (Prop. 1 with Psi1 = 0, generalised).

    Parameters
    ----------
    design: a verified IDA-PBC design; Md(q), J2(q, p) and G(q) are allowed.
    gamma: adaptation gain Gamma (m x m, symmetric positive definite; scalar allowed).
    """

    key = "adaptive-friction-ce"
    storage_name = "H_z"
    storage_label = "H_z (Prop. 1, Psi1 = 0)"
    equations = "Prop. 1 with Psi1 = 0, generalised to Md(q), J2(q, p), G(q) (docs/adaptive-general.md)"

    # ------------------------------------------------------------------ laws
    def u_law(self) -> Matrix:
        # G^+ Psi2 r_hat = diag(G^T M^-1 p) r_hat exactly, since G^+ G = I.
        rhat = Matrix(self.state_symbols)
        return Matrix(self.design.u + sp.diag(*list(self._v)) * rhat)

    def xi_dot_law(self) -> Matrix:
        return Matrix(-self._Gamma * self.Psi2.T * self.design.grad_p_Hd)

    # ------------------------------------------------------------------ claim
    def closed_loop(self) -> ClosedLoopPCH:
        s, d = self.system, self.design
        n, m = s.n, s.m
        x, theta, z = self._claim_symbols()
        z3 = Matrix(z[2 * n:])
        Hz = d.Hd.xreplace(dict(zip(s.x, z[:2 * n]))) + (z3.T * self._Gamma.inv() * z3)[0, 0] / 2
        z_map = Matrix.vstack(Matrix(list(s.x)), Matrix(self.state_symbols) - Matrix(theta))
        F = Matrix(sp.BlockMatrix([
            [sp.zeros(n, n), s.Minv * d.Md, sp.zeros(n, m)],
            [-d.Md * s.Minv, d.J2 - d.Rd, self.Psi2 * self._Gamma],
            [sp.zeros(m, n), -self._Gamma * self.Psi2.T, sp.zeros(m, m)],
        ]).as_explicit())
        blocks = (("z1", tuple(range(n)), False), ("z2 (Rd)", tuple(range(n, 2 * n)), False),
                  ("z3", tuple(range(2 * n, 2 * n + m)), False))
        return ClosedLoopPCH(x, theta, z, z_map, Hz, F, blocks, "eq. 23 generalised, Psi1 = 0")

"""Adaptive IDA-PBC for an uncertain potential, without state transformation (Prop. 2, eqs. 35-41).

Certainty-equivalence IDA-PBC with the estimate theta_hat in place of theta (eq. 35) and
the update law (36) ``theta_hat' = -Gamma K^T Md^-1 p`` with ``K = F - Md M^-1 F_d`` (eq. 38's
``K_a F`` when F_d = F).  Closed loop (38) in (q, p, theta_tilde) with storage (37)
``Hd = 1/2 p^T Md^-1 p + 1/2 theta_tilde^T Gamma^-1 theta_tilde + Vd(q, theta)``:

    [q', p', theta_hat'] = [[0, M^-1 Md, 0], [-Md M^-1, -Rd, K Gamma], [0, -Gamma K^T, 0]] grad Hd

``dHd/dt = -p^T Md^-1 Rd Md^-1 p <= 0``: stability only (the paper's own conclusion).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING, Any

import numpy as np
import sympy as sp

from idapbc.control.controllers.adaptive_friction import require_constant_md
from idapbc.control.controllers.base import (
    ClosedLoopPCH,
    Controller,
    check_symmetric_pd,
    require_constant_input,
    require_valid_design,
)
from idapbc.control.controllers.parametrisation import LinearParametrisation, linear_parametrisation
from idapbc.core.symbolic import Matrix
from idapbc.design.ida_pbc import IDAPBCDesign
from idapbc.errors import ExpressionTypeError

#: Prop. 2 is implemented as printed (eq. 38: constant Md, J2 = 0); its certainty-equivalence
#: extension to Md(q), J2 is derived in docs/adaptive-general.md but not implemented.
PROP2_SCOPE = ("eq. 38 is implemented as printed, for constant Md and J2 = 0; for Md(q), J2 use "
               "adaptive-potential-ce (certainty equivalence, docs/adaptive-general.md)")


def _theta_hat0(value, k: int):
    """``value`` as k finite floats (None stays None), or a one-line ExpressionTypeError."""
    if value is None:
        return None
    try:
        if isinstance(value, (str, bytes)):
            raise TypeError
        th0 = np.atleast_1d(np.asarray(value, dtype=float))
    except (TypeError, ValueError, OverflowError):
        th0 = np.array([np.nan])
    if th0.size != k or not np.all(np.isfinite(th0)):
        raise ExpressionTypeError(f"theta_hat0 must be {k} finite numbers, got {value!r}")
    return th0


@dataclass(frozen=True, eq=False)
class AdaptivePotential(Controller):
    """Prop. 2 controller.

    Parameters
    ----------
    design: IDA-PBC design on a model in which the uncertain potential terms are parameters.
    uncertain: names of those parameters (default ``("theta",)``).
    gamma: adaptation gain (k x k SPD, scalar allowed; the paper uses the identity).
    theta_hat0: default initial estimate (default: half the nominal value, the paper's
        "zeta = theta / 2").
    """

    design: IDAPBCDesign
    uncertain: Sequence[str] = ("theta",)
    gamma: Any = 1.0  # an SPD ndarray after __post_init__
    theta_hat0: Any = None  # None or an ndarray after __post_init__
    if TYPE_CHECKING:  # set in __post_init__; declared for mypy only, so not dataclass fields at run time
        _lp: LinearParametrisation = field(init=False, repr=False)
    key = "adaptive-potential"
    storage_name = "Hd"
    storage_label = "Hd_a (Prop. 2)"
    equations = "Prop. 2, eqs. 35-41"

    def __post_init__(self):
        require_constant_input(self.design, f"the {self.key} controller")
        require_valid_design(self.design, self.key)
        if self.key == "adaptive-potential":  # Prop. 2 has no Psi1: its refusal is scope, not an obstruction
            require_constant_md(self.design, f"the {self.key} controller", md_reason=PROP2_SCOPE,
                                j2_reason=PROP2_SCOPE)
        else:  # Prop. 3's z2 = p + Psi1 grad Vd meets the obstruction of Prop. 1's Psi1 term
            require_constant_md(self.design, f"the {self.key} controller")
        object.__setattr__(self, "uncertain", tuple(self.uncertain))
        self._set_parametrisation_and_gains()

    def _set_parametrisation_and_gains(self) -> None:
        """The linear parametrisation of ``uncertain`` (eqs. 33-34), then Gamma and theta_hat0 checked."""
        lp = linear_parametrisation(self.design, self.uncertain)
        object.__setattr__(self, "_lp", lp)
        k = len(lp.theta)
        object.__setattr__(self, "gamma", check_symmetric_pd("gamma (adaptation gain)", self.gamma, k))
        object.__setattr__(self, "theta_hat0", _theta_hat0(self.theta_hat0, k))

    @property
    def parametrisation(self) -> LinearParametrisation:
        return self._lp

    @property
    def uncertain_names(self):
        return self._lp.names

    @property
    def uncertain_symbols(self):
        return self._lp.theta

    @cached_property
    def state_symbols(self):
        return tuple(sp.Symbol(f"{t.name}_hat", real=True) for t in self._lp.theta)

    def nominal_theta(self) -> np.ndarray:
        vals = self.design.values()
        return np.array([vals[n] for n in self.uncertain_names])

    def default_xi0(self) -> np.ndarray:
        return self.theta_hat0 if self.theta_hat0 is not None else self.nominal_theta() / 2

    def default_theta_range(self):
        return [(0.2 * v, 2.0 * v) if v > 0 else (-1.0, 1.0) for v in self.nominal_theta()]

    def gain_values(self):
        return {"gamma": self.gamma.tolist()}

    @cached_property
    def _Gamma(self) -> Matrix:
        return Matrix(self.gamma.tolist())

    @cached_property
    def K(self) -> Matrix:
        """``F - Md M^-1 F_d`` (eq. 38's ``K_a F = (I - Md M^-1) F`` when F_d = F)."""
        lp, s = self._lp, self.system
        return Matrix(lp.F - self.design.Md * s.Minv * lp.Fd)

    def _hat(self, expr):
        return expr.xreplace(dict(zip(self._lp.theta, self.state_symbols)))

    def u_law(self) -> Matrix:
        # eq. 35: IDA-PBC with theta replaced by its estimate (certainty equivalence).
        return Matrix(self._hat(self.design.u))

    def xi_dot_law(self) -> Matrix:
        return Matrix(-self._Gamma * self.K.T * self.design.grad_p_Hd)

    def _field_with_laws(self, u: Matrix, xi_dot: Matrix) -> Matrix:
        return Matrix.vstack(self.system.vector_field(list(u)), xi_dot)

    def closed_loop(self) -> ClosedLoopPCH:
        d, n = self.design, self.system.n

        def storage(z):  # eq. 37 with constant Md
            zq, zp, zt = Matrix(z[:n]), Matrix(z[n:2 * n]), Matrix(z[2 * n:])
            return ((zp.T * d.Md_inv * zp)[0, 0] / 2 + (zt.T * self._Gamma.inv() * zt)[0, 0] / 2
                    + d.Vd_shifted.xreplace(dict(zip(self.system.q, zq))))

        return self._estimate_claim(storage, -d.Rd, "eq. 38")

    def _estimate_claim(self, storage: Callable[[tuple], sp.Expr], pp_block: Matrix, equation: str) -> ClosedLoopPCH:
        """Eq. 38's form in ``z = (q, p, theta_hat - theta)``: F's p-row block is ``pp_block``
        (-Rd as printed, J2 - Rd generalised) and ``storage(z)`` gives H_z."""
        s, d = self.system, self.design
        n, k = s.n, len(self._lp.theta)
        x = s.x + self.state_symbols
        theta = self._lp.theta
        z = tuple(sp.Symbol(f"z{i + 1}", real=True) for i in range(2 * n + k))
        z_map = Matrix.vstack(Matrix(s.q), Matrix(s.p), Matrix(self.state_symbols) - Matrix(theta))
        F = Matrix(sp.BlockMatrix([
            [sp.zeros(n, n), s.Minv * d.Md, sp.zeros(n, k)],
            [-d.Md * s.Minv, pp_block, self.K * self._Gamma],
            [sp.zeros(k, n), -self._Gamma * self.K.T, sp.zeros(k, k)],
        ]).as_explicit())
        blocks = (("q", tuple(range(n)), False), ("p (Rd)", tuple(range(n, 2 * n)), False),
                  ("theta", tuple(range(2 * n, 2 * n + k)), False))
        return ClosedLoopPCH(x, theta, z, z_map, storage(z), F, blocks, equation)

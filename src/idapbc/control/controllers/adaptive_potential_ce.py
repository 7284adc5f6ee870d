"""Prop. 2 generalised to Md(q), J2(q, p) and G(q): certainty-equivalence potential adaptation.

Plant (eqs. 12-13, no friction) with a potential linear in the unknown theta (eqs. 33-34,
:func:`~idapbc.control.controllers.parametrisation.linear_parametrisation`)::

    grad V = F(q) theta + grad V0(q),     grad Vd = F_d(q) theta + S(q).

When Md, J2, Kv and G do not depend on theta, the IDA-PBC law (eqs. 7-10) is affine in theta and
``u_IDA(theta_hat) - u_IDA(theta) = G^+ K (theta_hat - theta)`` with ``K = F - Md M^-1 F_d``;
``G_perp K = 0`` (the potential matching for every theta) gives ``G G^+ K = K``.  The laws (eq. 35
with theta_hat, eq. 36)::

    u           = u_IDA(q, p; theta_hat)
    theta_hat'  = -Gamma K^T Md^-1 p

close the loop, in ``(q, p, theta_tilde = theta_hat - theta)`` with
``H_z = Hd(q, p; theta) + 1/2 theta_tilde^T Gamma^-1 theta_tilde`` (eq. 37), as::

    [q', p', theta_tilde'] = [[0, M^-1 Md, 0], [-Md M^-1, J2 - Rd, K Gamma], [0, -Gamma K^T, 0]] grad H_z

so ``dH_z/dt = -(Md^-1 p)^T G Kv G^T (Md^-1 p) <= 0``.  This is eq. 38 with ``J2 - Rd`` in place of
``-Rd`` and Md(q) (docs/adaptive-general.md, "Prop. 2 with Md(q), J2, G(q)").  Stability only: theta_hat
stops wherever the motion stops exciting ``K^T Md^-1 p``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from idapbc.control.controllers.adaptive_potential import AdaptivePotential
from idapbc.control.controllers.base import ClosedLoopPCH, require_valid_design
from idapbc.core.symbolic import Matrix
from idapbc.design.ida_pbc import IDAPBCDesign
from idapbc.errors import ParametrisationError

#: Why theta must stay out of Md, J2, Kv and G (named in the refusal).
THETA_FREE_REASON = ("the certainty-equivalence error u_IDA(theta_hat) - u_IDA(theta) = G^+ K theta_tilde, "
                     "K = F - Md M^-1 F_d, needs u_IDA affine in theta, i.e. Md, J2, Kv and G free of theta")


def require_theta_free(design: IDAPBCDesign, names: Sequence[str], who: str) -> None:
    """Refuse a design whose Md, J2, Kv or G depends on an uncertain parameter (one-line error)."""
    s = design.system
    for name in names:
        if name not in s.parameter_names:
            continue  # linear_parametrisation names the unknown parameter
        t = s.symbol(name)
        if s.M.has(t):
            continue  # not a potential parameter: linear_parametrisation says so (eq. 33)
        for label, mat in (("Md", design.Md), ("J2", design.J2), ("Kv", design.Kv), ("G", s.G)):
            if mat is not None and mat.has(t):
                raise ParametrisationError(
                    f"{who} needs Md, J2, Kv and G free of the uncertain parameter ({THETA_FREE_REASON}); "
                    f"this design's {label} depends on {name}: design with {name} out of {label} or choose "
                    "another uncertain parameter")


@dataclass(frozen=True, eq=False)
class AdaptivePotentialCE(AdaptivePotential):
    """Certainty-equivalence adaptive IDA-PBC for an uncertain potential (Prop. 2, generalised).

    Parameters
    ----------
    design: a verified IDA-PBC design; Md(q), J2(q, p) and G(q) are allowed, but not their
        dependence on the uncertain parameters.
    uncertain: names of the uncertain potential parameters (in V only, V linear in them).
    gamma: adaptation gain Gamma (k x k SPD, scalar allowed).
    theta_hat0: default initial estimate (default: half the nominal value, as Prop. 2's).
    """

    design: IDAPBCDesign
    uncertain: Sequence[str] = ("theta",)
    gamma: Any = 1.0
    theta_hat0: Any = None
    key = "adaptive-potential-ce"
    storage_name = "H_z"
    storage_label = "H_z (Prop. 2, certainty equivalence)"
    equations = "Prop. 2 (eqs. 35-38) generalised to Md(q), J2(q, p), G(q) (docs/adaptive-general.md)"

    def __post_init__(self):
        require_valid_design(self.design, self.key)
        if isinstance(self.uncertain, str):
            object.__setattr__(self, "uncertain", (self.uncertain,))
        object.__setattr__(self, "uncertain", tuple(self.uncertain))
        require_theta_free(self.design, self.uncertain, f"the {self.key} controller")
        self._set_parametrisation_and_gains()

    def closed_loop(self) -> ClosedLoopPCH:
        s, d = self.system, self.design

        def storage(z):  # Hd keeps the true theta (eq. 37); Md^-1(q) is evaluated at z1 = q.
            zt = Matrix(z[2 * s.n:])
            return d.Hd.xreplace(dict(zip(s.x, z[:2 * s.n]))) + (zt.T * self._Gamma.inv() * zt)[0, 0] / 2

        return self._estimate_claim(storage, d.J2 - d.Rd, "eq. 38 generalised (J2 - Rd, Md(q))")

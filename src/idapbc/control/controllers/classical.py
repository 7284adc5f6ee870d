"""Classical IDA-PBC (eqs. 7-10) as a static state feedback with its PCH closed loop (eq. 3)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import sympy as sp

from idapbc.control.controllers.base import ClosedLoopPCH, Controller, require_valid_design
from idapbc.core.symbolic import Matrix
from idapbc.design.ida_pbc import IDAPBCDesign
from idapbc.errors import ParameterError


@dataclass(frozen=True, eq=False)
class IDAPBC(Controller):
    """``u = u_es + u_di`` (eqs. 7, 8, 10); closed loop (3) with storage Hd (eq. 4).

    The controller knows the model only: run against a plant with friction it neither
    compensates nor estimates it (§6.2, "classical IDA-PBC with friction").
    ``model_values`` overrides parameter values the controller believes, e.g.
    ``{"theta": zeta}`` for the fixed estimate zeta of §7.2.
    """

    design: IDAPBCDesign
    model_values: Mapping[str, float] | None = None
    key = "ida-pbc"
    equations = "eqs. 3-10"

    def __post_init__(self):
        mv = self.model_values
        if mv is not None and not isinstance(mv, Mapping):
            raise ParameterError(f"ida-pbc: model_values must be a mapping name -> value (e.g. {{'theta': 0.02}}), "
                                 f"got {type(mv).__name__} {mv!r:.60}")
        object.__setattr__(self, "model_values", dict(mv or {}))
        # The design must hold at the believed values, not only at the nominal ones (this also
        # validates their names and values).
        require_valid_design(self.design, "ida-pbc", self.model_values)

    def subs(self) -> dict:
        """The values the controller believes (nominal unless ``model_values`` says otherwise)."""
        return self.design.subs(self.model_values)

    def gain_values(self):
        return {"model_values": dict(self.model_values)}

    def u_law(self) -> Matrix:
        return self.design.u

    def _field_with_laws(self, u: Matrix, xi_dot: Matrix) -> Matrix:
        return self.system.vector_field(list(u))

    def closed_loop(self) -> ClosedLoopPCH:
        s, d = self.system, self.design
        n = s.n
        z = tuple(sp.Symbol(f"z{i + 1}", real=True) for i in range(2 * n))
        to_z = dict(zip(s.x, z))
        Hz = d.Hd.xreplace(to_z)
        F = Matrix(sp.BlockMatrix([[sp.zeros(n, n), s.Minv * d.Md],
                                   [-d.Md * s.Minv, d.J2 - d.Rd]]).as_explicit())
        return ClosedLoopPCH(s.x, (), z, Matrix(list(s.x)), Hz, F,
                             (("q", tuple(range(n)), False), ("p", tuple(range(n, 2 * n)), False)),
                             "eq. 3")

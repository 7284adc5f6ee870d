"""Swing-up and catch: the energy swing-up until the state enters a certified catch region, then
classical IDA-PBC, with hysteresis.

The catch controller is classical IDA-PBC (``u = u_es + u_di``, Ryalat et al. 2021, eqs. 9 and 10)
of a design whose closed loop (eq. 3) has ``dHd/dt <= 0`` (eq. 11).  The handover region must be
a certificate, not an angle window: an object with ``contains(x) -> bool`` for ``x = (q, p)`` and
the level ``c`` of a sublevel set ``{Hd <= c}`` on which the catch law's torque stays within the
bound (:func:`idapbc.analysis.basin_torque.catch_basin` computes one; the run layer passes it in,
this layer does not compute it).  On that set the saturation is inactive, Hd does not increase
and the set is invariant, so a state handed over there stays there and converges (LaSalle, with
the design's detectability).

Hysteresis: the supervisor hands over only inside the certified region and goes back to the
swing-up only when Hd exceeds ``exit_level`` (> c) or q2 leaves the design's local domain; a
disturbance that pushes the state slightly out of the certified set therefore does not make
the two laws chatter.  Every switch is recorded with its time and state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import sympy as sp

from idapbc.control.controllers.classical import IDAPBC
from idapbc.control.swingup import EnergySwingUp
from idapbc.errors import ParameterError

SWING_UP = "swing-up"
CATCH = "catch"
#: Default hysteresis: leave the catch only above this multiple of the certified level.
EXIT_FACTOR = 2.0


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class Switch:
    """One change of mode: time, the new mode, the state (q, qd) in the model's convention (q = 0
    upright, angles wrapped), its momentum p = M(q) qd and Hd there."""

    t: float
    mode: str
    q: tuple
    qd: tuple
    p: tuple
    hd: float

    def to_dict(self) -> dict:
        return {"t": self.t, "mode": self.mode, "q": list(self.q), "qd": list(self.qd), "p": list(self.p),
                "hd": self.hd}


@dataclass
class Supervisor:
    """``u = supervisor(q, qd, t)``: swing-up until ``region.contains((q, p))``, then IDA-PBC.

    ``catch``: the IDA-PBC controller whose storage Hd defines the region; ``region``: the certified
    set (module docstring), with ``certified`` true and the level ``c``; ``exit_level``: Hd above
    which the catch gives the state back to the swing-up (default EXIT_FACTOR * c).
    ``backend`` is passed to :meth:`IDAPBC.numeric`.
    """

    swing: EnergySwingUp
    catch: IDAPBC
    region: Any  # a certified region: .c (the level) and .contains(x)
    exit_level: float | None = None
    backend: str = "auto"
    mode: str = SWING_UP
    switches: list = field(default_factory=list)

    def __post_init__(self):
        if not isinstance(self.swing, EnergySwingUp):
            raise ParameterError(f"supervisor: swing must be an EnergySwingUp, got {type(self.swing).__name__}")
        if not isinstance(self.catch, IDAPBC):
            raise ParameterError(f"supervisor: catch must be classical IDA-PBC (IDAPBC), got {type(self.catch).__name__}")
        if not getattr(self.region, "certified", False) or not callable(getattr(self.region, "contains", None)):
            raise ParameterError("supervisor: region must be a certified catch region (with contains(x) and level c)")
        c = float(self.region.c)
        if self.exit_level is None:
            self.exit_level = EXIT_FACTOR * c
        if not (math.isfinite(self.exit_level) and self.exit_level >= c):
            raise ParameterError(f"supervisor: exit_level must be at least the certified level {c:g}, "
                                 f"got {self.exit_level!r}")
        self._law = self.catch.numeric(self.backend)
        s = self.catch.system
        self._hd = sp.lambdify(s.x, self.catch.numeric_storage(), "math", cse=True)
        self._xi = np.zeros(0)
        lim = getattr(self.catch.design, "local_limit", None)
        self._q2_limit = float(lim()) if callable(lim) else math.inf

    @property
    def level(self) -> float:
        return float(self.region.c)

    def reset(self) -> None:
        """Back to the swing-up with no recorded switches (a new run)."""
        self.mode = SWING_UP
        self.switches = []
        self.swing.reset()

    def momentum(self, q, qd) -> np.ndarray:
        return np.asarray(self._law.momentum(np.asarray(q, float), np.asarray(qd, float)), float)

    def storage(self, q, p) -> float:
        """Hd(q, p) of the catch design (0 at the target)."""
        return float(self._hd(*q, *p))

    def __call__(self, q, qd, t: float) -> float:
        q = (_wrap(float(q[0])), _wrap(float(q[1])))
        qd = (float(qd[0]), float(qd[1]))
        if self.mode == SWING_UP:
            p = self.momentum(q, qd)
            if self.region.contains(np.concatenate([q, p])):
                self._switch(t, CATCH, q, qd, p)
        else:
            p = self.momentum(q, qd)
            hd = self.storage(q, p)
            if not (hd <= float(self.exit_level or 0.0) and abs(q[1]) < self._q2_limit):
                self._switch(t, SWING_UP, q, qd, p, hd)
        if self.mode == CATCH:
            u, _ = self._law(np.asarray(q), p, self._xi)
            return float(np.asarray(u).ravel()[0])
        return float(self.swing(q, qd))

    def _switch(self, t, mode, q, qd, p, hd=None) -> None:
        hd = self.storage(q, p) if hd is None else hd
        self.switches.append(Switch(float(t), mode, tuple(q), tuple(qd), tuple(map(float, p)), float(hd)))
        self.mode = mode
        if mode == SWING_UP:
            self.swing.reset()

    @property
    def first_catch(self) -> Switch | None:
        """The first handover to the catch (None if there was none)."""
        return next((s for s in self.switches if s.mode == CATCH), None)

"""Outcome codes and the result base shared by :class:`~idapbc.Solution` and :class:`~idapbc.BatchSolution`.

:class:`Status` is an ``IntEnum`` (modelled on ``diffrax.RESULTS``): the integer is the code
stored in batch arrays and sweep chunks, :attr:`Status.label` the string printed in JSON and
reports (unchanged from the earlier string enum), and every code carries its advice.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Any

import numpy as np

from idapbc.core.fileio import jsonable

#: Implicit solvers for stiff problems (the advice suggests one when another ran out of steps).
STIFF_SOLVERS = ("kvaerno5",)

#: The paper's name of each controller's storage function: H_z for the controllers whose storage
#: includes the estimate error (Prop. 1, eq. 22; Prop. 3, eq. 44; the certainty-equivalence laws'
#: Hd + theta_tilde^T Gamma^-1 theta_tilde / 2), Hd (eq. 4; Prop. 2) otherwise.
class Status(enum.IntEnum):
    """Outcome of one simulation: ``int(status)`` is its code, ``status.label`` its name in JSON."""

    SUCCESS = 0
    MAX_STEPS = 1
    DIVERGED = 2
    NONFINITE = 3
    STEP_SIZE = 4
    SOLVER_FAILURE = 5

    @property
    def label(self) -> str:
        return _INFO[self][0]

    @property
    def advice_template(self) -> str:
        return _INFO[self][1]

    def __str__(self) -> str:
        return self.label

    def __format__(self, spec: str) -> str:
        return format(self.label, spec)

    @classmethod
    def _missing_(cls, value):
        # Status("success") keeps working for code written against the string enum.
        for member in cls:
            if member.label == value:
                return member
        return None

    @property
    def success(self) -> bool:
        return self is Status.SUCCESS

    def advice(self, t: float, options: Any, worst: str = "") -> str:
        """The one-line message for a run that ended with this status at time ``t``."""
        stiff = "" if options.solver in STIFF_SOLVERS else " or a stiff solver (solver='kvaerno5')"
        return self.advice_template.format(t=t, max_steps=options.max_steps, stiff=stiff, worst=worst,
                                           divergence=options.divergence)


#: Label (the JSON string) and advice template of every code.
_INFO = {
    Status.SUCCESS: ("success", "integration completed"),
    Status.MAX_STEPS: ("max_steps", "stopped at t = {t:.6g}: the solver reached max_steps = {max_steps}; "
                                    "increase max_steps, loosen rtol/atol{stiff}"),
    Status.DIVERGED: ("diverged", "stopped at t = {t:.6g}: |{worst}| exceeded {divergence:g}; the closed loop "
                                  "diverges from this initial condition (check gains, friction and the "
                                  "estimate's initial value)"),
    Status.NONFINITE: ("nonfinite", "stopped at t = {t:.6g}: the state or the vector field became NaN/inf "
                                    "({worst}); the control law is singular there or the closed loop blew up"),
    Status.STEP_SIZE: ("step_size_collapse", "stopped at t = {t:.6g}: the step size collapsed; try "
                                             "solver='kvaerno5' or looser tolerances"),
    Status.SOLVER_FAILURE: ("solver_failure", "stopped at t = {t:.6g}: the solver failed"),
}


def decode(code, y_end, rhs_end) -> np.ndarray:
    """Refine raw integration codes: a divergence event with a non-finite end state, or a step
    budget exhausted at a non-finite field, is :attr:`Status.NONFINITE` (works on one or many runs)."""
    code = np.array(code, dtype=np.int64, copy=True)
    bad_end = ~np.all(np.isfinite(y_end), axis=-1)
    bad_rhs = ~np.all(np.isfinite(rhs_end), axis=-1)
    code[(code == Status.DIVERGED) & bad_end] = Status.NONFINITE
    code[(code == Status.MAX_STEPS) & bad_rhs] = Status.NONFINITE
    return code


def input_metrics(t, u, u_max=None) -> dict[str, Any]:
    """Input metrics of sampled inputs ``u`` (time on axis -2, inputs on -1):

    * ``peak_abs_u``: ``max |u_i|`` over samples and inputs;
    * ``rms_u``: ``sqrt(int |u|^2 dt / (t1 - t0))`` (trapezoidal, |u| the Euclidean norm);
    * ``saturated_fraction``: fraction of samples at which some input sits at its limit
      (``|u_i| >= u_max_i``; 0 without limits), the samples being equally spaced in time;
    * ``u_max``: the limits (``None``: unlimited).

    NaN samples (after a failure) are left out; a run with none left gives NaN.
    """
    t = np.asarray(t, dtype=float)
    u = np.asarray(u, dtype=float)
    ok = np.all(np.isfinite(u), axis=-1)
    if u.ndim != 2:
        raise ValueError("input_metrics takes one trajectory (u of shape (T, m))")
    if not ok.any():
        return {"peak_abs_u": float("nan"), "rms_u": float("nan"), "saturated_fraction": float("nan"),
                "u_max": None if u_max is None else list(u_max)}
    tt, uu = t[ok], u[ok]
    sq = np.sum(uu ** 2, axis=-1)
    span = tt[-1] - tt[0]
    trap = getattr(np, "trapezoid", None) or np.trapz  # type: ignore[attr-defined]  # numpy < 2 names it trapz
    rms = float(np.sqrt(trap(sq, tt) / span)) if span > 0 else float(np.sqrt(sq[0]))
    if u_max is None:
        sat = 0.0
    else:
        lim = np.asarray(u_max, dtype=float)
        # the clip returns the limit exactly; the margin covers the last bit of rounding
        sat = float(np.mean(np.any(np.abs(uu) >= lim * (1 - 1e-12), axis=-1)))
    return {"peak_abs_u": float(np.max(np.abs(uu))), "rms_u": rms, "saturated_fraction": sat,
            "u_max": None if u_max is None else list(u_max)}


def worst_component(y_end: np.ndarray, names) -> str:
    """Name of the largest (or first non-finite) component of an end state, for the advice."""
    mags = np.where(np.isfinite(y_end), np.abs(y_end), np.inf)
    return names[int(np.argmax(mags))]


@dataclass(frozen=True, kw_only=True)
class Result:
    """What single and batched runs share: samples ``t``, states ``y = (q, p, xi)`` (time on
    axis -2), inputs ``u``, energies ``H`` (eq. 2) and ``Hd`` (the controller's storage), names
    and the options that ran.  Rows after a failure are NaN."""

    t: np.ndarray
    y: np.ndarray
    u: np.ndarray
    H: np.ndarray
    Hd: np.ndarray
    coordinate_names: tuple
    momentum_names: tuple
    state_names: tuple
    system: str
    controller: str
    options: Any
    u_max: tuple | None = None  # the plant's torque limits (None: unlimited)
    #: What ``Hd`` holds: the controller class's ``storage_name``, "Hd" (eq. 4) or "H_z" (Props. 1, 3).
    storage_name: str = "Hd"

    @property
    def n(self) -> int:
        return len(self.coordinate_names)

    @property
    def q(self) -> np.ndarray:
        return self.y[..., :self.n]

    @property
    def p(self) -> np.ndarray:
        return self.y[..., self.n:2 * self.n]

    @property
    def xi(self) -> np.ndarray:
        return self.y[..., 2 * self.n:]

    @property
    def x(self) -> np.ndarray:
        """State samples (q, p, xi), one row per time."""
        return self.y

    @property
    def columns(self) -> list[str]:
        return list(self.coordinate_names + self.momentum_names + self.state_names)

    def _options_dict(self) -> dict:
        o = self.options
        return {"solver": o.solver, "rtol": o.rtol, "atol": o.atol, "max_steps": o.max_steps}

    def input_metrics(self) -> dict[str, Any]:
        """Peak |u|, RMS u and the fraction of time saturated (see :func:`input_metrics`)."""
        return input_metrics(self.t, self.u, self.u_max)

    def _common_dict(self) -> dict[str, Any]:
        # "storage" holds Hd or H_z, named by "storage_name"; "Hd" stays as a
        # deprecated alias only where it does hold Hd.
        out = {"system": self.system, "controller": self.controller, "columns": self.columns,
               "t": self.t, "x": self.y, "u": self.u, "storage": self.Hd, "storage_name": self.storage_name,
               "H": self.H, "options": self._options_dict()}
        if self.storage_name == "Hd":
            out["Hd"] = self.Hd
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (NaN and inf become ``None``)."""
        return jsonable(self._common_dict())

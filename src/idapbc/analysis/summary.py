"""One summary of one run, whatever produced it: the outcome verdict and the certificate monitor.

:func:`summarise` classifies the trajectory (:func:`idapbc.analysis.outcome.classify`), linearises the
closed loop where the verdict needs a time constant or a stability check, and reports the certificate
monitor (measured dH/dt against the claimed dissipation, docs/outcomes.md).  What differs between the
engines' paths is only *where* the linearisation and the monitor's series come from; an
:class:`Evaluator` supplies them: :class:`TracedEvaluator` from the controller and plant (SymPy and JAX),
and the warm plans of :mod:`idapbc.runs.c_plan` and :mod:`idapbc.runs.jax_plan` from what they stored.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from idapbc.core import defaults


class Evaluator(Protocol):
    """What :func:`summarise` needs of a run besides its :class:`idapbc.Solution`."""

    q_e: tuple
    angles: tuple
    design: Any  # the design (or a stand-in that realises it on demand) for the rest-point analysis

    def equilibrium_eigs(self, sol) -> Any:
        """Eigenvalues at q_e of a classical loop whose run converged (None: not applicable or already
        applied by :func:`classify` through the design's plan)."""

    def eigenvalues_at_end(self, sol) -> Any:
        """Eigenvalues of the closed loop linearised at the equilibrium the run ended near (at the final
        estimate for an adaptive controller); None where there is none."""

    def certificate(self, sol) -> dict:
        """The certificate monitor's report without its per-sample series."""


def summarise(sol, evaluator: Evaluator, *, tol: float = defaults.CONVERGENCE_TOL) -> dict:
    """``{"outcome": ..., "certificate": ..., "text": ...}`` of one run (the CLI's verdict block).

    A converged run of a classical loop is checked against its linearisation (an unstable
    equilibrium is never converged); a run that did not settle or oscillates gets the slowest time
    constant of the loop linearised where it ended.
    """
    from idapbc.analysis.outcome import classify

    def verdict(eigs=None):
        return classify(sol.t, sol.x, sol.Hd, evaluator.q_e, evaluator.angles, status=sol.status,
                        design=evaluator.design, tol=tol, jacobian_eigs=eigs)

    out = verdict()
    if out.verdict == "converged" and np.asarray(sol.xi).shape[1] == 0:
        eigs = evaluator.equilibrium_eigs(sol)
        if eigs is not None:
            out = verdict(eigs)
    if out.verdict in ("not_settled", "oscillating"):
        try:
            eigs = evaluator.eigenvalues_at_end(sol)
        except Exception:  # noqa: BLE001 - the equilibrium may not exist for this plant: no time constant
            eigs = None
        out = verdict(eigs)
    try:
        cert = evaluator.certificate(sol)
    except Exception as exc:  # noqa: BLE001 - the monitor needs finite samples and the claim's symbols
        cert = {"certificate_holds": None, "message": f"monitor unavailable: {exc}"}
    return {"outcome": out.to_dict(), "certificate": cert, "text": out.format()}


def run_summary(solution, controller, plant=None, *, tol: float = defaults.CONVERGENCE_TOL) -> dict:
    """:func:`summarise` of a run with its controller at hand (the traced evaluator: the verdict of
    :func:`idapbc.analysis.outcome.outcome_for`, the certificate monitor without its per-sample series)."""
    return summarise(solution, TracedEvaluator(controller, plant, solution), tol=tol)


class TracedEvaluator:
    """The evaluator of a run with its controller and plant at hand (the traced JAX path, the
    library's :func:`idapbc.simulate`)."""

    def __init__(self, controller, plant, solution):
        from idapbc.analysis.outcome import plant_of_run

        if plant is None:
            plant = plant_of_run(solution, controller)
        self.controller, self.plant = controller, plant
        self.design = controller.design
        self.q_e = tuple(self.design.q_e)
        self.angles = tuple(self.design.system.angles)

    def equilibrium_eigs(self, sol):
        from idapbc.analysis.outcome_evidence import equilibrium_eigs

        return equilibrium_eigs(self.controller, self.plant)

    def eigenvalues_at_end(self, sol):
        from idapbc.analysis.robustness import linearise

        xi_end = sol.xi[-1] if sol.xi.shape[1] else None  # any estimate at rest is an equilibrium
        return linearise(self.controller, self.plant, xi_e=xi_end)["eigenvalues"]

    def certificate(self, sol) -> dict:
        from idapbc.analysis.monitor import monitor_solution

        return monitor_solution(sol, self.controller, self.plant, series=False)

"""Default numerical settings, in one place.

Every default tolerance, sample count and threshold of the library, the CLI and the reports is
read from here, so that what a report prints is what ran.  Change a value here, not at a call site.
"""

from __future__ import annotations

#: ODE solver (diffrax name) and its tolerances (simulate, the batch, sweeps, experiments).
SOLVER = "tsit5"
RTOL = 1e-8
ATOL = 1e-10
#: Most accepted solver steps per trajectory before the run is stopped (status max_steps).
MAX_STEPS = 200_000
#: A trajectory stops as diverged once any |state| exceeds this.
DIVERGENCE = 1e6
#: Output samples per trajectory.
SAMPLES = 201

#: Sampled states for the numerical part of design verification and certification.
VERIFY_SAMPLES = 200
CERTIFY_SAMPLES = 100
#: Tolerance on numerical matching / certification residuals (relative to the terms' size).
RESIDUAL_TOL = 1e-9

#: Convergence: |q(t1) - q_e| (angles wrapped) and |p(t1)| both below this.
CONVERGENCE_TOL = 1e-2
#: The paper experiments' convergence band at their figures' horizon (t1 = 20 s for the Acrobot,
#: where |q - q_e| is still 0.03-0.04 rad while it is ~1e-8 at 100 s): a separate, documented
#: definition, printed in their reports; CONVERGENCE_TOL there would call every Acrobot case
#: unconverged at 20 s.
EXPERIMENT_CONVERGENCE_TOL = 0.05
#: Settling band on |q - q_e| for settling times.
SETTLING_BAND = 0.05
#: Relative band (of the initial error) for the experiments' settling times.
SETTLING_BAND_FRACTION = 0.02

#: Default random seed of samplers (verification points, sweeps).
SEED = 0


def solver_dict() -> dict:
    """The default solver settings as a plain dict (for reports and metadata)."""
    return {"solver": SOLVER, "rtol": RTOL, "atol": ATOL, "max_steps": MAX_STEPS, "divergence": DIVERGENCE}

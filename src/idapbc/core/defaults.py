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
#: First step size of the adaptive solvers (passed to diffrax as ``dt0``; the C engine uses
#: the same), so both take the same steps without relying on diffrax's own choice.
DT0 = 0.01
#: Output samples per trajectory.
SAMPLES = 201

#: Sampled states for the numerical part of design verification and certification.
VERIFY_SAMPLES = 200
CERTIFY_SAMPLES = 100
#: Tolerance on numerical matching / certification residuals (relative to the terms' size).
RESIDUAL_TOL = 1e-9

#: Convergence: |q(t1) - q_e| (angles wrapped) and |p(t1)| both below this.
CONVERGENCE_TOL = 1e-2
#: Settling band on |q - q_e| for settling times.
SETTLING_BAND = 0.05
#: Relative band (of the initial error) for the experiments' settling times.
SETTLING_BAND_FRACTION = 0.02

#: Default random seed of samplers (verification points, sweeps).
SEED = 0


def solver_dict() -> dict:
    """The default solver settings as a plain dict (for reports and metadata)."""
    return {"solver": SOLVER, "rtol": RTOL, "atol": ATOL, "max_steps": MAX_STEPS, "divergence": DIVERGENCE}

#: Budget of one symbolic zero test (zerotest.simplify_residual).  SymPy cannot be cancelled and
#: a signal.alarm timeout works only in the main thread, so the budget is enforced without
#: threads or signals: an expression with more than SYMBOLIC_MAX_OPS operations (sympy.count_ops)
#: is not expanded at all, and the elapsed time is checked between the steps of the reduction
#: (each polynomial product, the reduction modulo sin^2 + cos^2 = 1, the final simplify); a
#: single step runs to its end.  Either way the test falls back to the numeric certificate below,
#: reported as "not proven".  Override per call (simplify_residual(max_ops=..., timeout_s=...)) or here.
SYMBOLIC_MAX_OPS = 5_000
SYMBOLIC_TIMEOUT_S = 10.0
#: Numeric certificate of a zero test: random points (coordinates in [-pi, pi], positive
#: symbols in [0.5, 2], other symbols in [-2, 2]), evaluated with 30 significant digits, and the
#: relative tolerance |residual| <= ZERO_CERT_TOL * max(1, size of its terms).
ZERO_CERT_POINTS = 24
ZERO_CERT_TOL = 1e-12
#: trigsimp/factor of det M (for M^-1) only below this many operations: trigsimp of the determinant
#: of a dense 4x4 trigonometric M took 47 s, the unsimplified determinant is exact and cheap.
SYMBOLIC_SIMPLIFY_OPS = 150
#: Largest n for which a q-dependent, dense (more than 2n non-zero off-diagonal entries) M is
#: inverted symbolically: the adjugate took 0.2 s at n = 4, 1.9 s at n = 5 and 12 s at n = 6.
SYMBOLIC_MAX_DENSE_N = 6
#: Budget of the cheap proof of positive definiteness (systems.definiteness: leading minors as
#: trigonometric polynomials bounded through |sin|, |cos| <= 1), checked between the steps of the
#: expansion; past it, or past SYMBOLIC_MAX_OPS terms, the dense search decides (not a proof).
#: ``cos(q1 - 0.7)**1000`` in M used to expand for minutes here.
DEFINITENESS_PROOF_TIMEOUT_S = 2.0
#: Largest expression (sympy.count_ops) printed as text or LaTeX in reports (symbolic.printable);
#: larger ones are named by their size.
PRINT_MAX_OPS = 20_000

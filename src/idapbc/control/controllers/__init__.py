"""Controllers: classical IDA-PBC and the adaptive variants of Props. 1-3, registered by key.

Each registration names the class by ``"module:Class"`` (imported when first built) and
declares its gains (:class:`idapbc.core.registry.Gain`).  Adding a controller is one module plus one
``register_controller(...)`` line here (docs/extending.md); the estimators of
:mod:`idapbc.control.estimation` register the same way (``register_estimator``).
"""

from __future__ import annotations

import importlib
from typing import Any

from idapbc.core.registry import Gain, register_controller, register_estimator
from idapbc.core.registry import controller as _entry
from idapbc.core.registry import controllers as _controllers

_GAMMA = Gain("gamma", "matrix", 1.0, "adaptation gain Gamma (a number or a row-major matrix)", "spd")
_PSI1 = Gain("psi1_gain", "matrix", None, "K1 of Psi1 = G K1 G^T M^-1 (default 0)", "psd", flag="psi1")
_PSI1_EXPLICIT = Gain("psi1", "matrix", None, "an explicit Psi1 matrix (n x n) instead of K1", "G_perp Psi1 = 0",
                      cli=False)
_UNCERTAIN = Gain("uncertain", "names", ("theta",), "names of the uncertain potential parameters (from the system)",
                  cli=False)

register_controller("ida-pbc", "idapbc.control.controllers.classical:IDAPBC", gains=(
    Gain("model_values", "mapping", None, "parameter values the controller believes, NAME=VALUE "
         "(e.g. theta=0.02385; default: nominal)", flag="believe"),), doc="classical IDA-PBC (eqs. 3-10)")
register_controller("adaptive-friction", "idapbc.control.controllers.adaptive_friction:AdaptiveFriction",
                    gains=(_GAMMA, _PSI1, _PSI1_EXPLICIT), doc="adaptive friction estimation (Prop. 1)")
register_controller("adaptive-potential", "idapbc.control.controllers.adaptive_potential:AdaptivePotential", gains=(
    _UNCERTAIN, _GAMMA, Gain("theta_hat0", "floats", None, "initial estimate (default: half the nominal value)",
                             cli=False)), doc="adaptive potential estimation (Prop. 2)")
register_controller("adaptive-potential-st", "idapbc.control.controllers.adaptive_potential_st:AdaptivePotentialST", gains=(
    _UNCERTAIN, _GAMMA, Gain("theta_hat0", "floats", None, "initial estimate (default: half the nominal value)",
                             cli=False), _PSI1, _PSI1_EXPLICIT,
    Gain("psi2_gain", "matrix", None, "Xi2 of Psi2 = G Xi2 (Prop. 3; default 0)", flag="psi2")),
    doc="adaptive potential estimation with state transformation (Prop. 3)")
register_controller("adaptive-friction-ce", "idapbc.control.controllers.adaptive_friction_ce:AdaptiveFrictionCE",
                    gains=(_GAMMA,), doc="certainty-equivalence friction estimation: Prop. 1 with Psi1 = 0 for "
                    "Md(q), J2(q, p), G(q) (docs/adaptive-general.md)")
register_controller("adaptive-potential-ce", "idapbc.control.controllers.adaptive_potential_ce:AdaptivePotentialCE", gains=(
    _UNCERTAIN, _GAMMA, Gain("theta_hat0", "floats", None, "initial estimate (default: half the nominal value)",
                             cli=False)), doc="certainty-equivalence potential estimation: Prop. 2 for Md(q), "
                    "J2(q, p), G(q) (docs/adaptive-general.md)")

# Estimators of idapbc.control.estimation (docs/estimation.md), driving the adaptive controllers above.
# Each registration is the estimator's one schema (idapbc.control.controllers.estimated_gains reads it);
# flags carry "est-" because --gamma is the paper's adaptation gain.  A new estimator: docs/extending.md.
_ESTIMATED_BASES = ("adaptive-friction", "adaptive-potential", "adaptive-potential-st")
_EST = "idapbc.control.estimation.estimators:"
_EST_COMMON = (
    Gain("eps", "float", 1e-6, "regressor normalisation floor: m^2 = eps + |Phi_f|^2 (below it: no excitation)",
         "positive", flag="est-eps"),
    Gain("lam", "float", 5.0, "bandwidth lambda [rad/s] of the filters lambda/(s + lambda) of q, p, u",
         "positive", flag="est-lambda"),
    Gain("filter_order", "int", 1, "order k of the filters (lambda/(s + lambda))^k; k >= 2 keeps the measured p "
         "out of y (only its filters enter): less p noise in the regression (docs/estimation.md §2.1)",
         "integer in 1..4", flag="est-filter-order"),
    Gain("q_momentum", "bool", False, "take the momentum in y from the measured q (p = d/dt (M q)) instead of the "
         "measured p: no p noise (constant M, p-free regression, --est-filter-order >= 2)",
         "constant M only", flag="est-q-momentum"),
    Gain("gamma", "float", 1.0, "estimator gain (rate of the normalised error dynamics)", "positive",
         flag="est-gamma"),
    Gain("composite_gain", "float", 1.0, "k of the composite update (--estimator-mode composite)",
         "nonnegative", flag="est-composite-gain"),
    Gain("noise", "object", None, "measurement noise on the estimator's q, p (a NoiseModel; Python only: the "
         "command line gives it as --est-noise-q/-p/-seed)", "NoiseModel or None", cli=False),
    Gain("noise_q", "float", None, "RMS [rad] of band-limited (5-50 rad/s) noise on the estimator's measured q "
         "(estimator inputs only; docs/estimation.md §6)", "nonnegative", flag="est-noise-q"),
    Gain("noise_p", "float", None, "RMS of band-limited (5-50 rad/s) noise on the estimator's measured p",
         "nonnegative", flag="est-noise-p"),
    Gain("noise_seed", "int", None, "seed of the estimator's measurement noise (default 0)", "integer >= 0",
         flag="est-noise-seed"),
)
register_estimator("gradient", _EST + "GradientEstimator", gains=_EST_COMMON, controllers=_ESTIMATED_BASES,
                   doc="normalised gradient on the filtered regression (the paper's kind; needs persistent excitation)")
register_estimator("drem", _EST + "DREMEstimator", gains=_EST_COMMON + (
    Gain("a", "float", 1.0, "forgetting rate of Kreisselmeier's extension Phi_e' = -a Phi_e + phi phi^T",
         "positive", flag="est-a"),
    Gain("mu", "float", 0.05, "finite-time DREM: use theta_FT once w <= 1 - mu", "in (0, 1)", flag="est-mu"),
    Gain("finite_time", "bool", None, "drive the controller with the finite-time estimate (default: on in ce "
         "mode, off in composite)", "ce mode only", flag="est-finite-time"),
), controllers=_ESTIMATED_BASES, doc="DREM: Kreisselmeier extension, adjugate mixing, decoupled (finite-time) updates")
register_estimator("concurrent", _EST + "ConcurrentEstimator", gains=_EST_COMMON + (
    Gain("stack_size", "int", 20, "recorded points kept (lambda_min-maximising rule)", "integer >= unknowns",
         flag="est-stack-size"),
    Gain("record_every", "float", 0.1, "stack sampling period [s] (a sampled memory: simulate only, not sweep)",
         "positive", flag="est-record-every"),
), controllers=_ESTIMATED_BASES, doc="concurrent learning with a recorded-data stack")

#: Classes importable from this package (loaded on first access).
_CLASSES = {"Controller": ".base", "ClosedLoopPCH": ".base", "IDAPBC": ".classical",
            "AdaptiveFriction": ".adaptive_friction", "AdaptiveFrictionCE": ".adaptive_friction_ce",
            "AdaptivePotential": ".adaptive_potential", "AdaptivePotentialCE": ".adaptive_potential_ce",
            "AdaptivePotentialST": ".adaptive_potential_st"}


def __getattr__(name: str) -> Any:
    if name in _CLASSES:
        return getattr(importlib.import_module(_CLASSES[name], __name__), name)
    if name == "CONTROLLERS":  # the registered classes by key (built on access)
        return {k: e.cls for k, e in _controllers().items()}
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def controller_options(name: str) -> list[str]:
    """Names of the options controller ``name`` takes (its registered gains)."""
    return [g.name for g in _entry(name).gains]


def make_controller(name: str, design, **options: Any):
    """Build the controller ``name`` on ``design``; ``None`` options are dropped.

    Unknown names or options raise :class:`GainError` listing what is accepted; values are
    checked against the registered gain types.
    """
    entry = _entry(name)
    options = {k: v for k, v in options.items() if v is not None}
    allowed = {g.name: g for g in entry.gains}
    bad = sorted(set(options) - set(allowed))
    if bad:
        from idapbc.errors import GainError

        raise GainError(f"controller {name!r} does not take option(s) {', '.join(bad)}; it takes "
                        f"{', '.join(allowed) or 'no options'}")
    return entry.cls(design, **options)


__all__ = ["Controller", "ClosedLoopPCH", "IDAPBC", "AdaptiveFriction", "AdaptiveFrictionCE", "AdaptivePotential",
           "AdaptivePotentialCE", "AdaptivePotentialST", "make_controller", "controller_options"]

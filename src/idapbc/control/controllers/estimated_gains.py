"""The gain schema of the estimator-driven controllers and their construction from gains.

:data:`ESTIMATOR_GAINS` lists, per estimator and for the controller, every gain with its type,
default, constraint and meaning (the registry's schema in :mod:`idapbc.control.controllers` mirrors
it); :func:`make_estimated_controller` validates gains against it (and turns the command line's
flat ``noise_q``/``noise_p``/``noise_seed`` into a :class:`NoiseModel`), and :func:`build_estimated`
maps a scenario's base-controller and estimator gains onto an
:class:`~idapbc.control.controllers.estimated.EstimatedController`.
"""

from __future__ import annotations

import numpy as np

from idapbc.control.controllers.estimated import BASES, MODES, EstimatedController
from idapbc.control.estimation.estimators import ESTIMATORS
from idapbc.control.estimation.noise import NoiseModel
from idapbc.errors import GainError

# ---------------------------------------------------------------------- registration
_COMMON = {
    "eps": (float, 1e-6, "> 0 or None", "normalisation floor: m^2 = eps + |Phi_f|^2; |Phi_f|^2 << eps is no excitation"),
    "lam": (float, 5.0, "> 0", "bandwidth lambda [rad/s] of the filters lambda/(s + lambda) of q, p, u"),
    "q_momentum": (bool, False, "constant M, p-free regression, filter_order >= 2",
                   "take the momentum in y from the measured q (p = d/dt (M q)) instead of the measured p"),
    "filter_order": (int, 1, "integer in 1..4", "order k of the filters (lambda/(s + lambda))^k; k >= 2 keeps the "
                     "measured p out of y (only its filters enter): less p noise in the regression"),
    "gamma": (float, 1.0, "> 0", "estimator gain (rate of the normalised error dynamics)"),
    "noise": (NoiseModel, None, "NoiseModel or None", "measurement noise on the estimator's q, p (Python only)"),
    # the command line's spelling of a NoiseModel (registry gains --est-noise-q/-p/-seed)
    "noise_q": (float, None, ">= 0", "RMS [rad] of band-limited (5-50 rad/s) noise on the estimator's measured q"),
    "noise_p": (float, None, ">= 0", "RMS of band-limited (5-50 rad/s) noise on the estimator's measured p"),
    "noise_seed": (int, None, "integer >= 0", "seed of that noise (default 0)"),
}

#: Gains of each estimator: ``{name: {gain: (type, default, constraint, doc)}}``, plus the
#: controller-level gains under ``"controller"``.
ESTIMATOR_GAINS: dict = {
    "gradient": dict(_COMMON),
    "drem": dict(_COMMON) | {
        "a": (float, 1.0, "> 0", "forgetting rate of Kreisselmeier's extension Phi_e' = -a Phi_e + phi phi^T"),
        "mu": (float, 0.05, "in (0, 1)", "finite-time DREM: use theta_FT once w <= 1 - mu"),
        "finite_time": (bool, None, "CE mode only", "drive the CE controller with the finite-time estimate "
                        "(default: on for CE, off for composite)"),
    },
    "concurrent": dict(_COMMON) | {
        "stack_size": (int, 20, ">= number of unknowns", "recorded points kept (lambda_min-maximising rule)"),
        "record_every": (float, 0.1, "> 0", "stack sampling period [s] (idapbc.sim.stack.simulate_with_stack)"),
    },
    "controller": {
        "composite_gain": (float, 1.0, ">= 0", "k of the composite update (composite mode)"),
        "adaptation_gain": (float, 1.0, "SPD", "the paper's Gamma of Props. 1-3"),
        "psi1_gain": (float, None, ">= 0", "K1 of Psi1 = G K1 G^T M^-1 (Props. 1, 3)"),
        "uncertain": (tuple, ("theta",), "potential parameter names", "unknown potential parameters (Props. 2, 3)"),
        "theta_hat0": (float, None, "finite", "initial estimate (friction 0; potential half the nominal value)"),
    },
}


def make_estimated_controller(kind: str, base_controller_key: str, design, estimator: str = "drem",
                              **gains) -> EstimatedController:
    """Build an :class:`EstimatedController`: ``kind`` is ``ce`` (certainty equivalence) or
    ``composite``; ``base_controller_key`` one of :data:`BASES`; ``gains`` from
    :data:`ESTIMATOR_GAINS` (``None`` values are dropped).  Unknown names raise :class:`GainError`."""
    if estimator not in ESTIMATORS:
        raise GainError(f"unknown estimator {estimator!r}; choose one of {', '.join(ESTIMATORS)}")
    if kind not in MODES:
        raise GainError(f"unknown kind {kind!r}; choose 'ce' (certainty equivalence) or 'composite'")
    if base_controller_key not in BASES:
        raise GainError(f"no estimator-driven version of {base_controller_key!r}; choose one of {', '.join(BASES)}")
    allowed = set(ESTIMATOR_GAINS[estimator]) | set(ESTIMATOR_GAINS["controller"])
    gains = {k: v for k, v in gains.items() if v is not None}
    bad = sorted(set(gains) - allowed)
    if bad:
        raise GainError(f"the {estimator} estimator does not take {', '.join(bad)}; it takes {', '.join(sorted(allowed))}")
    noise = _noise_from_gains(gains)
    if noise is not None:
        gains["noise"] = noise
    return EstimatedController(design, base=base_controller_key, mode=kind, estimator=estimator, **gains)


def _noise_from_gains(gains: dict) -> NoiseModel | None:
    """Pop ``noise_q``, ``noise_p``, ``noise_seed`` (the CLI's flat form) and return their
    :class:`NoiseModel` (None when both RMS values are 0 or absent)."""
    flat = {k: gains.pop(k) for k in ("noise_q", "noise_p", "noise_seed") if k in gains}
    if not flat:
        return None
    if "noise" in gains:
        raise GainError("give the noise either as noise=NoiseModel(...) or as noise_q/noise_p/noise_seed, not both")
    vals = {}
    for k in ("noise_q", "noise_p"):
        v = flat.get(k, 0.0)
        try:
            v = float(v)
        except (TypeError, ValueError):
            raise GainError(f"{k} (noise RMS) must be a number >= 0, got {flat[k]!r}") from None
        if not (np.isfinite(v) and v >= 0):
            raise GainError(f"{k} (noise RMS) must be a finite number >= 0, got {flat[k]!r}")
        vals[k] = v
    seed = flat.get("noise_seed", 0)
    try:
        ok = float(seed).is_integer() and float(seed) >= 0
    except (TypeError, ValueError):
        ok = False
    if not ok or isinstance(seed, bool):
        raise GainError(f"noise_seed must be an integer >= 0, got {seed!r}")
    if vals["noise_q"] == 0 and vals["noise_p"] == 0:
        return None
    return NoiseModel(sigma_q=vals["noise_q"], sigma_p=vals["noise_p"], seed=int(float(seed)))


#: Base-controller gains (registry names) -> EstimatedController keywords.
_BASE_GAIN_MAP = {"gamma": "adaptation_gain", "psi1_gain": "psi1_gain", "uncertain": "uncertain",
                  "theta_hat0": "theta_hat0"}


def build_estimated(base_controller_key: str, design, base_gains: dict, estimator: str, mode: str,
                    estimator_gains: dict) -> EstimatedController:
    """The controller a scenario with an estimator describes: the registered base controller's gains
    (``gamma`` is the paper's Gamma, ``adaptation_gain`` here) plus the estimator's registered gains.
    Base gains the estimated controller cannot honour (an explicit Psi1, Prop. 3's Psi2) are refused."""
    kw = {}
    for k, v in base_gains.items():
        if v is None:
            continue
        if k not in _BASE_GAIN_MAP:
            raise GainError(f"estimator: {base_controller_key} with --estimator {estimator} does not support the "
                            f"gain {k} (only {', '.join(_BASE_GAIN_MAP)}); drop it or run without --estimator")
        if k == "psi1_gain" and base_controller_key == "adaptive-potential-st" and mode == "ce":
            continue  # the CE law is Prop. 2's (eq. 35): the system's default Psi1 of Prop. 3 does not enter
        kw[_BASE_GAIN_MAP[k]] = v
    eg = dict(estimator_gains)
    if "stack_size" in eg and eg["stack_size"] is not None:
        n = float(eg["stack_size"])
        if not n.is_integer():
            raise GainError(f"estimator_gains.stack_size: must be an integer, got {eg['stack_size']!r}")
        eg["stack_size"] = int(n)
    return make_estimated_controller(mode, base_controller_key, design, estimator=estimator, **kw, **eg)

"""Construction of the estimator-driven controllers from gains, against the estimator registry.

Each estimator's gains are registered once, with its class (:func:`idapbc.core.registry.register_estimator`;
the built-in ones in :mod:`idapbc.control.controllers`); :func:`estimator_schema` gives them as
``{gain: (type, default, constraint, doc)}``.  :func:`make_estimated_controller` validates gains against
that schema plus the controller-level gains (:data:`CONTROLLER_GAINS`), turns the command line's flat
``noise_q``/``noise_p``/``noise_seed`` into a :class:`NoiseModel`, and :func:`build_estimated` maps a
scenario's base-controller and estimator gains onto an
:class:`~idapbc.control.controllers.estimated.EstimatedController`.
"""

from __future__ import annotations

from dataclasses import fields

import numpy as np

from idapbc.control.controllers.estimated import BASES, FLAT_NOISE, MODES, EstimatedController
from idapbc.control.estimation.noise import NoiseModel
from idapbc.core import registry
from idapbc.core.registry import estimator_schema
from idapbc.errors import GainError

#: Base-controller gains (registry names) -> EstimatedController keywords.
_BASE_GAIN_MAP = {"gamma": "adaptation_gain", "psi1_gain": "psi1_gain", "uncertain": "uncertain",
                  "theta_hat0": "theta_hat0"}
#: Controller-level gains every estimator-driven controller takes besides its estimator's (the base
#: controller's, named as :class:`EstimatedController` names them).
CONTROLLER_GAINS = tuple(_BASE_GAIN_MAP.values())
_FIELDS = frozenset(f.name for f in fields(EstimatedController))


def make_estimated_controller(kind: str, base_controller_key: str, design, estimator: str = "drem",
                              **gains) -> EstimatedController:
    """Build an :class:`EstimatedController`: ``kind`` is ``ce`` (certainty equivalence) or
    ``composite``; ``base_controller_key`` one of :data:`BASES`; ``gains`` from the estimator's
    registered schema (:func:`estimator_schema`) or :data:`CONTROLLER_GAINS` (``None`` values are
    dropped).  Unknown names raise :class:`GainError`.  Registered gains without a field of
    :class:`EstimatedController` (a plugin estimator's own) go to its ``estimator_options``."""
    found = registry.estimators()
    if estimator not in found:
        raise GainError(f"unknown estimator {estimator!r}; choose one of {', '.join(found)}")
    if kind not in MODES:
        raise GainError(f"unknown kind {kind!r}; choose 'ce' (certainty equivalence) or 'composite'")
    if base_controller_key not in BASES:
        raise GainError(f"no estimator-driven version of {base_controller_key!r}; choose one of {', '.join(BASES)}")
    schema = estimator_schema(estimator)
    allowed = set(schema) | set(CONTROLLER_GAINS)
    gains = {k: v for k, v in gains.items() if v is not None}
    bad = sorted(set(gains) - allowed)
    if bad:
        raise GainError(f"the {estimator} estimator does not take {', '.join(bad)}; it takes {', '.join(sorted(allowed))}")
    noise = _noise_from_gains(gains)
    if noise is not None:
        gains["noise"] = noise
    options = {k: gains.pop(k) for k in list(gains) if k not in _FIELDS}
    return EstimatedController(design, base=base_controller_key, mode=kind, estimator=estimator,
                               estimator_options=options, **gains)


def _noise_from_gains(gains: dict) -> NoiseModel | None:
    """Pop ``noise_q``, ``noise_p``, ``noise_seed`` (the CLI's flat form) and return their
    :class:`NoiseModel` (None when both RMS values are 0 or absent)."""
    flat = {k: gains.pop(k) for k in FLAT_NOISE if k in gains}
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
    entry = registry.estimator(estimator)
    for g in entry.gains:  # integers as int (a scenario file may hold 20.0)
        if g.type == "int" and eg.get(g.name) is not None:
            try:
                eg[g.name] = g.coerce(eg[g.name])
            except GainError:
                raise GainError(f"estimator_gains.{g.name}: must be an integer, got {eg[g.name]!r}") from None
    return make_estimated_controller(mode, base_controller_key, design, estimator=estimator, **kw, **eg)

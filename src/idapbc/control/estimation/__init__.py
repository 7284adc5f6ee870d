"""Parameter estimation independent of the controller (docs/estimation.md).

:func:`build_regression` writes the plant's momentum equation as ``p' = a + Phi vartheta``;
:class:`FilteredRegression` makes it acceleration-free (``y = Phi_f vartheta``); the estimators
(gradient, DREM, concurrent learning) run on it.  Controllers using them live in
:mod:`idapbc.control.controllers.estimated`; estimators are registered by key with their class and
gains (:func:`idapbc.core.registry.register_estimator`), and ``ESTIMATORS`` is the registered classes
by key (docs/extending.md adds one).
"""

from importlib import import_module
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from idapbc.control.estimation.estimators import (
        ESTIMATORS,
        ConcurrentEstimator,
        DREMEstimator,
        Estimator,
        GradientEstimator,
    )
    from idapbc.control.estimation.noise import NoiseModel
    from idapbc.control.estimation.regression import FilteredRegression, Regression, build_regression

# Lazy (PEP 562): estimation.summary is used by every sweep and must not import SymPy on the warm C path.
_WHERE = {"ESTIMATORS": "estimators", "Estimator": "estimators", "GradientEstimator": "estimators",
          "DREMEstimator": "estimators", "ConcurrentEstimator": "estimators", "NoiseModel": "noise",
          "Regression": "regression", "FilteredRegression": "regression", "build_regression": "regression"}


def __getattr__(name: str):
    if name in _WHERE:
        return getattr(import_module(f".{_WHERE[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["ESTIMATORS", "Estimator", "GradientEstimator", "DREMEstimator", "ConcurrentEstimator", "NoiseModel",
           "Regression", "FilteredRegression", "build_regression"]

"""Parameter estimation independent of the controller (docs/estimation.md).

:func:`build_regression` writes the plant's momentum equation as ``p' = a + Phi vartheta``;
:class:`FilteredRegression` makes it acceleration-free (``y = Phi_f vartheta``); the estimators
(gradient, DREM, concurrent learning) run on it.  Controllers using them live in
:mod:`idapbc.controllers.estimated`.
"""

from .estimators import ESTIMATORS, ConcurrentEstimator, DREMEstimator, Estimator, GradientEstimator
from .noise import NoiseModel
from .regression import FilteredRegression, Regression, build_regression

__all__ = ["ESTIMATORS", "Estimator", "GradientEstimator", "DREMEstimator", "ConcurrentEstimator", "NoiseModel",
           "Regression", "FilteredRegression", "build_regression"]

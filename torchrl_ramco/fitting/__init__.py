"""Fitting and validating world models on real transitions (paper sec. 4.2, Eq. 5, 7-8).

:func:`~torchrl_ramco.fitting.fit.fit_world_model` fits either of the package's models (one
epoch loop; what differs per model family is :mod:`~torchrl_ramco.fitting.strategies`, the data
side :mod:`~torchrl_ramco.fitting.data`); :mod:`~torchrl_ramco.fitting.validation` measures a
model's one- and multi-step errors on held-out real rollouts.
"""

from torchrl_ramco.fitting.fit import FitResult, fit_world_model
from torchrl_ramco.fitting.validation import (
    ValidationTable,
    multi_step_validation,
    one_step_mse,
    open_loop_samples,
)

__all__ = [
    "FitResult",
    "ValidationTable",
    "fit_world_model",
    "multi_step_validation",
    "one_step_mse",
    "open_loop_samples",
]

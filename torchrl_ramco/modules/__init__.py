# Planners live in `torchrl_ramco.modules.planners` (as in TorchRL); importing them here would
# make a cycle through the model env, which itself builds on the world model.
from torchrl_ramco.modules.normalizer import Normalizer
from torchrl_ramco.modules.world_model import DropoutWorldModel, NonFinitePredictionError
from torchrl_ramco.modules.world_model_fit import FitResult, fit_world_model
from torchrl_ramco.modules.world_model_validation import (
    ValidationTable,
    multi_step_validation,
    one_step_mse,
    plot_multi_step_error,
    plot_prediction_fan,
)

__all__ = [
    "DropoutWorldModel",
    "FitResult",
    "NonFinitePredictionError",
    "Normalizer",
    "ValidationTable",
    "fit_world_model",
    "multi_step_validation",
    "one_step_mse",
    "plot_multi_step_error",
    "plot_prediction_fan",
]

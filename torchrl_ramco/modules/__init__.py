# nn.Modules only. Fitting and validation live in `torchrl_ramco.trainers`, plots in
# `torchrl_ramco.plots`. Planners live in `torchrl_ramco.modules.planners` (as in TorchRL);
# importing them here would make a cycle through the model env, which itself builds on the
# world model.
from torchrl_ramco.modules.ensemble import GaussianEnsembleWorldModel
from torchrl_ramco.modules.normalizer import Normalizer
from torchrl_ramco.modules.world_model import DropoutWorldModel, NonFinitePredictionError

__all__ = [
    "DropoutWorldModel",
    "GaussianEnsembleWorldModel",
    "NonFinitePredictionError",
    "Normalizer",
]

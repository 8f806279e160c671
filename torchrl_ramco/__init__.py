"""RAMCO (Risk-Aware Model-Based Control, Yu & Rosendo 2021) as TorchRL components."""

from torchrl_ramco.envs import AntXEnv, DropoutModelEnv, EidosEnv
from torchrl_ramco.modules import DropoutWorldModel
from torchrl_ramco.modules.planners import CVaRPlanner
from torchrl_ramco.objectives import DropoutWorldModelLoss, GaussianCVaR
from torchrl_ramco.optimizers import CMAES

__version__ = "0.1.0"

__all__ = [
    "AntXEnv",
    "CMAES",
    "CVaRPlanner",
    "DropoutModelEnv",
    "DropoutWorldModel",
    "DropoutWorldModelLoss",
    "EidosEnv",
    "GaussianCVaR",
    "__version__",
]

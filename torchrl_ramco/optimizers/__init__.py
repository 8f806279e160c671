from torchrl_ramco.optimizers.base import Optimizer
from torchrl_ramco.optimizers.cem import CEM, CEMState
from torchrl_ramco.optimizers.cmaes import CMAES, CMAESParameters, CMAESState, SepCMAES
from torchrl_ramco.optimizers.random_shooting import RandomShooting
from torchrl_ramco.optimizers.registry import OPTIMIZERS, make_optimizer
from torchrl_ramco.optimizers.state import OptimizerState

__all__ = [
    "CEM",
    "CEMState",
    "CMAES",
    "CMAESParameters",
    "CMAESState",
    "OPTIMIZERS",
    "Optimizer",
    "OptimizerState",
    "RandomShooting",
    "SepCMAES",
    "make_optimizer",
]

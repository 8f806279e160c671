from torchrl_ramco.modules.planners.cmaes import CMAES, CMAESState, make_optimizer
from torchrl_ramco.modules.planners.cvar import CVaRPlanner
from torchrl_ramco.modules.planners.sampling_optimizers import CEM, CEMState, RandomShooting

__all__ = [
    "CEM",
    "CEMState",
    "CMAES",
    "CMAESState",
    "CVaRPlanner",
    "RandomShooting",
    "make_optimizer",
]

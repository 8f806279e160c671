from torchrl_ramco.modules.planners.cvar import CVaRPlanner
from torchrl_ramco.modules.planners.imagination import (
    ExpectedStepEnv,
    ParticleEnv,
    ParticleRollout,
    discount_weights,
)
from torchrl_ramco.modules.planners.registry import PLANNERS

__all__ = [
    "CVaRPlanner",
    "ExpectedStepEnv",
    "PLANNERS",
    "ParticleEnv",
    "ParticleRollout",
    "discount_weights",
]

"""The loops (RAMCO's Algorithm 1, MBPO, the model-free baselines), their rollouts and checkpoints.

Every loop takes its components, one settings dataclass (:mod:`~torchrl_ramco.trainers.
settings`) and a :class:`~torchrl_ramco.trainers.context.RunContext`, and is a
:class:`~torchrl_ramco.trainers.run.RunLoop`. The results format the loops write is
:mod:`torchrl_ramco.results`; world-model fitting and validation are :mod:`torchrl_ramco.fitting`.
"""

from torchrl_ramco.trainers.baselines import UniformPolicy, ZeroPolicy, forward_displacement
from torchrl_ramco.trainers.checkpoint import find_checkpoint, load_checkpoint, save_checkpoint
from torchrl_ramco.trainers.context import RunContext, SettingsError
from torchrl_ramco.trainers.mbpo import MBPOTrainer
from torchrl_ramco.trainers.model_free import ModelFreeTrainer
from torchrl_ramco.trainers.ramco import RAMCOTrainer
from torchrl_ramco.trainers.rollout import PlannerPolicy, controlled_rollouts, random_rollouts
from torchrl_ramco.trainers.run import RunLoop
from torchrl_ramco.trainers.settings import MBPOSettings, ModelFreeSettings, RAMCOSettings

__all__ = [
    "MBPOSettings",
    "MBPOTrainer",
    "ModelFreeSettings",
    "ModelFreeTrainer",
    "PlannerPolicy",
    "RAMCOSettings",
    "RAMCOTrainer",
    "RunContext",
    "RunLoop",
    "SettingsError",
    "UniformPolicy",
    "ZeroPolicy",
    "controlled_rollouts",
    "find_checkpoint",
    "forward_displacement",
    "load_checkpoint",
    "random_rollouts",
    "save_checkpoint",
]

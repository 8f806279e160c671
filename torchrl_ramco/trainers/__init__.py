from torchrl_ramco.trainers.baselines import UniformPolicy, ZeroPolicy, forward_displacement
from torchrl_ramco.trainers.checkpoint import find_checkpoint, load_checkpoint, save_checkpoint
from torchrl_ramco.trainers.plots import plot_learning_curve, plot_return_histogram
from torchrl_ramco.trainers.ramco import TRANSITION_KEYS, RAMCOTrainer
from torchrl_ramco.trainers.rollout import PlannerPolicy, controlled_rollouts, random_rollouts

__all__ = [
    "PlannerPolicy",
    "RAMCOTrainer",
    "TRANSITION_KEYS",
    "UniformPolicy",
    "ZeroPolicy",
    "controlled_rollouts",
    "find_checkpoint",
    "forward_displacement",
    "load_checkpoint",
    "plot_learning_curve",
    "plot_return_histogram",
    "random_rollouts",
    "save_checkpoint",
]

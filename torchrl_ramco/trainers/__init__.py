from torchrl_ramco.trainers.baselines import UniformPolicy, ZeroPolicy, forward_displacement
from torchrl_ramco.trainers.checkpoint import find_checkpoint, load_checkpoint, save_checkpoint
from torchrl_ramco.trainers.episodes import EpisodeLog
from torchrl_ramco.trainers.mbpo import MBPOTrainer
from torchrl_ramco.trainers.ramco import TRANSITION_KEYS, RAMCOTrainer
from torchrl_ramco.trainers.results import (
    EPISODE_COLUMNS,
    PHASES,
    RESULTS_KEYS,
    episode_row,
    read_episodes_csv,
    results_summary,
    write_episodes_csv,
)
from torchrl_ramco.trainers.rollout import PlannerPolicy, controlled_rollouts, random_rollouts
from torchrl_ramco.trainers.world_model_fit import FitResult, fit_world_model
from torchrl_ramco.trainers.world_model_validation import (
    ValidationTable,
    multi_step_validation,
    one_step_mse,
    open_loop_samples,
)

__all__ = [
    "EPISODE_COLUMNS",
    "EpisodeLog",
    "PHASES",
    "RESULTS_KEYS",
    "FitResult",
    "MBPOTrainer",
    "PlannerPolicy",
    "RAMCOTrainer",
    "TRANSITION_KEYS",
    "UniformPolicy",
    "ValidationTable",
    "ZeroPolicy",
    "controlled_rollouts",
    "episode_row",
    "find_checkpoint",
    "fit_world_model",
    "forward_displacement",
    "load_checkpoint",
    "multi_step_validation",
    "one_step_mse",
    "open_loop_samples",
    "random_rollouts",
    "read_episodes_csv",
    "results_summary",
    "save_checkpoint",
    "write_episodes_csv",
]

from torchrl_ramco.envs.antx import AntXEnv
from torchrl_ramco.envs.eidos import EidosEnv
from torchrl_ramco.envs.ensemble_model import EnsembleModelEnv
from torchrl_ramco.envs.gym import GymTaskEnv
from torchrl_ramco.envs.imagined import ImaginedEnvBase
from torchrl_ramco.envs.model_based import DropoutModelEnv
from torchrl_ramco.envs.oracle import AntXOracleEnv, EidosOracleEnv
from torchrl_ramco.envs.registration import ANTX_ID, EIDOS_ID, register_gymnasium_envs
from torchrl_ramco.envs.registry import ENVS, ORACLE_ENVS
from torchrl_ramco.envs.rewards import (
    REWARD_FNS,
    TERMINATION_FNS,
    known_env_fn,
    known_reward_fn,
    known_termination_fn,
)

__all__ = [
    "ANTX_ID",
    "AntXEnv",
    "AntXOracleEnv",
    "DropoutModelEnv",
    "EIDOS_ID",
    "ENVS",
    "EidosEnv",
    "EidosOracleEnv",
    "EnsembleModelEnv",
    "GymTaskEnv",
    "ImaginedEnvBase",
    "ORACLE_ENVS",
    "REWARD_FNS",
    "TERMINATION_FNS",
    "known_env_fn",
    "known_reward_fn",
    "known_termination_fn",
    "register_gymnasium_envs",
]

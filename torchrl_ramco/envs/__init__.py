from torchrl_ramco.envs.antx import AntXEnv
from torchrl_ramco.envs.eidos import EidosEnv
from torchrl_ramco.envs.model_based import DropoutModelEnv
from torchrl_ramco.envs.oracle import AntXOracleEnv, EidosOracleEnv
from torchrl_ramco.envs.registration import ANTX_ID, EIDOS_ID, register_gymnasium_envs

__all__ = [
    "ANTX_ID",
    "AntXEnv",
    "AntXOracleEnv",
    "DropoutModelEnv",
    "EIDOS_ID",
    "EidosEnv",
    "EidosOracleEnv",
    "register_gymnasium_envs",
]

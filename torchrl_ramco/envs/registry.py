"""Names of the real envs and of their oracle model envs (the ``env.name`` of a config).

:data:`ENVS` maps a name to the real env's class, :data:`ORACLE_ENVS` the same name to the
class of its oracle model env (the true dynamics behind the model-env interface, see
:mod:`~torchrl_ramco.envs.oracle`). An unknown name raises a ``ValueError`` listing the valid
ones; nothing falls through to a default. A user's own env joins with
``ENVS.register("myenv", MyEnv)``.

Examples:
    >>> ENVS.build("eidos", state_dim=3, action_dim=2, hidden_dim=8).batch_size
    torch.Size([])
    >>> ENVS.get("ant")
    Traceback (most recent call last):
    ...
    ValueError: unknown env 'ant': valid choices are 'eidos', 'antx', 'gym'
"""

from __future__ import annotations

from torchrl.envs import EnvBase

from torchrl_ramco._registry import Registry
from torchrl_ramco.envs.antx import AntXEnv
from torchrl_ramco.envs.eidos import EidosEnv
from torchrl_ramco.envs.gym import GymTaskEnv
from torchrl_ramco.envs.oracle import AntXOracleEnv, EidosOracleEnv

__all__ = ["ENVS", "ORACLE_ENVS"]

#: Real envs by name: ``ENVS.build(name, **constructor_arguments)``.
ENVS: Registry[type[EnvBase]] = Registry("env")
ENVS.register("eidos", EidosEnv)
ENVS.register("antx", AntXEnv)
ENVS.register("gym", GymTaskEnv)  # any gymnasium id: env.id=Pendulum-v1

#: Oracle model envs by the name of their real env: ``ORACLE_ENVS.build(name, env)``.
ORACLE_ENVS: Registry[type[EnvBase]] = Registry("oracle env")
ORACLE_ENVS.register("eidos", EidosOracleEnv)
ORACLE_ENVS.register("antx", AntXOracleEnv)

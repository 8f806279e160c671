"""The planner registry: ``planner.name`` in a config -> a planner class.

``"cvar"`` is :class:`~torchrl_ramco.modules.planners.cvar.CVaRPlanner` (registered where it
is defined); TorchRL's own planners are registered here under ``"torchrl_cem"`` and
``"torchrl_mppi"`` so that a config can compare against them. Register your own with
``PLANNERS.register("name", cls)``.
"""

from __future__ import annotations

from torchrl.modules.planners import CEMPlanner, MPPIPlanner

from torchrl_ramco._registry import Registry

__all__ = ["PLANNERS"]

PLANNERS: Registry = Registry("planner")
PLANNERS.register("torchrl_cem", CEMPlanner)
PLANNERS.register("torchrl_mppi", MPPIPlanner)

"""The optimisers by name: :data:`OPTIMIZERS` and :func:`make_optimizer`."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from torchrl_ramco._registry import Registry

if TYPE_CHECKING:
    from torchrl_ramco.optimizers.base import Optimizer

__all__ = ["OPTIMIZERS", "make_optimizer"]

OPTIMIZERS: Registry[type[Optimizer]] = Registry("optimizer")
"""Optimiser classes by name (``"cem"``, ``"cmaes"``, ``"sep_cmaes"``, ``"random_shooting"``)."""


def make_optimizer(name: str, **kwargs: Any) -> Optimizer:
    """Build the optimiser registered in :data:`OPTIMIZERS` under ``name``.

    Args:
        name: ``"cmaes"``, ``"sep_cmaes"``, ``"cem"``, ``"random_shooting"`` or any name
            registered since.
        **kwargs: the class's settings, e.g. ``sigma`` (CMA-ES), ``std``, ``elite_fraction``
            (CEM), ``population_size``.

    Raises:
        ValueError: for an unknown name (the message lists the valid ones).

    Examples:
        >>> import torch
        >>> opt = make_optimizer("sep_cmaes", population_size=10)
        >>> opt
        SepCMAES(sigma=None, stds=None, covariance='diagonal', eigen_interval=None, population_size=10, box_handling='squash', solution='mean')
        >>> opt.reset(torch.zeros(3), lower=-1, upper=1).ask().shape
        torch.Size([10, 3])
        >>> make_optimizer("pso")
        Traceback (most recent call last):
        ...
        ValueError: unknown optimizer 'pso': valid choices are 'cem', 'cmaes', 'sep_cmaes', 'random_shooting'
    """  # noqa: E501
    return OPTIMIZERS.build(name, **kwargs)

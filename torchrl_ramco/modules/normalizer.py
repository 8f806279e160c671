"""Z-score statistics of observations, actions and state deltas, owned by the world model."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from torchrl_ramco._checks import check_choice, check_float, check_int

_FIELDS = ("observation", "action", "delta", "reward")


class Normalizer(nn.Module):
    """Per-dimension z-score statistics for ``s``, ``a``, ``delta s = s' - s`` (and rewards).

    Paper section 4.2.1: "We then normalize the data to ensure the loss function weights
    different dimensions of the state equally." The world model normalises its inputs
    ``(s, a)`` and regresses the normalised delta (Eq. 1, 5), so every statistic lives here and is
    saved with the model's ``state_dict`` (all statistics are buffers).

    Default update policy: :meth:`fit` once on the warm-up data and keep the statistics frozen.
    This is what the original code did ("z-score of s, a, delta-s from warm-up data only, never
    updated"); the paper is silent. :meth:`update` merges a new batch into the running
    statistics exactly (Chan et al.'s parallel mean/variance), for users who want the
    statistics to follow the data as it grows. Changing the statistics changes what a trained
    network means, so whoever calls :meth:`update` should retrain afterwards.

    A dimension whose standard deviation is below ``min_std`` is constant in the data (e.g. a
    joint that never moved during warm-up, or InvertedDoublePendulum-v5's constraint force,
    0 in every state but a rare terminal one): it is centred but not scaled (std 1), the
    convention of the PETS and mbrl-lib normalisers. Flooring it at a tiny std instead would
    multiply any model error in that dimension by ``1 / min_std`` when a predicted state is fed
    back as the next input, and blow open-loop rollouts up. Before any fit the statistics are
    the identity (mean 0, std 1) and :attr:`fitted` is ``False``.

    Args:
        observation_dim: size of the observation vector.
        action_dim: size of the action vector.
        min_std: standard deviations below it mark a constant dimension, whose std is set to 1.
            Defaults to ``1e-6``.
        dtype: dtype of the statistics. Defaults to ``torch.float32``.

    Examples:
        >>> import torch
        >>> norm = Normalizer(3, 2)
        >>> g = torch.Generator().manual_seed(0)
        >>> obs = torch.randn(100, 3, generator=g) * 5 + 1
        >>> act = torch.rand(100, 2, generator=g)
        >>> norm.fit(obs, act, obs + 0.1)
        >>> z = norm.normalize("observation", obs)
        >>> bool(z.mean(0).abs().max() < 1e-5)
        True
        >>> bool((z.std(0, correction=0) - 1).abs().max() < 1e-4)
        True
        >>> torch.allclose(norm.denormalize("observation", z), obs, atol=1e-5)
        True
    """

    def __init__(
        self,
        observation_dim: int,
        action_dim: int,
        *,
        min_std: float = 1e-6,
        dtype: torch.dtype = torch.float32,
    ) -> None:
        super().__init__()
        self.observation_dim = check_int("observation_dim", observation_dim, minimum=1)
        self.action_dim = check_int("action_dim", action_dim, minimum=1)
        self.min_std = check_float("min_std", min_std, 0.0, low_open=True)
        dims = {
            "observation": observation_dim,
            "action": action_dim,
            "delta": observation_dim,
            "reward": 1,
        }
        for name, dim in dims.items():
            self.register_buffer(f"{name}_mean", torch.zeros(dim, dtype=dtype))
            self.register_buffer(f"{name}_var", torch.ones(dim, dtype=dtype))
            self.register_buffer(f"{name}_std", torch.ones(dim, dtype=dtype))
        # Number of transitions behind the statistics (float64: exact integer up to 2**53).
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.register_buffer("reward_count", torch.zeros((), dtype=torch.float64))

    @property
    def fitted(self) -> bool:
        """Whether the statistics come from data (``False``: identity statistics)."""
        return bool(self.count > 0)

    def mean(self, name: str) -> Tensor:
        """The mean of ``name`` (one of observation, action, delta, reward), shape ``(dim,)``."""
        return getattr(self, f"{_check_name(name)}_mean")

    def std(self, name: str) -> Tensor:
        """The std of ``name`` (observation, action, delta, reward; 1 if constant), ``(dim,)``."""
        return getattr(self, f"{_check_name(name)}_std")

    def normalize(self, name: str, x: Tensor) -> Tensor:
        """``(x - mean) / std`` for the statistics ``name``; ``x: (..., dim)``."""
        return (x - self.mean(name)) / self.std(name)

    def denormalize(self, name: str, z: Tensor) -> Tensor:
        """``z * std + mean``, the inverse of :meth:`normalize`; ``z: (..., dim)``."""
        return z * self.std(name) + self.mean(name)

    @torch.no_grad()
    def fit(
        self,
        observation: Tensor,
        action: Tensor,
        next_observation: Tensor,
        reward: Tensor | None = None,
    ) -> None:
        """Replaces the statistics by those of a batch of transitions.

        Args:
            observation: ``(..., observation_dim)``.
            action: ``(..., action_dim)``, same leading dims.
            next_observation: ``(..., observation_dim)``, same leading dims.
            reward: optional ``(..., 1)``; the reward statistics stay the identity without it.
        """
        batch = self._flatten(observation, action, next_observation, reward)
        self.count.zero_()
        self.reward_count.zero_()
        self._merge(batch)

    @torch.no_grad()
    def update(
        self,
        observation: Tensor,
        action: Tensor,
        next_observation: Tensor,
        reward: Tensor | None = None,
    ) -> None:
        """Merges a batch into the running statistics (same arguments as :meth:`fit`).

        Equivalent to :meth:`fit` on the concatenation of every batch seen so far.
        """
        self._merge(self._flatten(observation, action, next_observation, reward))

    def _merge(self, batch: dict[str, Tensor]) -> None:
        n_b = next(iter(batch.values())).shape[0]
        for name, x in batch.items():
            counter = self.reward_count if name == "reward" else self.count
            n_a = float(counter)
            x = x.to(torch.float64)
            mean, var = x.mean(0), x.var(0, correction=0)
            if n_a > 0:
                mean_a = self.mean(name).to(torch.float64)
                var_a = getattr(self, f"{name}_var").to(torch.float64)
                n = n_a + n_b
                delta = mean - mean_a
                mean = mean_a + delta * (n_b / n)
                var = (var_a * n_a + var * n_b + delta.pow(2) * (n_a * n_b / n)) / n
            self.mean(name).copy_(mean)
            getattr(self, f"{name}_var").copy_(var)
            std = var.sqrt()
            self.std(name).copy_(torch.where(std < self.min_std, torch.ones_like(std), std))
        self.count.add_(n_b)
        if "reward" in batch:
            self.reward_count.add_(n_b)

    def _flatten(
        self,
        observation: Tensor,
        action: Tensor,
        next_observation: Tensor,
        reward: Tensor | None,
    ) -> dict[str, Tensor]:
        _check_last_dim("observation", observation, self.observation_dim)
        _check_last_dim("next_observation", next_observation, self.observation_dim)
        _check_last_dim("action", action, self.action_dim)
        lead = observation.shape[:-1]
        tensors = {"action": action, "next_observation": next_observation}
        if reward is not None:
            _check_last_dim("reward", reward, 1)
            tensors["reward"] = reward
        for arg, t in tensors.items():
            if t.shape[:-1] != lead:
                raise ValueError(
                    f"{arg} has leading shape {tuple(t.shape[:-1])}, observation has {tuple(lead)}"
                )
        if lead.numel() == 0:
            raise ValueError("cannot fit the normaliser on an empty batch (0 transitions)")
        for arg, t in {"observation": observation, **tensors}.items():
            if not torch.isfinite(t).all():
                raise ValueError(f"{arg} contains non-finite values (nan or inf)")
        out = {
            "observation": observation.reshape(-1, self.observation_dim),
            "action": action.reshape(-1, self.action_dim),
            "delta": (next_observation - observation).reshape(-1, self.observation_dim),
        }
        if reward is not None:
            out["reward"] = reward.reshape(-1, 1)
        return out

    def extra_repr(self) -> str:
        """Constructor arguments shown by ``repr``."""
        return (
            f"observation_dim={self.observation_dim}, action_dim={self.action_dim}, "
            f"min_std={self.min_std}, count={int(self.count)}"
        )


def _check_name(name: str) -> str:
    return check_choice("name", name, _FIELDS)


def _check_last_dim(arg: str, t: Tensor, dim: int) -> None:
    if t.ndim == 0 or t.shape[-1] != dim:
        raise ValueError(f"{arg} must have shape (..., {dim}), got {tuple(t.shape)}")

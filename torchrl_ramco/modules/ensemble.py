"""Probabilistic ensemble dynamics model of PETS and MBPO (Chua et al. 2018; Janner et al. 2019).

``E`` Gaussian MLPs in one module: every layer is one batched matmul over the members
(``torch.baddbmm`` on ``(E, rows, in) x (E, in, out)``), never a Python loop over members.
Each member predicts the mean and log-variance of the *normalised* state delta (and of the
normalised reward with a reward head), as :class:`~torchrl_ramco.modules.world_model.
DropoutWorldModel` predicts the delta (paper Eq. 1), with the same :class:`Normalizer`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from torchrl_ramco._checks import (
    ArgumentError,
    check_choice,
    check_float,
    check_int,
    check_int_sequence,
)
from torchrl_ramco.modules._persistence import ConfigPersistence
from torchrl_ramco.modules._world_model_checks import broadcast_inputs
from torchrl_ramco.modules.frames import FramedModel, StateFrame, make_frame
from torchrl_ramco.modules.normalizer import Normalizer
from torchrl_ramco.modules.world_model import _ACTIVATIONS

__all__ = ["GaussianEnsembleWorldModel"]


class GaussianEnsembleWorldModel(FramedModel, ConfigPersistence, nn.Module):
    """``E`` probabilistic MLPs ``s' = s + f_e(s, a)``, ``f_e ~ N(mu_e, sigma_e^2)`` (PETS).

    The aleatoric noise is each member's Gaussian, the epistemic spread the disagreement of
    the members, each trained on its own bootstrap of the data (Chua et al. 2018, sec. 4). The
    log-variance is squashed between learned soft bounds (their appendix A.1)::

        logvar = max_logvar - softplus(max_logvar - raw)
        logvar = min_logvar + softplus(logvar - min_logvar)

    ``max_logvar`` / ``min_logvar`` are parameters (one per output) that the loss pulls together
    (:class:`~torchrl_ramco.objectives.ensemble_loss.GaussianEnsembleLoss`). After each fit the
    ``num_elites`` members with the lowest holdout loss are kept as :attr:`elite_indices`
    (MBPO); propagation draws members among the elites only.

    Inputs and outputs of :meth:`forward` are raw units; the model normalises ``(s, a)`` and
    de-normalises the predicted delta with :attr:`normalizer` (fit it with
    :meth:`fit_normalizer`). Weights are truncated-normal with std ``1 / (2 sqrt(in))`` and
    biases zero, as in the PETS code.

    Args:
        observation_dim: size of ``s``.
        action_dim: size of ``a``.
        ensemble_size: members ``E``. Defaults to 5 (PETS; MBPO uses 7).
        hidden_sizes: widths of every member's hidden layers. Defaults to ``(200,) * 4``.
        activation: one of ``"silu"`` (PETS' swish, the default), ``"relu"``, ``"tanh"``,
            ``"elu"``.
        reward_head: also predict the reward (for envs without a known ``reward_fn``).
        num_elites: members kept for propagation; ``None``: all of them. MBPO: 5 of 7.
        min_logvar: initial lower soft bound of the log-variance. Defaults to -10 (PETS).
        max_logvar: initial upper soft bound. Defaults to 0.5 (PETS).
        dtype: parameter dtype.
        device: parameter device.
        frame: the coordinates the members work in (as
            :class:`~torchrl_ramco.modules.world_model.DropoutWorldModel`'s ``frame``);
            ``None``: the identity (``s' = s + delta``).

    Examples:
        >>> import torch
        >>> model = GaussianEnsembleWorldModel(4, 2, ensemble_size=3, hidden_sizes=(16, 16))
        >>> g = torch.Generator().manual_seed(0)
        >>> obs, act = torch.randn(3, 7, 4, generator=g), torch.rand(3, 7, 2, generator=g)
        >>> mean, logvar = model.normalized_output(obs, act)  # member e on obs[e]
        >>> mean.shape, bool((logvar <= model.max_logvar).all())
        (torch.Size([3, 7, 4]), True)
        >>> members = model.sample_elite_members((10,), generator=g)
        >>> next_obs, reward = model(obs[0, :1].expand(10, 4), act[0, :1].expand(10, 2),
        ...                          members=members, generator=g)
        >>> next_obs.shape, reward is None
        (torch.Size([10, 4]), True)
    """

    def __init__(
        self,
        observation_dim: int,
        action_dim: int,
        *,
        ensemble_size: int = 5,
        hidden_sizes: Sequence[int] = (200, 200, 200, 200),
        activation: Literal["silu", "relu", "tanh", "elu"] = "silu",
        reward_head: bool = False,
        num_elites: int | None = None,
        min_logvar: float = -10.0,
        max_logvar: float = 0.5,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str | None = None,
        frame: StateFrame | dict[str, Any] | None = None,
    ) -> None:
        super().__init__()
        self.frame = make_frame(frame)
        self.observation_dim = check_int("observation_dim", observation_dim, minimum=1)
        self.action_dim = check_int("action_dim", action_dim, minimum=1)
        self.ensemble_size = check_int("ensemble_size", ensemble_size, minimum=1)
        self.hidden_sizes = check_int_sequence("hidden_sizes", hidden_sizes, minimum=1)
        self.activation = check_choice("activation", activation, tuple(_ACTIVATIONS))
        self.reward_head = bool(reward_head)
        if num_elites is None:
            num_elites = self.ensemble_size
        self.num_elites = check_int("num_elites", num_elites, minimum=1)
        if self.num_elites > self.ensemble_size:
            raise ArgumentError(
                "num_elites", f" must be <= ensemble_size ({self.ensemble_size}), got {num_elites}"
            )
        min_logvar = check_float("min_logvar", min_logvar)
        max_logvar = check_float("max_logvar", max_logvar)
        if not min_logvar < max_logvar:
            raise ArgumentError(
                "min_logvar", f" ({min_logvar}) must be < max_logvar ({max_logvar})"
            )
        self.output_dim = self.observation_dim + int(self.reward_head)
        self._act = _ACTIVATIONS[self.activation]
        e = self.ensemble_size
        sizes = (self.observation_dim + self.action_dim, *self.hidden_sizes)
        outs = (*self.hidden_sizes, 2 * self.output_dim)
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in zip(sizes, outs):
            weight = torch.empty(e, fan_in, fan_out, dtype=dtype, device=device)
            std = 1.0 / (2.0 * math.sqrt(fan_in))
            nn.init.trunc_normal_(weight, std=std, a=-2 * std, b=2 * std)
            self.weights.append(nn.Parameter(weight))
            self.biases.append(nn.Parameter(torch.zeros(e, 1, fan_out, dtype=dtype, device=device)))
        self.max_logvar = nn.Parameter(
            torch.full((self.output_dim,), max_logvar, dtype=dtype, device=device)
        )
        self.min_logvar = nn.Parameter(
            torch.full((self.output_dim,), min_logvar, dtype=dtype, device=device)
        )
        self.register_buffer(
            "elite_indices", torch.arange(self.num_elites, device=device, dtype=torch.long)
        )
        self.normalizer = Normalizer(self.observation_dim, self.action_dim, dtype=dtype)
        self.normalizer.to(device)

    @property
    def dtype(self) -> torch.dtype:
        """Parameter dtype."""
        return self.weights[0].dtype

    @property
    def device(self) -> torch.device:
        """Parameter device."""
        return self.weights[0].device

    @property
    def num_layers(self) -> int:
        """Dense layers per member (hidden layers + the output layer)."""
        return len(self.weights)

    # the batched network ----------------------------------------------------------------

    def normalized_output(
        self, observation: Tensor, action: Tensor, members: Tensor | None = None
    ) -> tuple[Tensor, Tensor]:
        """Every member on its own block of rows: normalised ``(mean, logvar)``.

        Args:
            observation: ``(E, *batch, observation_dim)`` raw units; member ``e`` reads
                ``observation[e]`` (e.g. its own bootstrap minibatch).
            action: ``(E, *batch, action_dim)``, broadcastable with ``observation``.
            members: ``(U,)`` long member indices: block ``u`` (then ``observation`` is
                ``(U, *batch, observation_dim)``) goes through member ``members[u]``, e.g. the
                members a particle rollout has grouped its rows by; ``None``: all ``E`` in order.

        Returns:
            ``(mean, logvar)``, each ``(E, *batch, output_dim)`` (``(U, ...)`` with
            ``members``): the normalised delta (then the normalised reward with a reward head);
            ``logvar`` within the soft bounds.
        """
        obs, act = self._broadcast(observation, action)
        blocks = self.ensemble_size if members is None else members.shape[0]
        if obs.ndim < 2 or obs.shape[0] != blocks:
            raise ValueError(
                f"observation must have shape ({'E' if members is None else 'U'}={blocks}, ..., "
                f"{self.observation_dim}), got {tuple(observation.shape)}"
            )
        lead = obs.shape[:-1]
        norm = self.normalizer
        x = torch.cat(
            [
                (self.frame.features(obs) - norm.observation_mean) / norm.observation_std,
                (act - norm.action_mean) / norm.action_std,
            ],
            dim=-1,
        ).reshape(blocks, -1, obs.shape[-1] + act.shape[-1])
        out = self._layers(x, members)
        mean, raw = out.reshape(*lead, 2 * self.output_dim).chunk(2, dim=-1)
        return mean, self._bound_logvar(raw)

    def _layers(self, x: Tensor, members: Tensor | None = None) -> Tensor:
        """``(E, rows, in) -> (E, rows, 2 * output_dim)``: one ``baddbmm`` per layer.

        With ``members (U,)``, ``(U, rows, in)`` through those members' weights.
        """
        inplace = not torch.is_grad_enabled()
        last = self.num_layers - 1
        for i, (weight, bias) in enumerate(zip(self.weights, self.biases)):
            if members is not None:
                weight, bias = weight.index_select(0, members), bias.index_select(0, members)
            x = torch.baddbmm(bias, x, weight)
            if i < last:
                x = self._act(x, inplace)
        return x

    def _bound_logvar(self, raw: Tensor) -> Tensor:
        logvar = self.max_logvar - F.softplus(self.max_logvar - raw)
        return self.min_logvar + F.softplus(logvar - self.min_logvar)

    def all_members(self, observation: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        """Every member on every row: normalised ``(mean, logvar)``, ``(E, *batch, output_dim)``.

        Args:
            observation: ``(*batch, observation_dim)`` raw units.
            action: ``(*batch, action_dim)``, broadcastable with ``observation``.
        """
        obs, act = self._broadcast(observation, action)
        e = self.ensemble_size
        return self.normalized_output(obs.expand(e, *obs.shape), act.expand(e, *act.shape))

    # propagation --------------------------------------------------------------------------

    def forward(
        self,
        observation: Tensor,
        action: Tensor,
        *,
        members: Tensor | None = None,
        sample: bool = True,
        generator: torch.Generator | None = None,
    ) -> tuple[Tensor, Tensor | None]:
        """One step of the dynamics (and the reward), each row under its own member.

        Rows are grouped by member (a stable sort, padded to the largest group) so that all of
        them go through one ``baddbmm`` per layer, at the cost of the rows plus the padding.

        Args:
            observation: ``(*batch, observation_dim)`` raw units.
            action: ``(*batch, action_dim)``; leading dims broadcast with ``observation``.
            members: ``(*batch,)`` (or broadcastable) long member indices in
                ``[0, ensemble_size)``, e.g. from :meth:`sample_elite_members`; ``None``: the
                mean over the elites' means (the "expectation" propagation of PETS,
                deterministic: ``sample`` is ignored).
            sample: draw ``s'`` from the member's Gaussian (PETS' trajectory sampling); else
                its mean.
            generator: randomness of the Gaussian draws.

        Returns:
            ``(next_observation (*batch, observation_dim), reward (*batch, 1) or None)`` in raw
            units; non-finite where the model diverges (never raised).
        """
        obs, act = self._broadcast(observation, action)
        lead = obs.shape[:-1]
        if members is None:
            mean, _ = self.all_members(obs, act)
            out = mean.index_select(0, self.elite_indices).mean(0)
        else:
            out = self._routed(obs.reshape(-1, self.observation_dim),
                               act.reshape(-1, self.action_dim),
                               self._check_members(members, lead), sample, generator)  # fmt: skip
            out = out.reshape(*lead, self.output_dim)
        return self.denormalize(obs, out)

    def member_output(
        self, observation: Tensor, action: Tensor, members: Tensor
    ) -> tuple[Tensor, Tensor]:
        """Each row under its own member: normalised ``(mean, logvar)``, no sampling.

        The routing of :meth:`forward` (one stable sort, padding to the largest group, one
        ``baddbmm`` per layer), for a caller that draws its own noise, e.g. in a layout of
        its own (``EnsembleModelEnv`` draws it in row order, so that its fast particle path
        can reproduce it); :meth:`denormalize` turns a draw into raw units.

        Args:
            observation: ``(*batch, observation_dim)`` raw units.
            action: ``(*batch, action_dim)``; leading dims broadcast with ``observation``.
            members: ``(*batch,)`` (or broadcastable) long member indices.

        Returns:
            ``(mean, logvar)``, each ``(*batch, output_dim)``, normalised.
        """
        obs, act = self._broadcast(observation, action)
        lead = obs.shape[:-1]
        members = self._check_members(members, lead)
        order, mean, logvar = self._sorted_output(
            obs.reshape(-1, self.observation_dim), act.reshape(-1, self.action_dim), members
        )
        out_mean, out_logvar = torch.empty_like(mean), torch.empty_like(logvar)
        out_mean[order], out_logvar[order] = mean, logvar
        return out_mean.reshape(*lead, -1), out_logvar.reshape(*lead, -1)

    def _sorted_output(
        self, obs: Tensor, act: Tensor, members: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Rows ``(n, .)`` through members ``(n,)``: ``(order, mean, logvar)`` in sorted order."""
        n, e = obs.shape[0], self.ensemble_size
        order = torch.argsort(members, stable=True)
        sorted_members = members[order]
        counts = torch.bincount(members, minlength=e)
        starts = torch.cumsum(counts, 0) - counts
        rank = torch.arange(n, device=obs.device) - starts[sorted_members]
        width = int(counts.max()) if n else 0
        padded_obs = obs.new_zeros(e, width, self.observation_dim)
        padded_act = act.new_zeros(e, width, self.action_dim)
        # Padding rows repeat the normaliser's mean (zero normalised input): finite outputs.
        padded_obs += self.normalizer.observation_mean
        padded_act += self.normalizer.action_mean
        padded_obs[sorted_members, rank] = obs[order]
        padded_act[sorted_members, rank] = act[order]
        mean, logvar = self.normalized_output(padded_obs, padded_act)
        return order, mean[sorted_members, rank], logvar[sorted_members, rank]

    def _routed(
        self,
        obs: Tensor,
        act: Tensor,
        members: Tensor,
        sample: bool,
        generator: torch.Generator | None,
    ) -> Tensor:
        """Rows ``(n, .)`` through their members ``(n,)``: normalised outputs ``(n, out)``."""
        order, mean, logvar = self._sorted_output(obs, act, members)
        if sample:
            noise = torch.randn(
                mean.shape, generator=generator, dtype=mean.dtype, device=mean.device
            )
            mean = mean + noise * (0.5 * logvar).exp()
        out = torch.empty_like(mean)
        out[order] = mean
        return out

    def denormalize(self, observation: Tensor, output: Tensor) -> tuple[Tensor, Tensor | None]:
        """A normalised output ``(*batch, output_dim)`` (a member's mean or a draw) in raw units.

        Args:
            observation: ``(*batch, observation_dim)`` in the model's dtype, the state the
                delta starts from.
            output: ``(*batch, output_dim)`` normalised (delta, then reward with a head).

        Returns:
            ``(next_observation (*batch, observation_dim), reward (*batch, 1) or None)``.
        """
        obs, out = observation, output
        norm = self.normalizer
        d = self.observation_dim
        next_obs = self.frame.apply(obs, out[..., :d] * norm.delta_std + norm.delta_mean)
        if not self.reward_head:
            return next_obs, None
        return next_obs, out[..., d:] * norm.reward_std + norm.reward_mean

    def sample_elite_members(
        self, batch_shape: Sequence[int] | torch.Size, generator: torch.Generator | None = None
    ) -> Tensor:
        """Uniform draws among :attr:`elite_indices`, shape ``batch_shape`` (long)."""
        pick = torch.randint(
            self.num_elites, tuple(batch_shape), generator=generator, device=self.device
        )
        return self.elite_indices[pick]

    def predict(
        self,
        observation: Tensor,
        action: Tensor,
        num_samples: int | None = None,
        generator: torch.Generator | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Mean and std of the next observation under the elites' mixture of Gaussians.

        The same call as :meth:`DropoutWorldModel.predict
        <torchrl_ramco.modules.world_model.DropoutWorldModel.predict>`, so the multi-step
        validation (Eq. 7) runs on either model.

        Args:
            observation: ``(*batch, observation_dim)``.
            action: ``(*batch, action_dim)``.
            num_samples: ``None``: the exact moments of the uniform mixture of the elites'
                Gaussians; ``K``: the mean and (``correction=0``) std of ``K`` draws, each from a
                uniformly drawn elite's Gaussian.
            generator: randomness of the draws.

        Returns:
            ``(mean, std)``, each ``(*batch, observation_dim)``, raw units.
        """
        obs, act = self._broadcast(observation, action)
        d, std_d = self.observation_dim, self.normalizer.delta_std
        if num_samples is not None:
            k = check_int("num_samples", num_samples, minimum=1)
            shape = (k, *obs.shape[:-1])
            members = self.sample_elite_members(shape, generator)
            draws, _ = self(obs.expand(k, *obs.shape), act.expand(k, *act.shape),
                            members=members, generator=generator)  # fmt: skip
            return draws.mean(0), draws.std(0, correction=0)
        mean, logvar = self.all_members(obs, act)
        mean = mean.index_select(0, self.elite_indices)[..., :d]
        var = logvar.index_select(0, self.elite_indices)[..., :d].exp()
        mix_mean = mean.mean(0)
        mix_var = (var + mean.pow(2)).mean(0) - mix_mean.pow(2)
        next_mean = self.frame.apply(obs, mix_mean * std_d + self.normalizer.delta_mean)
        return next_mean, self.frame.apply_std(obs, mix_var.clamp_min(0).sqrt() * std_d)

    @torch.no_grad()
    def set_elites(self, holdout_loss: Tensor | Sequence[float]) -> Tensor:
        """Keeps the :attr:`num_elites` members with the lowest ``holdout_loss`` ``(E,)``.

        Returns:
            the new :attr:`elite_indices`, sorted.
        """
        loss = torch.as_tensor(holdout_loss, dtype=torch.float64).flatten()
        if loss.numel() != self.ensemble_size:
            raise ValueError(
                f"holdout_loss must have one value per member ({self.ensemble_size}), "
                f"got {loss.numel()}"
            )
        loss = torch.where(torch.isnan(loss), torch.full_like(loss, math.inf), loss)
        best = torch.argsort(loss, stable=True)[: self.num_elites].sort().values
        self.elite_indices.copy_(best.to(self.elite_indices.device))
        return self.elite_indices

    # internals ----------------------------------------------------------------------------

    def _broadcast(self, observation: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        return broadcast_inputs(
            observation, action, self.observation_dim, self.action_dim, self.dtype
        )

    def _check_members(self, members: Tensor, lead: torch.Size) -> Tensor:
        if not isinstance(members, Tensor) or members.dtype not in (torch.long, torch.int32):
            raise ValueError("members must be an integer tensor of ensemble indices")
        try:
            members = members.to(torch.long).expand(lead)
        except RuntimeError as err:
            raise ValueError(
                f"members {tuple(members.shape)} does not broadcast to the batch {tuple(lead)}"
            ) from err
        if members.numel() and (int(members.min()) < 0 or int(members.max()) >= self.ensemble_size):
            raise ValueError(f"members must lie in [0, {self.ensemble_size}), got out-of-range")
        return members.reshape(-1).to(self.device)

    # persistence --------------------------------------------------------------------------

    def config(self) -> dict[str, Any]:
        """Constructor arguments, enough to rebuild the model before ``load_state_dict``.

        :meth:`save` (weights, learned log-variance bounds, elites, normaliser), :meth:`load`
        and ``repr`` come from :class:`~torchrl_ramco.modules._persistence.ConfigPersistence`.
        """
        return {
            "observation_dim": self.observation_dim,
            "action_dim": self.action_dim,
            "ensemble_size": self.ensemble_size,
            "hidden_sizes": self.hidden_sizes,
            "activation": self.activation,
            "reward_head": self.reward_head,
            "num_elites": self.num_elites,
            "dtype": self.dtype,
            "frame": self.frame.config(),
        }

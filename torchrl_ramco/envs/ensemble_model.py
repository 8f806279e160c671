"""Imagined environment on a :class:`GaussianEnsembleWorldModel` (PETS, Chua et al. 2018)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from torch import Tensor
from torchrl.data import Categorical, TensorSpec

from torchrl_ramco._checks import check_bool, check_choice
from torchrl_ramco.envs._ensemble_particles import EnsembleParticleRollout
from torchrl_ramco.envs.imagined import LearnedModelEnv
from torchrl_ramco.envs.rewards import RewardFn, TerminationFn
from torchrl_ramco.modules.ensemble import GaussianEnsembleWorldModel

__all__ = ["EnsembleModelEnv"]

_PROPAGATIONS = ("ts1", "tsinf", "expectation")


class EnsembleModelEnv(LearnedModelEnv):
    """A batch-unlocked TorchRL env that steps a :class:`GaussianEnsembleWorldModel` (PETS).

    Each row of the input tensordict is one imagined particle. The propagation methods of PETS
    (Chua et al. 2018, sec. 5; mbrl-lib's ``propagation_method``) decide which member steps it:

    * ``"tsinf"`` (default; TS-inf, mbrl-lib's ``"fixed_model"``): one member per particle for
      the whole rollout. The member index lives in the tensordict under :attr:`member_key`
      (``"ensemble_member"``, long, shape ``(*batch,)``), declared in the state spec, so
      ``env.rollout`` carries it from step to step. :meth:`reset` keeps members found in its
      input (a planner plants its particles' members, expanded over candidates: common random
      numbers) and draws missing ones uniformly among the elites with :attr:`generator`; a step
      that finds none (TorchRL's ``CEMPlanner`` rolls out from the real tensordict without a
      reset) draws them and writes them into the input tensordict, which ``step`` updates in
      place anyway. Members found in the input must be long, ``(*batch,)`` and in
      ``[0, ensemble_size)``.
    * ``"ts1"`` (TS-1, ``"random_model"``): a fresh uniformly drawn elite for every row at
      every step, from :attr:`generator`.
    * ``"expectation"``: the mean over the elites' means, deterministic (``sample`` is
      ignored).

    With ``sample=True`` (default) the member's ``s'`` is drawn from its Gaussian (PETS'
    trajectory sampling, the aleatoric part); ``sample=False`` takes its mean. The Gaussian
    noise is drawn from :attr:`generator` in the rows' order, ``(*batch, output_dim)``, after
    the ``ts1`` member draw, so the particle path below can reproduce it exactly.

    Rewards come from a known ``reward_fn(observation, action, next_observation) -> (..., 1)``
    (the real env's) or, with ``reward_fn=None``, from the model's reward head (the member's
    reward, sampled or its mean as ``s'``). With a ``termination_fn(observation, action,
    next_observation) -> (..., 1)`` bool, a particle earns nothing after the step that ends it
    (its own reward is kept: PETS' and mbrl-lib's ``ModelEnv`` semantics), through the
    :attr:`alive_key` (``"alive"``) state flag of
    :class:`~torchrl_ramco.envs.imagined.ImaginedEnvBase`; the env itself never ends (``done``
    is always ``False``: a planner's rollout must not reset mid-horizon).

    Planners' fast interface (:mod:`~torchrl_ramco.modules.planners.imagination`,
    ``docs/architecture.md``): :meth:`particle_rollout` gives the returns of ``M`` particles per
    row from plain tensors (TS-inf: rows grouped by member once per planning call, one batched
    ensemble call per imagined step, see
    :class:`~torchrl_ramco.envs._ensemble_particles.EnsembleParticleRollout`); its ``state``
    holds the same particles' members for ``env.rollout``, so ``fast_path=True`` and
    ``fast_path=False`` give the same returns. :meth:`expected_step` is the expectation step,
    used to roll a warm-start policy through the model (RAMCO Eq. 12).

    Args:
        world_model: the ensemble.
        action_spec: unbatched action spec, e.g. ``Bounded(-1, 1, (action_dim,))``.
        observation_spec: unbatched spec of the observation entry (a leaf, or a ``Composite``
            holding it).
        reward_fn: known reward function, or ``None`` for the model's reward head.
        termination_fn: known termination rule, or ``None`` (particles never end).
        propagation: ``"tsinf"``, ``"ts1"`` or ``"expectation"``.
        sample: draw ``s'`` from the member's Gaussian (else its mean).
        generator: randomness of the member draws and of the Gaussian draws.
        device: device of the env (defaults to the model's).
        batch_size: env batch size; ``()`` (the default) accepts any tensordict batch shape.
        observation_key: the observation entry (the model's ``s``). Defaults to
            ``"observation"``.
        action_key: the action entry (the model's ``a``). Defaults to ``"action"``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded, Unbounded
        >>> model = GaussianEnsembleWorldModel(3, 2, ensemble_size=4, hidden_sizes=(16, 16))
        >>> env = EnsembleModelEnv(
        ...     model,
        ...     action_spec=Bounded(-1, 1, (2,)),
        ...     observation_spec=Unbounded((3,)),
        ...     reward_fn=lambda s, a, s2: -s2.pow(2).sum(-1, keepdim=True),
        ...     generator=torch.Generator().manual_seed(0),
        ... )
        >>> td = env.reset(TensorDict(observation=torch.zeros(6, 3), batch_size=[6]))
        >>> roll = env.rollout(4, auto_reset=False, tensordict=td)
        >>> roll["next", "reward"].shape, roll[env.member_key].shape
        (torch.Size([6, 4, 1]), torch.Size([6, 4]))
        >>> bool((roll[env.member_key] == td[env.member_key][:, None]).all())  # TS-inf
        True
    """

    member_key: NestedKey = "ensemble_member"
    """Tensordict key of each row's ensemble member (``propagation="tsinf"``)."""

    particle_rollout_class = EnsembleParticleRollout

    def __init__(
        self,
        world_model: GaussianEnsembleWorldModel,
        *,
        action_spec: TensorSpec,
        observation_spec: TensorSpec,
        reward_fn: RewardFn | None = None,
        termination_fn: TerminationFn | None = None,
        propagation: Literal["tsinf", "ts1", "expectation"] = "tsinf",
        sample: bool = True,
        generator: torch.Generator | None = None,
        device: torch.device | str | None = None,
        batch_size: Sequence[int] | torch.Size = (),
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
    ) -> None:
        if not isinstance(world_model, GaussianEnsembleWorldModel):
            raise ValueError(
                "world_model must be a GaussianEnsembleWorldModel, got "
                f"{type(world_model).__name__}"
            )
        check_choice("propagation", propagation, _PROPAGATIONS)
        check_bool("sample", sample)
        state = self._init_model_env(
            world_model, device=device, batch_size=batch_size, generator=generator,
            action_spec=action_spec, observation_spec=observation_spec, reward_fn=reward_fn,
            termination_fn=termination_fn, observation_key=observation_key,
            action_key=action_key,
        )  # fmt: skip
        self.propagation = propagation
        self.sample = sample
        if propagation == "tsinf":
            e, batch, device = world_model.ensemble_size, self.batch_size, self.device
            state[self.member_key] = Categorical(e, batch, dtype=torch.long, device=device)
        self.state_spec = state

    # reset / step -------------------------------------------------------------------------

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        out = super()._reset(tensordict)
        out.update(self._state_td(tensordict))
        return out

    def _state_td(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The state entries of ``tensordict``: checked where present, filled where missing."""
        batch = tensordict.batch_size
        state = TensorDict(batch_size=batch, device=self.device)
        keys = tensordict.keys(True)
        if self.propagation == "tsinf":
            if self.member_key in keys:
                state.set(self.member_key, self._check_members(tensordict))
            else:
                state.set(self.member_key, self.sample_members(batch))
        return state.update(self._alive_td(tensordict))

    def sample_members(self, batch_shape: Sequence[int] | torch.Size) -> Tensor:
        """Uniform elite members ``batch_shape`` (long), from :attr:`generator`."""
        return self.world_model.sample_elite_members(tuple(batch_shape), self.generator)

    def _check_members(self, tensordict: TensorDictBase) -> Tensor:
        members = tensordict.get(self.member_key)
        batch = tuple(tensordict.batch_size)
        e = self.world_model.ensemble_size
        if members.dtype != torch.long or tuple(members.shape) != batch:
            raise ValueError(
                f"{self.member_key!r} must be a long tensor of shape (*batch,) = {batch} (the "
                f"state spec), got {members.dtype} {tuple(members.shape)}"
            )
        if members.numel() and (int(members.min()) < 0 or int(members.max()) >= e):
            raise ValueError(
                f"{self.member_key!r} must hold ensemble indices in [0, {e}), got values in "
                f"[{int(members.min())}, {int(members.max())}]"
            )
        return members

    def step_condition(self, tensordict: TensorDictBase) -> Tensor | None:
        """The step's members, and the ``"alive"`` flag where a rule ends particles.

        Each row's own member (``"tsinf"``, filled where missing, else checked), fresh ones
        (``"ts1"``) or ``None`` (the expectation over the elites).
        """
        batch_shape = tensordict.batch_size
        tensordict.update(self._state_td(tensordict))
        if self.propagation == "tsinf":
            return tensordict.get(self.member_key)
        if self.propagation == "ts1":
            return self.sample_members(batch_shape)
        return None

    def predict_step(
        self, observation: Tensor, action: Tensor, members: Tensor | None = None
    ) -> tuple[Tensor, Tensor]:
        """One imagined step on plain tensors (:meth:`step` without the termination flag).

        Args:
            observation: ``(*batch, obs_dim)``.
            action: ``(*batch, A)``, broadcastable with ``observation``.
            members: ``(*batch,)`` long member per row (``"tsinf"``, ``"ts1"``); ``None``:
                the expectation over the elites.

        Returns:
            ``(next_observation (*batch, obs_dim), reward (*batch, 1))``, the observation in the
            spec's dtype; non-finite where the model diverges (never raised).
        """
        model = self.world_model
        if members is None:
            next_obs, reward = model(observation, action)
        else:
            mean, logvar = model.member_output(observation, action, members)
            next_obs, reward = model.denormalize(
                observation.to(model.dtype), self._draw(mean, logvar)
            )
        next_obs = next_obs.to(self.observation_spec[self.observation_key].dtype)
        if self.reward_fn is not None:
            reward = self.reward_fn(observation, action, next_obs)
        return next_obs, reward

    def _draw(self, mean: Tensor, logvar: Tensor) -> Tensor:
        """A member's normalised output: ``mean + eps * exp(logvar / 2)`` (``sample=True``).

        ``eps`` has ``mean``'s shape and comes from :attr:`generator` in row order.
        """
        if not self.sample:
            return mean
        noise = torch.randn(mean.shape, generator=self.generator, dtype=mean.dtype,
                            device=mean.device)  # fmt: skip
        return mean + noise * (0.5 * logvar).exp()

    # planners' fast interface (torchrl_ramco.modules.planners.imagination) ------------------

    def expected_step(
        self, observation: Tensor, action: Tensor, *, generator: torch.Generator | None = None
    ) -> Tensor:
        """``E(s')``: the mean over the elites' means (the expectation step; deterministic).

        Used to roll a warm-start policy through the model (RAMCO Eq. 12). ``generator`` is
        accepted for the :class:`~torchrl_ramco.modules.planners.imagination.ExpectedStepEnv`
        protocol and unused.
        """
        next_obs, _ = self.world_model(observation, action)
        return next_obs.to(observation.dtype)

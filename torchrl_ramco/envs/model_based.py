"""Imagined environment on a :class:`DropoutWorldModel` (paper Eq. 1 and 9)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from torch import Tensor
from torchrl.data import Composite, TensorSpec, Unbounded

from torchrl_ramco._checks import check_choice, check_int
from torchrl_ramco.envs._dropout_particles import DropoutParticleRollout
from torchrl_ramco.envs.imagined import LearnedModelEnv
from torchrl_ramco.envs.rewards import RewardFn, TerminationFn
from torchrl_ramco.modules.world_model import DropoutWorldModel

_MODES = ("fixed", "fresh", "mean")


class DropoutModelEnv(LearnedModelEnv):
    """A batch-unlocked TorchRL env that steps a :class:`DropoutWorldModel` (Eq. 1, 9).

    Each row of the input tensordict is one imagined particle. Rewards come from a known
    ``reward_fn(observation, action, next_observation) -> (..., 1)`` (the real env's
    ``reward_fn``) or, with ``reward_fn=None``, from the model's learned reward head.

    Sampling (``mode``):

    * ``"fixed"`` (default): each row carries its own dropout masks in the tensordict under
      :attr:`mask_keys` (``("dropout_masks", "layer_<l>")``, shape ``(*batch, f_l)``, or
      ``(*batch, num_samples, f_l)`` when ``num_samples > 1``), like TorchRL's
      ``ConsistentDropoutModule``. They are declared in the state spec, so ``env.rollout``
      carries them from step to step: one sampled dynamics model per particle for the whole
      horizon. :meth:`reset` keeps masks found in its input (a planner plants per-particle
      masks expanded over candidates: common random numbers) and samples missing ones with
      ``generator``; a step that finds none (e.g. TorchRL's planners roll out without a
      reset) samples them and writes them into the input tensordict, which ``step`` updates in
      place anyway. Masks found in the input must have the spec's shape and dtype.
    * ``"fresh"``: new masks per row per step; ``"mean"``: no dropout.

    TorchRL's ``CEMPlanner``/``MPPIPlanner`` expand the real tensordict to
    ``(*batch, num_candidates)`` (no particle axis) and roll out without a reset, so by default
    every (row, candidate) draws its own masks at the first step of every optimisation
    iteration: each candidate is scored under a different sampled model. :meth:`freeze_masks`
    instead samples one mask set and gives it, broadcast, to every row that has none until
    :meth:`unfreeze_masks`: all candidates of all iterations are scored under the same sampled
    model(s) (common random numbers; the original code's one mask per call shared by all rows).

    With ``num_samples = K > 1`` every step is the moment-matched step of Eq. 9 (K samples,
    a Gaussian fit, one draw); a learned reward is then the mean of the K sampled rewards.

    The model env never terminates or truncates: ``done`` is always ``False`` and
    :meth:`any_done`/:meth:`maybe_reset` are no-ops (as ``DreamerEnv``), so a planner's
    ``env.rollout`` never resets mid-horizon. With a ``termination_fn(observation, action,
    next_observation) -> (..., 1)`` bool (the real env's, e.g. Hopper's fall) a particle earns
    nothing after the step that ends it, through the :attr:`alive_key` (``"alive"``) state flag
    of :class:`~torchrl_ramco.envs.imagined.ImaginedEnvBase` (MBMF, Nagabandi et al. 2018, and
    PETS plan with the benchmark's termination). :meth:`reset` needs the observation in its
    input: imagination starts from a real state. A diverging prediction is returned as it is
    (non-finite observation and reward; planners score it ``+inf``), never raised: the model's
    own ``check_finite`` applies to direct model calls only.

    Planners' fast interface (:mod:`~torchrl_ramco.modules.planners.imagination`, documented in
    ``docs/architecture.md``): :meth:`particle_rollout` returns the discounted returns of ``M``
    particles per row for candidate action sequences from plain tensors, one batched world-model
    forward per imagined step (with fixed masks and ``K = 1``, the model's
    :meth:`~torchrl_ramco.modules.world_model.DropoutWorldModel.fixed_mask_network`); its
    ``state`` holds the same particles' masks for ``env.rollout``, so both paths agree.
    :meth:`expected_step` is the moment-matched step used to roll a warm-start policy (Eq. 12).

    Args:
        world_model: the dynamics model.
        action_spec: unbatched action spec, e.g. ``Bounded(-1, 1, (action_dim,))``.
        observation_spec: unbatched spec of ``"observation"`` (a leaf, or a ``Composite``
            holding it).
        reward_fn: known reward function, or ``None`` for the model's reward head.
        termination_fn: known termination rule, or ``None`` (particles never end).
        mode: ``"fixed"``, ``"fresh"`` or ``"mean"``.
        num_samples: dropout samples K per step (Eq. 9); ``1`` disables moment matching.
        generator: randomness of masks and moment-matched draws.
        device: device of the env (defaults to the model's).
        batch_size: env batch size; ``()`` (the default) accepts any tensordict batch shape.
        observation_key: the observation entry (the model's ``s``). Defaults to
            ``"observation"``.
        action_key: the action entry (the model's ``a``). Defaults to ``"action"``.
        expected_num_samples: dropout samples K of :meth:`expected_step` (Eq. 9 used by the
            warm start of Eq. 12; the original code used 5).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded, Unbounded
        >>> model = DropoutWorldModel(3, 2, hidden_sizes=(16, 16))
        >>> env = DropoutModelEnv(
        ...     model,
        ...     action_spec=Bounded(-1, 1, (2,)),
        ...     observation_spec=Unbounded((3,)),
        ...     reward_fn=lambda s, a, s2: -s2.pow(2).sum(-1, keepdim=True),
        ...     generator=torch.Generator().manual_seed(0),
        ... )
        >>> td = env.reset(TensorDict(observation=torch.zeros(5, 3), batch_size=[5]))
        >>> roll = env.rollout(4, auto_reset=False, tensordict=td)
        >>> roll["next", "reward"].shape, roll[env.mask_keys[1]].shape
        (torch.Size([5, 4, 1]), torch.Size([5, 4, 16]))
        >>> bool((roll[env.mask_keys[1]] == roll[env.mask_keys[1]][:, :1]).all())  # fixed
        True
    """

    particle_rollout_class = DropoutParticleRollout

    def __init__(
        self,
        world_model: DropoutWorldModel,
        *,
        action_spec: TensorSpec,
        observation_spec: TensorSpec,
        reward_fn: RewardFn | None = None,
        termination_fn: TerminationFn | None = None,
        mode: Literal["fixed", "fresh", "mean"] = "fixed",
        num_samples: int = 1,
        generator: torch.Generator | None = None,
        device: torch.device | str | None = None,
        batch_size: Sequence[int] | torch.Size = (),
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        expected_num_samples: int = 5,
    ) -> None:
        if not isinstance(world_model, DropoutWorldModel):
            raise ValueError(
                f"world_model must be a DropoutWorldModel, got {type(world_model).__name__}"
            )
        check_choice("mode", mode, _MODES)
        check_int("num_samples", num_samples, minimum=1)
        check_int("expected_num_samples", expected_num_samples, minimum=1)
        if mode == "mean" and num_samples > 1:
            raise ValueError("mode='mean' is deterministic: num_samples must be 1")
        state = self._init_model_env(
            world_model, device=device, batch_size=batch_size, generator=generator,
            action_spec=action_spec, observation_spec=observation_spec, reward_fn=reward_fn,
            termination_fn=termination_fn, observation_key=observation_key,
            action_key=action_key,
        )  # fmt: skip
        self.mode = mode
        self.num_samples = num_samples
        self.expected_num_samples = expected_num_samples
        batch, device = self.batch_size, self.device
        self._frozen: tuple[Tensor, ...] | None = None
        self.mask_keys: tuple[tuple[str, str], ...] = ()
        """Tensordict keys of the per-row dropout masks (``mode="fixed"`` only)."""
        if mode == "fixed":
            self.mask_keys = tuple(
                ("dropout_masks", f"layer_{i}") for i in range(len(world_model.in_features))
            )
            k_dims = (num_samples,) if num_samples > 1 else ()
            masks = Composite(
                {
                    key[1]: Unbounded((*batch, *k_dims, f), dtype=world_model.dtype, device=device)
                    for key, f in zip(self.mask_keys, world_model.in_features)
                },
                shape=batch,
                device=device,
            )
            state["dropout_masks"] = masks
        self.state_spec = state

    # common random numbers for TorchRL's planners ----------------------------------------

    def freeze_masks(self, batch_shape: Sequence[int] | torch.Size = ()) -> tuple[Tensor, ...]:
        """Samples one mask set and reuses it for every row without masks, until unfrozen.

        Every later :meth:`reset` or first step that finds no masks in its input takes these,
        broadcast (a view, no new draw) to ``(*tensordict.batch_size, *K, f_l)`` (``K`` only
        when ``num_samples > 1``): with ``batch_shape=()`` one sampled model is shared by all
        rows, e.g. by all candidates and all iterations of a ``CEMPlanner`` call (common random
        numbers). ``batch_shape`` must broadcast against the rows' batch shape from the right,
        e.g. ``(B, 1)`` for one model per real env row of a ``(B, num_candidates)`` batch.
        Masks already in the input (planted, or carried by a rollout) are kept. Call it again
        for a new sample (e.g. before each real step); the moment-matched draw of Eq. 9 stays
        per row.

        Args:
            batch_shape: leading shape of the frozen masks. Defaults to ``()``.

        Returns:
            the frozen masks, one ``(*batch_shape, *K, f_l)`` tensor per layer.

        Raises:
            ValueError: unless ``mode="fixed"``.
        """
        if self.mode != "fixed":
            raise ValueError(f"freeze_masks needs mode='fixed', got mode={self.mode!r}")
        shape = self._mask_batch(torch.Size(batch_shape))
        self._frozen = self.world_model.sample_masks(shape, generator=self.generator)
        return self._frozen

    def unfreeze_masks(self) -> None:
        """Back to sampling masks per row for tensordicts that hold none (the default)."""
        self._frozen = None

    @property
    def masks_frozen(self) -> bool:
        """Whether :meth:`freeze_masks` is in effect."""
        return self._frozen is not None

    # reset / step -------------------------------------------------------------------------

    def _mask_batch(self, batch_shape: torch.Size) -> tuple[int, ...]:
        k = (self.num_samples,) if self.num_samples > 1 else ()
        return (*batch_shape, *k)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        out = super()._reset(tensordict)
        if self.mask_keys:
            out.update(self._masks_td(tensordict))
        return out.update(self._alive_td(tensordict))

    def _masks_td(self, tensordict: TensorDictBase) -> TensorDictBase:
        present = [key in tensordict.keys(True) for key in self.mask_keys]
        if all(present):
            self._check_masks(tensordict)
            return tensordict.select(*self.mask_keys)
        if any(present):
            raise ValueError(
                f"tensordict holds only some of the dropout masks {self.mask_keys}: "
                "give all or none"
            )
        shape = self._mask_batch(tensordict.batch_size)
        if self._frozen is None:
            masks = self.world_model.sample_masks(shape, generator=self.generator)
        else:
            try:
                masks = tuple(m.expand(*shape, m.shape[-1]) for m in self._frozen)
            except RuntimeError as err:
                raise ValueError(
                    f"frozen masks {tuple(self._frozen[0].shape[:-1])} do not broadcast to the "
                    f"tensordict's batch shape {tuple(tensordict.batch_size)}"
                ) from err
        return TensorDict(dict(zip(self.mask_keys, masks)), batch_size=tensordict.batch_size)

    def _check_masks(self, tensordict: TensorDictBase) -> None:
        """Planted masks must match the state spec: ``(*batch, *K, f_l)``, model dtype."""
        lead = len(tensordict.batch_size)
        for key, f in zip(self.mask_keys, self.world_model.in_features):
            mask = tensordict.get(key, None)
            if mask is None:
                raise ValueError(
                    f"tensordict holds only some of the dropout masks {self.mask_keys}: "
                    "give all or none"
                )
            want = (*self._mask_batch(torch.Size()), f)
            if tuple(mask.shape[lead:]) != want or mask.dtype != self.world_model.dtype:
                raise ValueError(
                    f"mask {key} must have shape (*batch, {', '.join(map(str, want))}) and "
                    f"dtype {self.world_model.dtype} (the state spec), got "
                    f"{tuple(mask.shape)} {mask.dtype}"
                )

    def step_condition(self, tensordict: TensorDictBase) -> tuple[Tensor, ...] | None:
        """The step's dropout masks, and the ``"alive"`` flag where a rule ends particles.

        With ``mode="fixed"`` the masks are filled from :attr:`generator` where the input has
        none, else checked; ``None`` otherwise.
        """
        masks = None
        if self.mask_keys:
            if self.mask_keys[0] not in tensordict.keys(True):
                tensordict.update(self._masks_td(tensordict))
            else:
                self._check_masks(tensordict)
            masks = tuple(tensordict.get(key) for key in self.mask_keys)
        if self.termination_fn is not None:
            tensordict.update(self._alive_td(tensordict))
        return masks

    def predict_step(
        self, observation: Tensor, action: Tensor, masks: Sequence[Tensor] | None = None
    ) -> tuple[Tensor, Tensor]:
        """One imagined step on plain tensors: :meth:`step` without a tensordict or termination.

        Args:
            observation: ``(*batch, obs_dim)``.
            action: ``(*batch, A)``, broadcastable with ``observation``.
            masks: with ``mode="fixed"``, one tensor per layer broadcastable to
                ``(*batch, *K, f_l)``; else ``None``.

        Returns:
            ``(next_observation (*batch, obs_dim), reward (*batch, 1))``, the observation in the
            spec's dtype; non-finite where the model diverges (never raised).
        """
        model, gen = self.world_model, self.generator
        head = self.reward_fn is None
        if self.num_samples > 1:
            samples, rewards = model.sample_next(
                observation, action, self.num_samples, masks=masks, generator=gen,
                check_finite=False,
            )  # fmt: skip
            next_obs = model.moment_match(samples, gen)
            reward = rewards.mean(-2) if head else None
        elif head:
            next_obs, reward = model.step_with_reward(
                observation, action, mode=self.mode, masks=masks, generator=gen,
                check_finite=False,
            )  # fmt: skip
        else:
            next_obs = model(
                observation, action, mode=self.mode, masks=masks, generator=gen,
                check_finite=False,
            )  # fmt: skip
        next_obs = next_obs.to(self.observation_spec[self.observation_key].dtype)
        if not head:
            reward = self.reward_fn(observation, action, next_obs)
        return next_obs, reward

    # planners' fast interface (torchrl_ramco.modules.planners.imagination) ------------------

    def expected_step(
        self, observation: Tensor, action: Tensor, *, generator: torch.Generator | None = None
    ) -> Tensor:
        """``E(s')`` by the moment-matched step of Eq. 9 with :attr:`expected_num_samples`.

        Fresh masks and the Gaussian draw come from ``generator`` (``None``: the env's). Used
        to roll a warm-start policy through the model (Eq. 12).
        """
        gen = self.generator if generator is None else generator
        obs = self.world_model.moment_matched_step(
            observation, action, self.expected_num_samples, generator=gen, check_finite=False
        )
        return obs.to(observation.dtype)

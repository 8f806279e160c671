"""The base of imagined envs: rollouts start from a real observation and never end.

Shared by :class:`~torchrl_ramco.envs.model_based.DropoutModelEnv`,
:class:`~torchrl_ramco.envs.ensemble_model.EnsembleModelEnv` and the oracle envs
(:mod:`~torchrl_ramco.envs.oracle`); a user's own model env may build on it too. The two model
envs share here their spec and reward checks, the optional ``termination_fn`` (an ``"alive"``
state flag instead of ``done``); :class:`LearnedModelEnv` adds what only the learned ones share:
the outline of a step around their ``step_condition`` and ``predict_step``, the planners' fast
path (``particle_rollout`` of their ``particle_rollout_class``) and seeding.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from torch import Tensor, nn
from torchrl.data import Categorical, Composite, TensorSpec, Unbounded
from torchrl.envs import EnvBase
from torchrl.envs.model_based import ModelBasedEnvBase

from torchrl_ramco._checks import check_device, check_entries, check_int
from torchrl_ramco.envs.rewards import RewardFn, TerminationFn, known_env_fn

__all__ = ["ImaginedEnvBase", "LearnedModelEnv"]

_DONE_KEYS = ("done", "terminated", "truncated")


class ImaginedEnvBase(ModelBasedEnvBase):
    """A model env whose rollouts start from a real observation and never end.

    Shared by :class:`~torchrl_ramco.envs.model_based.DropoutModelEnv` and the oracle envs:
    :meth:`reset` needs the observation entries of the spec (``observation_keys``) in its
    input, ``done``/``terminated``/``truncated`` are always ``False`` and
    :meth:`any_done`/:meth:`maybe_reset` are no-ops (as TorchRL's ``DreamerEnv``), so a
    planner's ``env.rollout`` never resets mid-horizon.

    Termination (the model envs; PETS, Chua et al. 2018, and mbrl-lib's ``ModelEnv``): with a
    ``termination_fn(observation, action, next_observation) -> (..., 1)`` bool a particle earns
    nothing after the step that ends it (its own reward is kept), while the env still never
    ends. Each row carries an :attr:`alive_key` entry (``"alive"``, bool ``(*batch, 1)``, in the
    state spec; ``True`` where missing): a step multiplies its reward by the flag it finds
    (``where``, so a diverged dead particle adds ``0``, not ``nan``), then writes the updated
    flag both to ``("next", "alive")`` and over the input's ``"alive"`` (TorchRL's ``step_mdp``
    carries state entries from the step's input, so in an ``env.rollout`` record the root
    ``"alive"`` of step ``t`` is the flag *after* it). The particle paths apply the same rule
    with :meth:`apply_termination`.
    """

    alive_key: NestedKey = "alive"
    """Tensordict key of each row's survival flag (with a ``termination_fn``)."""
    termination_fn: TerminationFn | None = None
    """The termination rule, or ``None`` (particles never end)."""

    @staticmethod
    def _from_env_arguments(
        env: EnvBase,
        world_model: nn.Module,
        reward_fn: RewardFn | None,
        termination_fn: TerminationFn | None,
        kwargs: dict[str, Any],
    ) -> dict[str, Any]:
        """Constructor arguments of a model env built from a real env's (unbatched) specs.

        The ``from_env`` of :class:`~torchrl_ramco.envs.model_based.DropoutModelEnv` and
        :class:`~torchrl_ramco.envs.ensemble_model.EnsembleModelEnv`. ``reward_fn=None`` takes
        ``env.reward_fn`` when the env can compute its reward from observations
        (:func:`~torchrl_ramco.envs.rewards.known_env_fn`), else ``None`` (the model's reward
        head; an error without one). ``termination_fn=None`` takes ``env.termination_fn`` the
        same way (:class:`~torchrl_ramco.envs.gym.GymTaskEnv` has one for the ids of
        :data:`~torchrl_ramco.envs.rewards.TERMINATION_FNS`), else ``None``: imagined particles
        never end. The observation entry is the env's only observation key
        (``observation_key=`` in ``kwargs`` picks one of several), the action entry the env's
        ``action_key``. ``world_model`` needs ``dtype`` and ``reward_head``; ``kwargs`` are
        passed on.
        """
        kwargs = dict(kwargs)
        index = (0,) * len(env.batch_size)
        action_spec = env.full_action_spec[env.action_key]
        kwargs.setdefault("action_key", env.action_key)
        key = kwargs.pop("observation_key", None)
        if key is None:
            keys = env.observation_keys
            key = keys[0] if len(keys) == 1 else "observation"
        observation_spec = env.observation_spec[key]
        if index:
            action_spec, observation_spec = action_spec[index], observation_spec[index]
        probe = {"observation_key": key, "dtype": world_model.dtype}
        if reward_fn is None:
            reward_fn = known_env_fn(env, "reward_fn", **probe)
            if reward_fn is None and not world_model.reward_head:
                raise ValueError(
                    f"{type(env).__name__}.reward_fn is unavailable (absent, or it raises "
                    "NotImplementedError) and the world model has no reward head (build it "
                    "with reward_head=True)"
                )
        if termination_fn is None:
            termination_fn = known_env_fn(env, "termination_fn", **probe)
        return {
            "action_spec": action_spec,
            "observation_spec": observation_spec,
            "reward_fn": reward_fn,
            "termination_fn": termination_fn,
            "observation_key": key,
            **kwargs,
        }

    def _set_model_specs(
        self,
        *,
        action_spec: TensorSpec,
        observation_spec: TensorSpec,
        reward_fn: RewardFn | None,
        termination_fn: TerminationFn | None,
        observation_key: NestedKey,
        action_key: NestedKey,
    ) -> Composite:
        """Checks and sets what both model envs take alike; returns their start of a state spec.

        Sets :attr:`reward_fn`, :attr:`termination_fn`, :attr:`observation_key`, the
        observation, action, reward and done specs (batched by ``self.batch_size``, on
        ``self.device``). The returned state spec holds :attr:`alive_key` with a
        ``termination_fn``; the subclass adds its own entries and assigns it.

        Raises:
            ValueError: for a non-callable ``reward_fn``/``termination_fn``, ``reward_fn=None``
                with a world model without a reward head, or specs whose last dim is not the
                world model's ``observation_dim``/``action_dim``.
        """
        world_model = self.world_model
        for name, fn in (("reward_fn", reward_fn), ("termination_fn", termination_fn)):
            if fn is not None and not callable(fn):
                raise ValueError(f"{name} must be callable or None, got {type(fn).__name__}")
        if reward_fn is None and not world_model.reward_head:
            raise ValueError(
                "reward_fn is None and the world model has no reward head "
                "(build it with reward_head=True or pass the env's reward_fn)"
            )
        if isinstance(observation_spec, Composite):
            observation_spec = observation_spec[observation_key]
        obs_dim, act_dim = world_model.observation_dim, world_model.action_dim
        if observation_spec.shape[-1:] != (obs_dim,):
            raise ValueError(
                f"observation_spec must have shape ({obs_dim},), "
                f"got {tuple(observation_spec.shape)}"
            )
        if action_spec.shape[-1:] != (act_dim,):
            raise ValueError(
                f"action_spec must have shape ({act_dim},), got {tuple(action_spec.shape)}"
            )
        self.reward_fn = reward_fn
        self.termination_fn = termination_fn
        self.observation_key = observation_key
        batch, device = self.batch_size, self.device
        obs_spec = observation_spec.clone().to(device).expand(*batch, obs_dim)
        self.observation_spec = Composite({observation_key: obs_spec}, shape=batch, device=device)
        act_spec = action_spec.clone().to(device).expand(*batch, act_dim)
        self.full_action_spec = Composite({action_key: act_spec}, shape=batch, device=device)
        self.reward_spec = Unbounded((*batch, 1), dtype=obs_spec.dtype, device=device)
        self._set_done_spec()
        state = Composite(shape=batch, device=device)
        if termination_fn is not None:
            state[self.alive_key] = Categorical(2, (*batch, 1), dtype=torch.bool, device=device)
        return state

    def _set_done_spec(self) -> None:
        batch, device = self.batch_size, self.device
        flag = Categorical(2, (*batch, 1), dtype=torch.bool, device=device)
        self.full_done_spec = Composite(
            {k: flag.clone() for k in _DONE_KEYS}, shape=batch, device=device
        )

    def any_done(self, tensordict: TensorDictBase) -> bool:
        """Always ``False``: imagined rollouts never terminate (no reset mid-horizon)."""
        return False

    def maybe_reset(self, tensordict: TensorDictBase) -> TensorDictBase:
        """No-op: imagined rollouts need no partial resets."""
        return tensordict

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        keys = self.observation_keys
        if tensordict is None or any(k not in tensordict.keys(True, True) for k in keys):
            raise ValueError(
                f"{type(self).__name__}.reset needs a tensordict with the observation entries "
                f"{keys}: imagined rollouts start from a real state"
            )
        batch_shape = tensordict.batch_size
        obs = {k: tensordict.get(k).to(self.observation_spec[k].dtype) for k in keys}
        out = TensorDict(obs, batch_size=batch_shape, device=self.device)
        return out.update(self._done_td(batch_shape))

    def check_observation(self, tensordict: TensorDictBase, what: str | None = None) -> None:
        """Raise ``ValueError`` unless every observation entry has the spec's shape and dtype."""
        check_entries(
            tensordict, self.observation_spec, self.observation_keys, what or type(self).__name__
        )

    def _done_td(self, batch_shape: torch.Size) -> TensorDictBase:
        shape = (*batch_shape, 1)
        flags = {k: torch.zeros(shape, dtype=torch.bool, device=self.device) for k in _DONE_KEYS}
        return TensorDict(flags, batch_size=batch_shape)

    # termination (model envs with a termination_fn) -----------------------------------------

    def _alive_td(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The checked :attr:`alive_key` of ``tensordict``, all ``True`` where missing.

        Empty without a ``termination_fn``.

        Raises:
            ValueError: unless a present flag is bool ``(*batch, 1)``.
        """
        batch = tensordict.batch_size
        out = TensorDict(batch_size=batch, device=self.device)
        if self.termination_fn is None:
            return out
        if self.alive_key not in tensordict.keys(True):
            return out.set(self.alive_key, self.all_alive(batch))
        alive = tensordict.get(self.alive_key)
        want = (*batch, 1)
        if alive.dtype != torch.bool or tuple(alive.shape) != want:
            raise ValueError(
                f"{self.alive_key!r} must be a bool tensor of shape (*batch, 1) = {want} (the "
                f"state spec), got {alive.dtype} {tuple(alive.shape)}"
            )
        return out.set(self.alive_key, alive)

    def all_alive(self, batch_shape: torch.Size | tuple[int, ...]) -> Tensor:
        """The flag of rows that have not ended: all ``True``, bool ``(*batch_shape, 1)``."""
        return torch.ones(*batch_shape, 1, dtype=torch.bool, device=self.device)

    def apply_termination(
        self, observation: Tensor, action: Tensor, next_observation: Tensor, reward: Tensor,
        alive: Tensor,
    ) -> tuple[Tensor, Tensor]:  # fmt: skip
        """``(reward where alive else 0, alive & ~termination_fn(...))``, shapes ``(*batch, 1)``.

        Raises:
            ValueError: if ``termination_fn`` does not return a bool tensor.
        """
        ended = self.termination_fn(observation, action, next_observation)
        if not isinstance(ended, Tensor) or ended.dtype != torch.bool:
            raise ValueError(
                "termination_fn must return a bool tensor (..., 1), got "
                f"{getattr(ended, 'dtype', type(ended).__name__)}"
            )
        reward = torch.where(alive, reward, torch.zeros_like(reward))
        return reward, alive & ~ended.expand_as(alive)

    def _terminate_step(
        self, tensordict: TensorDictBase, next_observation: Tensor, reward: Tensor,
        out: TensorDictBase,
    ) -> Tensor:  # fmt: skip
        """A step's termination: the reward ``(*batch, 1)`` to record; updates the flags.

        Reads the flag of ``tensordict`` (filled by :meth:`_alive_td`), writes the new one over
        it (``step_mdp`` carries it from the input) and into ``out``. No-op without a rule.
        """
        if self.termination_fn is None:
            return reward
        observation = tensordict.get(self.observation_key)
        action = tensordict.get(self.action_key)
        alive = tensordict.get(self.alive_key)
        reward, alive = self.apply_termination(observation, action, next_observation, reward,
                                                alive)  # fmt: skip
        tensordict.set(self.alive_key, alive)
        out.set(self.alive_key, alive)
        return reward


class LearnedModelEnv(ImaginedEnvBase):
    """The template of an imagined env on a learned world model (dropout MLP, ensemble).

    A subclass implements :meth:`step_condition` (what its step needs besides the observation
    and action: dropout masks, ensemble members) and :meth:`predict_step` (one step on plain
    tensors), and names its planners' fast path in :attr:`particle_rollout_class`; ``step``
    (:meth:`_step`: fill the done flags, the condition, the prediction, termination), the fast
    path's construction (:meth:`particle_rollout`) and seeding are this class's.
    """

    particle_rollout_class: type | None = None
    """The fast path of :meth:`particle_rollout`: ``cls(env, tensordict, num_particles,
    generator)`` (a :class:`~torchrl_ramco.modules.planners.imagination.ParticleRollout`)."""
    generator: torch.Generator | None = None
    """The env's own generator (seeded by :meth:`set_seed`; the global RNG is left alone)."""

    def _init_model_env(
        self,
        world_model: nn.Module,
        *,
        device: Any,
        batch_size: Any,
        generator: torch.Generator | None,
        **specs: Any,
    ) -> Composite:
        """The constructors' common part: the module, device, batch, generator and specs.

        ``device`` ``None`` is the model's; ``specs`` go to :meth:`_set_model_specs`, whose
        state spec is returned for the subclass to add its own entries.
        """
        device = check_device(device) if device is not None else world_model.device
        ModelBasedEnvBase.__init__(
            self, world_model, device=device, batch_size=torch.Size(batch_size),
            allow_done_after_reset=True,
        )  # fmt: skip
        self.generator = generator
        return self._set_model_specs(**specs)

    @classmethod
    def from_env(
        cls,
        env: EnvBase,
        world_model: nn.Module,
        reward_fn: RewardFn | None = None,
        termination_fn: TerminationFn | None = None,
        **kwargs: Any,
    ) -> LearnedModelEnv:
        """Builds the model env with the (unbatched) specs of a real env.

        Uses ``env.reward_fn`` when ``reward_fn`` is ``None`` and the env can compute its
        reward from observations (:func:`~torchrl_ramco.envs.rewards.known_env_fn`: its
        ``reward_fn`` does not raise ``NotImplementedError``); otherwise the model's reward
        head. Likewise ``env.termination_fn`` when ``termination_fn`` is ``None`` and the env
        has a working one (:class:`~torchrl_ramco.envs.gym.GymTaskEnv` takes it from
        :data:`~torchrl_ramco.envs.rewards.TERMINATION_FNS`), else none (particles never end).
        The observation entry is the env's only observation key (``observation_key=`` picks
        one of several), the action entry the env's ``action_key``. ``kwargs`` go to the
        constructor.
        """
        args = cls._from_env_arguments(env, world_model, reward_fn, termination_fn, kwargs)
        return cls(world_model, **args)

    def step_condition(self, tensordict: TensorDictBase) -> Any:
        """What ``predict_step`` needs besides the observation and action, for this step.

        Fills (or checks) the model's state entries of ``tensordict`` in place, as a reset
        would have (``step`` updates its input anyway, and ``step_mdp`` carries them), and
        returns the condition (``DropoutModelEnv``: the dropout masks; ``EnsembleModelEnv``:
        the members).
        """
        raise NotImplementedError(f"{type(self).__name__} implements no step_condition")

    def predict_step(
        self, observation: Tensor, action: Tensor, condition: Any = None
    ) -> tuple[Tensor, Tensor]:
        """One imagined step on plain tensors: ``(next_observation, reward (*batch, 1))``."""
        raise NotImplementedError(f"{type(self).__name__} implements no predict_step")

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(self.observation_key)
        action = tensordict.get(self.action_key)
        batch_shape = tensordict.batch_size
        if "done" not in tensordict.keys():
            # First step without a reset (TorchRL's planners roll out from the real td): fill
            # what a reset would have, in the input that ``step`` updates in place anyway, so
            # that every step of the rollout has the same keys and step_mdp carries the state.
            tensordict.update(self._done_td(batch_shape))
        condition = self.step_condition(tensordict)
        next_obs, reward = self.predict_step(obs, action, condition)
        reward = reward.to(self.reward_spec.dtype).expand(*batch_shape, 1)
        out = TensorDict(batch_size=batch_shape, device=self.device)
        reward = self._terminate_step(tensordict, next_obs, reward, out)
        out.set(self.observation_key, next_obs)
        out.set("reward", reward)
        return out.update(self._done_td(batch_shape))

    # planners' fast interface (torchrl_ramco.modules.planners.imagination) ------------------

    def particle_rollout(
        self,
        tensordict: TensorDictBase,
        num_particles: int,
        *,
        generator: torch.Generator | None = None,
    ) -> Any:
        """``num_particles`` imagined particles from each row of ``tensordict`` (fast path).

        Each particle is one sampled dynamics model (the class docstring of
        :attr:`particle_rollout_class` says what it samples), drawn at first use from
        ``generator`` (``None``: the env's) and shared by every candidate and every generation
        of a planning call (common random numbers).

        Raises:
            ValueError: if the observation entry is missing or has the wrong shape or dtype.
        """
        check_int("num_particles", num_particles, minimum=1)
        self.check_observation(tensordict, f"{type(self).__name__}.particle_rollout")
        if self.particle_rollout_class is None:
            raise NotImplementedError(f"{type(self).__name__} has no particle_rollout_class")
        gen = self.generator if generator is None else generator
        return self.particle_rollout_class(self, tensordict, num_particles, gen)

    def _set_seed(self, seed: int | None) -> None:
        """Seeds :attr:`generator` (creating one if needed); the global RNG is left alone."""
        if seed is None:
            return
        if self.generator is None:
            self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(int(seed))

    def accumulate_returns(
        self,
        observation: Tensor,
        weights: Tensor,
        step: Callable[[Tensor, int], tuple[Tensor, Tensor, Tensor | None]],
        returns: Tensor,
    ) -> Tensor:
        """Add the discounted imagined returns of rows to ``returns`` (in place).

        The one loop of every particle path (the dropout and ensemble fast paths).

        Args:
            observation: the rows' start states ``(*rows, obs_dim)``.
            weights: ``(H,)``, the weight of step ``t`` (``discount ** t``).
            step: ``(observation, t) -> (action, next_observation, reward)``, the model's step
                ``t`` of the rows; ``reward`` ``None`` means the env's ``reward_fn`` scores it.
            returns: ``(*rows,)``, added to in place (a view of a larger tensor is fine).

        A ``termination_fn`` zeroes every reward after the step that ends a row
        (:meth:`apply_termination`), as ``step`` does.

        Returns:
            ``returns``.
        """
        dtype = self.observation_spec[self.observation_key].dtype
        alive = None if self.termination_fn is None else self.all_alive(observation.shape[:-1])
        obs = observation
        for t in range(weights.shape[0]):
            act, next_obs, reward = step(obs, t)
            next_obs = next_obs.to(dtype)
            if reward is None:
                reward = self.reward_fn(obs, act, next_obs)
            reward = reward.to(returns.dtype)
            if alive is not None:
                reward, alive = self.apply_termination(obs, act, next_obs, reward, alive)
            returns += weights[t] * reward.expand(*returns.shape, 1).squeeze(-1)
            obs = next_obs
        return returns

"""Eidos: an MDP/POMDP made of random, never-trained neural networks (paper sec. 5.2, Fig. 4)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from torchrl_ramco._checks import (
    ArgumentError,
    check_action,
    check_batch_size,
    check_device,
    check_float,
    check_int,
    check_optional_float,
)
from torchrl_ramco.envs._eidos_world import EidosHazard, EidosWorld


def _snr_factor(name: str, snr_db: float | None) -> float | None:
    """``10^(-SNR/20)``: noise std per unit of signal RMS, or ``None`` for no noise."""
    snr_db = check_optional_float(name, snr_db)
    return None if snr_db is None else 10.0 ** (-snr_db / 20.0)


def add_snr_noise(signal: Tensor, factor: float | None, generator: torch.Generator) -> Tensor:
    """``signal`` plus Gaussian noise of RMS ``factor`` x the signal's RMS, per vector.

    The noise of :class:`EidosEnv` (``*_snr_db``; ``factor`` from the SNR) and of the oracle
    that draws it; ``None`` returns ``signal`` unchanged.
    """
    if factor is None:
        return signal
    # factor * RMS = factor / sqrt(n) * ||signal||_2, per vector.
    std = torch.linalg.vector_norm(signal, dim=-1, keepdim=True)
    noise = torch.randn(signal.shape, generator=generator, device=signal.device, dtype=signal.dtype)
    return torch.addcmul(signal, noise, std, value=factor / math.sqrt(signal.shape[-1]))


class EidosEnv(EnvBase):
    """Eidos, a pseudo-environment of two random neural networks (Yu & Rosendo 2021, sec. 5.2).

    A seeded random dynamics network ``s' = f(s, a)`` (MLP[hidden tanh, hidden tanh, linear] on
    ``concat(s, a)``, next state directly) and reward network ``r(s, a)`` (MLP[hidden tanh,
    1 tanh], so ``r`` is in (-1, 1)), Glorot-uniform weights, zero biases, never trained (Fig. 4).
    ``s0 = clip(N(0, I), -1, 1)``; actions in ``[-1, 1]^action_dim``; episodes are truncated after
    ``max_steps`` steps and never terminate. Actions outside the box (TorchRL does not project
    them) are clipped to ``[-1, 1]`` inside the dynamics and the reward (as MuJoCo clamps
    controls): the MDP's action set is the box. The tensordict keeps the action as given.

    The observation is ``observation_dim`` state dims drawn at random without repetition from the
    world's generator (a random permutation of all dims when ``observation_dim`` is ``None``, as in
    the original code; a POMDP when smaller). Additive white Gaussian noise of std
    ``RMS(signal) / 10^(SNR/20)``, the RMS taken per vector, is optional on the state (process
    noise, added to ``f(s, a)`` and fed back), the observation and the reward (``RMS = |r|``).
    The default puts 60 dB on the *observation*, as the original code did; the paper's text
    (sec. 5.2) says state noise at 60 dB: ``state_snr_db=60.0, observation_snr_db=None``.

    The world is drawn on CPU in float64 from ``world_seed`` and cast to float32 before moving to
    ``device``: the same seed is the same world on every machine and device. The episode RNG
    (initial states and noise) is a separate ``torch.Generator`` on ``device``, seeded by
    :meth:`set_seed` (until then from one draw of torch's global RNG). The hidden state and the
    per-episode step counts live in the env (see :attr:`true_state`), not in the tensordict.

    :attr:`reward_fn_is_exact` says whether :meth:`reward_fn` reproduces the env's reward (see
    there): ``True`` only when every state dim is observed without observation or reward noise.

    **Hazard** (off by default; not in the paper: a risk study's test case, docs/envs.md).
    With ``hazard_dims = k >= 1`` a half-space ``H`` of the state
    (:class:`~torchrl_ramco.envs._eidos_world.EidosHazard`), drawn from ``world_seed`` on a
    generator of its own, costs ``hazard_penalty`` on every step whose *next* state lies in
    it: ``r = r(s, a) - hazard_penalty * 1[s' in H]``. ``H``'s normal lies in the ``k`` dims in
    which a reward-greedy controller's state settles farthest from the origin, its boundary at
    ``hazard_offset`` of the way from the origin to that point: the region sits where
    maximising the reward leads, so avoiding it costs reward. :meth:`reward_fn` includes the
    penalty, :meth:`in_hazard` and :meth:`hazard_steps` read it off observations (exact when
    they are noise-free, as in ``conf/env/eidos_hazard.yaml``: the paper's 60 dB on the state
    and none on the observation). ``hazard_dims=0`` builds the same env, bit for bit, as before
    the option existed.

    Keys: ``"observation"`` ``(*batch, observation_dim)`` float32, ``"action"``
    ``Bounded(-1, 1, (*batch, action_dim))``, ``("next", "reward")`` ``(*batch, 1)``,
    ``"done"``/``"terminated"``/``"truncated"`` ``(*batch, 1)`` bool. ``batch_size=(B,)`` steps B
    independent episodes of the same world in one batched forward; ``"_reset"`` masks reset a
    subset of them.

    Args:
        state_dim: ``d_s``, state dimensions.
        action_dim: ``d_a``, action dimensions (10 in the paper).
        observation_dim: ``d_o <= d_s``; ``None`` observes every state dim.
        hidden_dim: width of the hidden layers of both networks.
        state_snr_db: SNR_s of the process noise, or ``None``.
        observation_snr_db: SNR_o of the observation noise, or ``None``.
        reward_snr_db: SNR_r of the reward noise, or ``None``.
        max_steps: episode length; ``truncated`` is set at this step.
        world_seed: seed of the random networks and of the observed subset (and of the hazard).
        batch_size: leading batch shape, e.g. ``(256,)``.
        device: torch device of the env, default CPU.
        hazard_dims: ``k``, state dims of the hazard half-space's normal (``0 <= k <=
            state_dim``); 0: no hazard.
        hazard_offset: where the hazard's boundary lies between the origin (0) and the point a
            reward-greedy controller settles at (1); ``> 0``; below 1 that point is inside.
        hazard_penalty: subtracted from the reward of each step that ends in the hazard;
            ``>= 0`` (0 marks the region without a cost: how often an unaware controller enters).

    Raises:
        ValueError: naming the argument for dims or ``max_steps`` < 1, ``observation_dim >
            state_dim``, batch sizes < 1, an unusable device, a non-finite SNR or a hazard
            argument out of range.

    Examples:
        >>> from torchrl.envs.utils import check_env_specs
        >>> env = EidosEnv(state_dim=6, action_dim=2, hidden_dim=16, batch_size=(4,))
        >>> check_env_specs(env, seed=0)
        >>> _ = env.set_seed(0)
        >>> rollout = env.rollout(100)
        >>> rollout.shape, rollout["next", "observation"].shape
        (torch.Size([4, 100]), torch.Size([4, 100, 6]))
        >>> done = rollout["next", "done"].squeeze(-1)
        >>> done[:, -1].all().item(), done[:, :-1].any().item()
        (True, False)
        >>> exact = EidosEnv(state_dim=6, action_dim=2, hidden_dim=16, observation_snr_db=None)
        >>> td = exact.rollout(3)
        >>> r = exact.reward_fn(td["observation"], td["action"], td["next", "observation"])
        >>> torch.allclose(r, td["next", "reward"], atol=1e-6)
        True

        With a hazard the reward function includes the penalty:

        >>> hazard = EidosEnv(state_dim=6, action_dim=2, hidden_dim=16, observation_snr_db=None,
        ...                   hazard_dims=2, hazard_offset=0.2, hazard_penalty=10.0)
        >>> td = hazard.rollout(20)
        >>> r = hazard.reward_fn(td["observation"], td["action"], td["next", "observation"])
        >>> torch.allclose(r, td["next", "reward"], atol=1e-6)
        True
        >>> steps = hazard.hazard_steps(td.unsqueeze(0))
        >>> bool(steps == hazard.in_hazard(td["next", "observation"]).sum())
        True
    """

    def __init__(
        self,
        state_dim: int = 10,
        action_dim: int = 10,
        observation_dim: int | None = None,
        hidden_dim: int = 512,
        state_snr_db: float | None = None,
        observation_snr_db: float | None = 60.0,
        reward_snr_db: float | None = None,
        max_steps: int = 100,
        world_seed: int = 0,
        batch_size: Sequence[int] | torch.Size = (),
        device: torch.device | str | None = None,
        hazard_dims: int = 0,
        hazard_offset: float = 0.7,
        hazard_penalty: float = 10.0,
    ) -> None:
        state_dim = check_int("state_dim", state_dim, minimum=1)
        action_dim = check_int("action_dim", action_dim, minimum=1)
        hidden_dim = check_int("hidden_dim", hidden_dim, minimum=1)
        max_steps = check_int("max_steps", max_steps, minimum=1)
        if observation_dim is None:
            observation_dim = state_dim
        observation_dim = check_int("observation_dim", observation_dim, minimum=1)
        if observation_dim > state_dim:
            raise ArgumentError(
                "observation_dim", f" ({observation_dim}) must not exceed state_dim ({state_dim})"
            )
        world_seed = check_int("world_seed", world_seed)
        hazard_dims = check_int("hazard_dims", hazard_dims, minimum=0)
        if hazard_dims > state_dim:
            raise ArgumentError(
                "hazard_dims", f" ({hazard_dims}) must not exceed state_dim ({state_dim})"
            )
        hazard_offset = check_float("hazard_offset", hazard_offset, low=0.0, low_open=True)
        hazard_penalty = check_float("hazard_penalty", hazard_penalty, low=0.0)
        self._state_noise = _snr_factor("state_snr_db", state_snr_db)
        self._obs_noise = _snr_factor("observation_snr_db", observation_snr_db)
        self._reward_noise = _snr_factor("reward_snr_db", reward_snr_db)
        batch_size = check_batch_size(batch_size)
        device = check_device(device)
        super().__init__(device=device, batch_size=batch_size)

        self.state_dim, self.action_dim = state_dim, action_dim
        self.observation_dim, self.hidden_dim = observation_dim, hidden_dim
        self.max_steps, self.world_seed = max_steps, world_seed
        self.state_snr_db, self.observation_snr_db = state_snr_db, observation_snr_db
        self.reward_snr_db = reward_snr_db
        world = EidosWorld(state_dim, action_dim, observation_dim, hidden_dim, world_seed)
        self.hazard_dims, self.hazard_offset = hazard_dims, hazard_offset
        self.hazard_penalty = hazard_penalty
        self.hazard: EidosHazard | None = None
        """The hazard region (``None`` without one), on the env's device."""
        if hazard_dims:
            # Drawn on CPU before the world moves, on a generator of its own.
            self.hazard = EidosHazard(
                world, hazard_dims, hazard_offset, hazard_penalty, world_seed
            ).to(self.device)
        self.world = world.to(self.device)

        f32, bs = torch.float32, tuple(batch_size)
        self.observation_spec = Composite(
            observation=Unbounded(shape=(*bs, observation_dim), dtype=f32, device=self.device),
            shape=batch_size,
        )
        self.action_spec = Bounded(
            -1.0, 1.0, shape=(*bs, action_dim), dtype=f32, device=self.device
        )
        self.reward_spec = Unbounded(shape=(*bs, 1), dtype=f32, device=self.device)
        flag = Categorical(2, shape=(*bs, 1), dtype=torch.bool, device=self.device)
        self.done_spec = Composite(
            done=flag.clone(), terminated=flag.clone(), truncated=flag, shape=batch_size
        )

        self.reward_fn_is_exact: bool = (
            observation_dim == state_dim and self._obs_noise is None and self._reward_noise is None
        )
        """Whether :meth:`reward_fn` equals the env's reward on every transition."""
        self._true_state = torch.zeros(*bs, state_dim, device=self.device)
        self._step_count = torch.zeros(*bs, 1, dtype=torch.long, device=self.device)
        self._generator = torch.Generator(device=self.device)
        # Reads (never seeds) the global RNG: seed torch once in the caller for repeatable runs.
        self._generator.manual_seed(int(torch.randint(0, 2**62, ()).item()))

    @property
    def true_state(self) -> Tensor:
        """A copy of the hidden MDP state ``(*batch, state_dim)`` behind the observation."""
        return self._true_state.clone()

    def _noisy(self, signal: Tensor, factor: float | None) -> Tensor:
        return add_snr_noise(signal, factor, self._generator)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        state = self._true_state
        action = check_action(tensordict.get("action"), self.action_spec.shape, "EidosEnv")
        action = action.clamp(-1.0, 1.0)  # the action box (class docstring)
        next_state, reward = self.world.step(state, action)
        next_state = self._noisy(next_state, self._state_noise)
        reward = self._noisy(reward, self._reward_noise)
        stepped = tensordict.get("_step", None)
        # In-place updates: assigning attributes of an nn.Module costs more than the copy.
        if stepped is None:
            self._step_count.add_(1)
        else:
            stepped = stepped.reshape(*self.batch_size, 1)
            next_state = torch.where(stepped, next_state, state)
            self._step_count.add_(stepped)
        if self.hazard is not None:
            reward = self.hazard.penalise(reward, next_state)  # of the true next state
        self._true_state.copy_(next_state)
        truncated = self._step_count >= self.max_steps
        return TensorDict(
            {
                "observation": self._noisy(self.world.observe(next_state), self._obs_noise),
                "reward": reward,
                "done": truncated,
                "terminated": torch.zeros_like(truncated),
                "truncated": truncated.clone(),
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        shape = (*self.batch_size, self.state_dim)
        s0 = torch.randn(shape, generator=self._generator, device=self.device).clamp_(-1.0, 1.0)
        reset = None if tensordict is None else tensordict.get("_reset", None)
        if reset is None:
            self._true_state.copy_(s0)
            self._step_count.zero_()
        else:
            reset = reset.reshape(*self.batch_size, 1)
            self._true_state.copy_(torch.where(reset, s0, self._true_state))
            self._step_count.masked_fill_(reset, 0)
        truncated = self._step_count >= self.max_steps
        return TensorDict(
            {
                "observation": self._noisy(self.world.observe(self._true_state), self._obs_noise),
                "done": truncated,
                "terminated": torch.zeros_like(truncated),
                "truncated": truncated.clone(),
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            self._generator.seed()
        else:
            self._generator.manual_seed(int(seed) % 2**63)

    def to(self, device: torch.device | str) -> EidosEnv:
        """Moves the env, its world and its hidden state; reseeds the episode RNG from itself."""
        device = check_device(device)
        seed = int(torch.randint(0, 2**62, (), generator=self._generator, device=self.device))
        super().to(device)
        self.world.to(self.device)
        if self.hazard is not None:
            self.hazard.to(self.device)
        self._true_state = self._true_state.to(self.device)
        self._step_count = self._step_count.to(self.device)
        self._generator = torch.Generator(device=self.device)
        self._generator.manual_seed(seed)
        return self

    def reward_fn(self, observation: Tensor, action: Tensor, next_observation: Tensor) -> Tensor:
        """Reward ``r(s, a)`` (minus the hazard's penalty) from observations, batched.

        Undoes the observation permutation and evaluates the true reward network on the action
        clipped to ``[-1, 1]`` (as the env does; the original planner fed the permuted
        observation to it). It equals the env's reward exactly, i.e.
        :attr:`reward_fn_is_exact` is ``True``, when every state dim is observed without
        observation noise: the observation is then a permutation of the true state. Process
        noise (``state_snr_db``) keeps it exact, since the noisy state is the true state and is
        observed as it is. Under observation noise (the default 60 dB) it is an
        **approximation**, the reward of the observed noisy state (what the original planner
        used, and what the default RAMCO set-up plans with); check
        :attr:`reward_fn_is_exact`. With a hazard, ``hazard_penalty`` is subtracted where
        ``next_observation`` lies in it (:meth:`in_hazard`), exactly as the env does on the
        true next state.

        Args:
            observation: ``(..., observation_dim)``.
            action: ``(..., action_dim)``.
            next_observation: ``(..., observation_dim)``; used only by the hazard (Eidos
                rewards ``(s, a)``).

        Returns:
            ``(..., 1)``, differentiable in ``observation`` and in ``action`` inside the box.

        Raises:
            ValueError: naming the argument whose last dim is not its spec's.
            NotImplementedError: for a POMDP (``observation_dim < state_dim``), where the reward
                depends on unobserved state dims, and under reward noise, where it is random.
        """
        for name, value, dim in (
            ("observation", observation, self.observation_dim),
            ("action", action, self.action_dim),
            ("next_observation", next_observation, self.observation_dim),
        ):
            if value.ndim == 0 or value.shape[-1] != dim:
                raise ValueError(f"{name} must have shape (..., {dim}), got {tuple(value.shape)}")
        if self._reward_noise is not None:
            raise NotImplementedError(
                f"reward_snr_db={self.reward_snr_db}: the reward is noisy, not a function of "
                "(observation, action, next_observation)"
            )
        state = self.world.unobserve(observation)
        reward = self.world.reward(state, action.to(state.dtype).clamp(-1.0, 1.0))
        if self.hazard is None:
            return reward
        return self.hazard.penalise(reward, self.world.unobserve(next_observation))

    def in_hazard(self, observation: Tensor) -> Tensor:
        """Whether the state behind each observation lies in the hazard, bool ``(...,)``.

        Exact when the observation is noise-free; under observation noise it is the noisy
        observation's (a step within the noise of the boundary can read the other way).

        Args:
            observation: ``(..., observation_dim)``.

        Raises:
            ValueError: if the env has no hazard (``hazard_dims=0``) or ``observation`` has the
                wrong last dim.
            NotImplementedError: for a POMDP (the hazard's dims need not be observed).
        """
        if self.hazard is None:
            raise ValueError("this EidosEnv has no hazard (hazard_dims=0)")
        if observation.ndim == 0 or observation.shape[-1] != self.observation_dim:
            raise ValueError(
                f"observation must have shape (..., {self.observation_dim}), "
                f"got {tuple(observation.shape)}"
            )
        return self.hazard.contains(self.world.unobserve(observation))

    def hazard_steps(self, episodes: TensorDictBase) -> Tensor:
        """Steps of each episode whose next state lies in the hazard (the episode log's count).

        Args:
            episodes: rollouts of batch ``(*episodes, T)`` with ``("next", "observation")``,
                each row one contiguous episode of real steps (no padding: the episode log cuts
                a padded episode at its end before calling).

        Returns:
            ``(*episodes,)`` float counts (:meth:`in_hazard` of every next observation).

        Raises:
            ValueError / NotImplementedError: as :meth:`in_hazard`.
        """
        inside = self.in_hazard(episodes.get(("next", "observation")))
        return inside.sum(-1).to(torch.float32)

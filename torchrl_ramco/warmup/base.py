"""Common machinery of the warm-up agents (paper sec. 4.2.1, Algorithm 1 first and last lines).

A warm-up agent produces the world model's first data set D by acting in the real environment
through a TorchRL :class:`~torchrl.collectors.Collector`, learning as it goes, and afterwards
offers a deterministic policy for the planner's warm start (Eq. 12) and an ``update`` method for
Algorithm 1's last line ("update the warm-up policy with D").

Agents are found by name in :data:`WARMUP_AGENTS`; each agent module registers its class there
(``@WARMUP_AGENTS.register("sac")``), and ``torchrl_ramco.warmup`` imports every agent module, so
this module never imports its subclasses. What :class:`~torchrl_ramco.trainers.ramco.
RAMCOTrainer` needs of an agent is :class:`~torchrl_ramco.trainers.protocols.WarmupAgentProtocol`;
:class:`WarmupAgent` implements all of it. The collector it drives and the RNG scope it acts in
are :mod:`torchrl_ramco.warmup.collection`'s.
"""

from __future__ import annotations

import abc
import contextlib
import copy
import inspect
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torchrl.envs import EnvBase
from tqdm.auto import tqdm

from torchrl_ramco._checks import (
    ArgumentError,
    check_device,
    check_int,
    check_int_sequence,
    check_optional_int,
)
from torchrl_ramco._registry import Registry
from torchrl_ramco.warmup.collection import CollectorStream, _global_rng_from, _in_rng_scope

__all__ = ["WARMUP_AGENTS", "WarmupAgent", "make_warmup_agent"]


class WarmupAgent(abc.ABC):
    """Base class of the random / SAC / PPO warm-up agents (paper sec. 4.2.1).

    Subclasses provide the exploration policy used while collecting, the per-batch learning step
    and the deterministic policy; this class drives the TorchRL collector (a
    :class:`~torchrl_ramco.warmup.collection.CollectorStream`, inside the agent's
    :meth:`rng_scope`), keeps counters, episode returns and the RNG, and (de)serialises the
    common state.

    Args:
        env: the real environment, a TorchRL ``EnvBase`` with an ``"observation"`` key, a
            ``Bounded`` ``"action"`` and batch size ``()`` or ``(B,)``. It is shared, not copied:
            ``collect`` reseeds and resets it.
        frames_per_batch: frames per collector batch (all envs of the batch together); must be a
            multiple of the env's batch numel.
        device: device of the networks and of the returned data; defaults to the env's device
            (or CPU).
        generator: CPU ``torch.Generator`` of all the agent's randomness. Defaults to one seeded
            with ``seed`` (or a random seed when ``seed`` is None too).
        seed: seeds ``env`` once here (``env.set_seed``) and the default ``generator``.

    Attributes:
        frames: real env steps collected so far (all ``collect`` calls).
        episode_returns: undiscounted returns of the episodes completed while collecting.
        last_losses: mean loss terms of the latest learning step (``{}`` before any).
        last_update_transitions: real transitions collected by the latest ``update`` call
            (PPO with ``update_frames > 0``), to be merged into D by the caller; else None.

    Two ways to act: :meth:`collect` (one call, a fresh collector and env reset each time:
    the warm-up) and :meth:`stream` (a persistent collector whose episodes run on across
    calls, e.g. one real step per call in MBPO's loop) closed by :meth:`close_stream`.

    Subclasses register themselves under a name in :data:`WARMUP_AGENTS`:

    Examples:
        >>> from torchrl_ramco.warmup.random_agent import RandomWarmup
        >>> WARMUP_AGENTS.get("random") is RandomWarmup, WARMUP_AGENTS.name_of(RandomWarmup)
        (True, 'random')
    """

    #: Whether :attr:`policy` is a real policy (False: random; the planner ignores it, Eq. 12).
    has_policy: bool = True
    #: Frames of uniform-random actions the agent takes before its policy acts (0: none; the
    #: off-policy agents' ``init_random_frames``); a loop labels those episodes its warm-up.
    init_random_frames: int = 0

    def __init__(
        self,
        env: EnvBase,
        *,
        frames_per_batch: int,
        device: torch.device | str | None = None,
        generator: torch.Generator | None = None,
        seed: int | None = None,
    ) -> None:
        if not isinstance(env, EnvBase):
            raise ValueError(f"env must be a torchrl EnvBase, got {type(env).__name__}.")
        if "observation" not in env.observation_spec.keys():
            raise ValueError("env must have an 'observation' key in its observation_spec.")
        self.env = env
        self.n_env = max(1, env.batch_size.numel())
        frames_per_batch = check_int("frames_per_batch", frames_per_batch, minimum=1)
        if frames_per_batch % self.n_env:
            raise ArgumentError(
                "frames_per_batch",
                f" ({frames_per_batch}) must be a multiple of the env batch numel ({self.n_env}).",
            )
        self.frames_per_batch = frames_per_batch
        if device is None:
            device = env.device if env.device is not None else "cpu"
        self.device = check_device(device)
        if generator is None:
            generator = torch.Generator()
            if seed is None:
                generator.seed()
            else:
                generator.manual_seed(seed)
        if generator.device.type != "cpu":
            raise ValueError(f"generator must be a CPU torch.Generator, got {generator.device}.")
        self.generator = generator
        if seed is not None:
            env.set_seed(seed)
        self.frames = 0
        self.episode_returns: list[float] = []
        self.last_losses: dict[str, float] = {}
        self.last_update_transitions: TensorDictBase | None = None
        # the persistent collector of ``stream``
        self._stream: CollectorStream | None = None

    # ----------------------------------------------------------------- subclass interface
    @property
    @abc.abstractmethod
    def policy(self) -> TensorDictModule:
        """``observation -> action`` module, within the action spec (planner warm start)."""

    @abc.abstractmethod
    def _collector_policy(self) -> TensorDictModule | None:
        """Exploration policy given to the collector (None: TorchRL's uniform RandomPolicy)."""

    def _init_random_frames_left(self) -> int:
        """Frames the collector should still take uniformly at random (SAC's warm-up)."""
        return 0

    def _learn(self, batch: TensorDictBase) -> None:  # noqa: B027 - optional hook
        """Learn from one collected batch of shape ``(n_env, T)``; sets ``last_losses``."""

    def _store(self, batch: TensorDictBase) -> None:  # noqa: B027 - optional hook
        """Keep one collected batch ``(n_env, T)`` without learning (``stream(learn=False)``)."""

    def _end_collect(self) -> None:  # noqa: B027 - optional hook
        """Learn from frames still pending at the end of a :meth:`collect` call.

        An agent that learns every ``frames_per_batch`` frames and was given fewer since its
        last step learns from them here, as TorchRL learns from a collector's last, partial
        batch. Called inside the agent's RNG scope.
        """

    def _stream_closed(self) -> None:  # noqa: B027 - optional hook
        """The :meth:`stream` collector was closed: the running episode is cut here."""

    @abc.abstractmethod
    def update(
        self, data: TensorDictBase, *, num_updates: int | None = None, progress: bool = True
    ) -> dict[str, float]:
        """Algorithm 1's last line: update the warm-up policy with the new data of D."""

    @classmethod
    def check_num_updates(cls, num_updates: int | None) -> None:
        """Raise ``ValueError`` unless :meth:`update` accepts ``num_updates``.

        ``RAMCOTrainer`` asks when it is constructed, before any real step, so that an
        unsupported value fails at once instead of after a warm-up and C rollouts.

        Args:
            num_updates: None (the agent's default) or an int >= 0 (gradient steps).

        Examples:
            >>> from torchrl_ramco.warmup.ppo import PPOWarmup
            >>> PPOWarmup.check_num_updates(5)  # doctest: +ELLIPSIS
            Traceback (most recent call last):
            ...
            torchrl_ramco._checks.ArgumentError: num_updates must be None ... got 5.
        """
        check_optional_int("num_updates", num_updates, minimum=0)

    def _extra_state_dict(self) -> dict[str, Any]:
        return {}

    def _load_extra_state_dict(self, state: dict[str, Any]) -> None:  # noqa: B027 - optional
        """Restore what :meth:`_extra_state_dict` returned."""

    # ----------------------------------------------------------------- collection
    def collect(self, num_frames: int, *, progress: bool = True) -> TensorDict:
        """Act for ``num_frames`` real env steps, learning as it goes (Algorithm 1, line 1).

        The env is reseeded from the agent's generator and reset at the start of each call, so
        a call's data depend only on the agent's state (exact resume from ``state_dict``). Full
        batches of ``frames_per_batch`` come from one ``Collector``; a remainder from a second
        one (its reset ends the running episode early, without a done flag). Every frame is
        returned: none is dropped.

        Args:
            num_frames: real env steps in total (all envs together); a positive multiple of the
                env batch numel.
            progress: show a tqdm bar.

        Returns:
            All collected transitions, batch ``(num_frames,)`` ordered by collector batch, then
            env, then time, with the env's keys only: ``"observation"``, ``"action"``,
            ``"done"``, ``"terminated"``, ``"truncated"`` and ``("next", ...)``
            ``"observation"``, ``"reward"``, ``"done"``, ``"terminated"``, ``"truncated"``
            (plus any other observation keys of the env). Policy-internal keys (``loc``,
            ``scale``, log-probs) and collector keys are dropped.
        """
        check_int("num_frames", num_frames, minimum=1)
        if num_frames % self.n_env:
            raise ValueError(
                f"num_frames ({num_frames}) must be a multiple of the env batch numel "
                f"({self.n_env})."
            )
        env_seed = int(torch.randint(0, 2**31 - 1, (), generator=self.generator))
        self.env.set_seed(env_seed)
        n_full, remainder = divmod(num_frames, self.frames_per_batch)
        plan = [(self.frames_per_batch, n_full)] if n_full else []
        if remainder:
            plan.append((remainder, 1))
        batches = []
        bar = tqdm(total=num_frames, desc=f"warm-up {type(self).__name__}", disable=not progress)
        with _global_rng_from(self.generator, self.device):
            for fpb, n_batches in plan:
                collector = self._collector_stream(fpb)
                try:
                    for _ in range(n_batches):
                        batch, ended = collector.next_batch()
                        self.frames += batch.numel()
                        self.episode_returns.extend(ended)
                        self._learn(batch)
                        batches.append(self._env_keys(batch).reshape(-1))
                        bar.update(batch.numel())
                        bar.set_postfix(self.last_losses, refresh=False)
                finally:
                    collector.close()
            self._end_collect()
        bar.close()
        return torch.cat(batches, 0)

    def rng_scope(self) -> contextlib.AbstractContextManager[None]:
        """The scope in which the global torch RNG is the agent's ``generator`` stream.

        :meth:`collect`, :meth:`stream` and the learning steps open it themselves; a loop
        that interleaves them with its own TorchRL sampling (the SAC actor on model states, a
        replay buffer's sampler) holds it around all of them, so that every draw comes from
        the agent's one checkpointable stream. Re-entrant; :meth:`state_dict` refuses to run
        inside it (the generator is stale there).
        """
        return _global_rng_from(self.generator, self.device)

    @property
    def stream_open(self) -> bool:
        """Whether :meth:`stream` has a running collector (see :meth:`close_stream`)."""
        return self._stream is not None

    def stream(
        self, num_frames: int, *, learn: bool = True, progress: bool = False
    ) -> TensorDictBase:
        """Act for ``num_frames`` more real steps, continuing the running episode.

        Unlike :meth:`collect`, the TorchRL ``Collector`` (one env step per batch) persists
        across calls, so episodes run on from call to call (MBPO acts one real step at a time,
        Janner et al. 2019, Alg. 2). The first call after construction, a
        :meth:`load_state_dict` or a :meth:`close_stream` opens it: the env is reseeded from
        the agent's generator and reset, as :meth:`collect` does, so that the data depend only
        on the agent's state. The agent's ``init_random_frames`` (SAC) still count from its
        total ``frames``.

        An open stream holds the env's running episode, which no checkpoint can hold:
        :meth:`close_stream` (at an episode boundary, so no episode is cut) before
        :meth:`state_dict`.

        Args:
            num_frames: real env steps (all envs together), a positive multiple of the env
                batch numel.
            learn: learn from each step as :meth:`collect` does (SAC: store and take
                ``utd_ratio`` gradient steps per frame); False only keeps the transitions (SAC:
                in its replay buffer) for a caller that trains the agent itself.
            progress: show a tqdm bar.

        Returns:
            The transitions, batch ``(num_frames,)`` ordered by step, then env, with the keys
            of :meth:`collect`. Returns of episodes that end go to :attr:`episode_returns`.
        """
        check_int("num_frames", num_frames, minimum=1)
        if num_frames % self.n_env:
            raise ValueError(
                f"num_frames ({num_frames}) must be a multiple of the env batch numel "
                f"({self.n_env})."
            )
        batches = []
        bar = tqdm(total=num_frames, desc=f"stream {type(self).__name__}", disable=not progress)
        with self.rng_scope():
            if self._stream is None:
                self._open_stream()
            for _ in range(num_frames // self.n_env):
                batch, ended = self._stream.next_batch()
                self.frames += batch.numel()
                self.episode_returns.extend(ended)
                if learn:
                    self._learn(batch)
                else:
                    self._store(batch)
                batches.append(self._env_keys(batch).reshape(-1))
                bar.update(batch.numel())
        bar.close()
        return torch.cat(batches, 0)

    def _open_stream(self) -> None:
        # Inside the scope: the env seed is the next draw of the agent's forked stream.
        self.env.set_seed(int(torch.randint(0, 2**31 - 1, ())))
        self._stream = self._collector_stream(self.n_env)

    def _collector_stream(self, frames_per_batch: int) -> CollectorStream:
        """A collector of the agent's exploration policy; call inside :meth:`rng_scope`."""
        return CollectorStream(
            self.env,
            self._collector_policy(),
            frames_per_batch=frames_per_batch,
            init_random_frames=self._init_random_frames_left(),
            device=self.device,
        )

    def close_stream(self) -> None:
        """Shut the :meth:`stream` collector down (the env stays open); no-op if none.

        A running episode is abandoned: its return is not recorded and the next
        :meth:`stream` call starts a new one. Call it at an episode boundary.
        """
        if self._stream is not None:
            self._stream.close()
            self._stream_closed()
        self._stream = None

    def _env_keys(self, data: TensorDictBase, *, strict: bool = True) -> TensorDictBase:
        env = self.env
        root = [*env.observation_spec.keys(True, True), *env.action_keys, *env.done_keys]
        nxt = [*env.observation_spec.keys(True, True), *env.reward_keys, *env.done_keys]
        keys = root + [("next", *((k,) if isinstance(k, str) else k)) for k in nxt]
        selected = data.select(*keys, strict=strict)
        selected.names = None  # the collector's "time" dim name would block reshape / cat
        return selected

    # ----------------------------------------------------------------- checkpointing
    def state_dict(self) -> dict[str, Any]:
        """Networks, optimisers, buffers, counters, returns and the generator state.

        Like ``nn.Module.state_dict``, tensors may share memory with the live agent: save it
        (``torch.save``) or deep-copy it before the agent trains further.

        Raises:
            RuntimeError: inside :meth:`rng_scope` (the generator is stale there) or while a
                :meth:`stream` is open (its running episode is not part of the state).
        """
        if _in_rng_scope(self.generator):
            raise RuntimeError("state_dict() inside rng_scope(): the generator is stale there.")
        if self._stream is not None:
            raise RuntimeError("state_dict() with an open stream: call close_stream() first.")
        return {
            "frames": self.frames,
            "episode_returns": list(self.episode_returns),
            "last_losses": dict(self.last_losses),
            "generator": self.generator.get_state(),
            **self._extra_state_dict(),
        }

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned (same agent type and hyperparameters).

        The state is deep-copied first, so the agent never aliases the source's tensors (an
        optimiser's ``load_state_dict`` would otherwise keep them).
        """
        state_dict = copy.deepcopy(state_dict)
        self.close_stream()
        self.frames = int(state_dict["frames"])
        self.episode_returns = list(state_dict["episode_returns"])
        self.last_losses = dict(state_dict["last_losses"])
        self.generator.set_state(state_dict["generator"])
        self._load_extra_state_dict(state_dict)


def _check_hidden_sizes(value: Any) -> list[int]:
    """Hidden layer widths of the SAC / PPO networks: a non-empty sequence of ints >= 1."""
    sizes = check_int_sequence("hidden_sizes", value, minimum=1)
    if not sizes:
        raise ArgumentError("hidden_sizes", f" must not be empty, got {value!r}")
    return list(sizes)


#: Warm-up agent classes by name (``random``, ``sac``, ``ppo``: each module registers its own).
WARMUP_AGENTS: Registry[type[WarmupAgent]] = Registry("warm-up agent")


def make_warmup_agent(
    name: str,
    env: EnvBase,
    *,
    device: torch.device | str | None = None,
    generator: torch.Generator | None = None,
    seed: int | None = None,
    **hyperparameters: Any,
) -> WarmupAgent:
    """Build a warm-up agent by name; ``hyperparameters`` are its constructor's arguments.

    Args:
        name: a name of :data:`WARMUP_AGENTS` (``"random"``, ``"sac"``, ``"ppo"``); an unknown
            one raises ``ValueError`` listing the valid names.
        env: the real environment (see :class:`WarmupAgent`).
        device: device of the networks and returned data.
        generator: CPU generator of the agent's randomness.
        seed: seeds the env and the default generator.
        **hyperparameters: keyword arguments of the agent class (YAML keys of
            ``conf/warmup/<name>.yaml``); unknown names raise ``TypeError``.

    Returns:
        The agent, untrained.

    Examples:
        >>> from torchrl.envs import GymEnv
        >>> agent = make_warmup_agent("random", GymEnv("Pendulum-v1"), seed=0)
        >>> agent.collect(20, progress=False).batch_size
        torch.Size([20])
        >>> env = GymEnv("Pendulum-v1")
        >>> make_warmup_agent("sac", env, learning_rate=1e-3)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        TypeError: unknown hyperparameter(s) for warm-up agent 'sac': ['learning_rate'] ...
        >>> make_warmup_agent("td3", env)
        Traceback (most recent call last):
        ...
        ValueError: unknown warm-up agent 'td3': valid choices are 'ddpg', 'ppo', 'random', 'sac'
    """
    cls = WARMUP_AGENTS.get(name)
    params = inspect.signature(cls.__init__).parameters
    allowed = {k for k in params if k not in ("self", "env", "device", "generator", "seed")}
    unknown = sorted(set(hyperparameters) - allowed)
    if unknown:
        raise TypeError(
            f"unknown hyperparameter(s) for warm-up agent {name!r}: {unknown} "
            f"(accepted: {sorted(allowed)})."
        )
    return cls(env, device=device, generator=generator, seed=seed, **hyperparameters)

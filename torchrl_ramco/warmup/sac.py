"""SAC warm-up agent from TorchRL pieces (paper sec. 4.2.1; Haarnoja et al. 2018)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import InteractionType, TensorDictModule
from tensordict.nn.distributions import NormalParamExtractor
from torch import nn
from torchrl.data import LazyTensorStorage, ReplayBuffer, TensorDictReplayBuffer
from torchrl.envs import EnvBase
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SACLoss, SoftUpdate
from tqdm.auto import tqdm

from torchrl_ramco._checks import check_float, check_int
from torchrl_ramco.warmup.base import (
    WARMUP_AGENTS,
    WarmupAgent,
    _check_hidden_sizes,
    _deterministic_policy,
)
from torchrl_ramco.warmup.collection import _global_rng_from

__all__ = ["SACWarmup", "load_replay_state_dict", "replay_state_dict"]

_LOSS_KEYS = ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy")


@WARMUP_AGENTS.register("sac")
class SACWarmup(WarmupAgent):
    """Soft Actor-Critic trained from scratch while it collects D (sec. 4.2.1, Algorithm 1).

    Built from TorchRL's ``ProbabilisticActor`` (``TanhNormal``), twin ``ValueOperator``
    Q-networks in ``SACLoss`` (automatic temperature), ``SoftUpdate`` target networks and a
    ``TensorDictReplayBuffer`` on ``LazyTensorStorage``, as TorchRL's
    ``sota-implementations/sac``. Collection goes through a TorchRL ``Collector``; the first
    ``init_random_frames`` frames are uniformly random, then after every batch of
    ``frames_per_batch`` frames it takes ``utd_ratio * frames_per_batch`` gradient steps.

    Other loops reuse this one SAC: :meth:`~torchrl_ramco.warmup.base.WarmupAgent.stream`
    (``learn=False``) acts with the stochastic actor and only stores the transitions in
    :attr:`replay_buffer`, and :meth:`gradient_steps` trains on minibatches the caller supplies
    (MBPO's mix of real and model data, Janner et al. 2019).

    After the warm-up, :meth:`update` extends the replay buffer with the new real transitions of
    D (planner rollouts, Algorithm 1 line 8) and trains off-policy on the whole buffer, which SAC
    is entitled to do whatever policy produced the data. Its deterministic :attr:`policy`,
    ``tanh(loc)`` (the median of the TanhNormal), is the planner's warm start (Eq. 12).

    Args:
        env: the real environment (``"observation"``, ``Bounded`` ``"action"``).
        hidden_sizes: hidden layer widths of the actor and of each Q-network (ReLU).
        lr: Adam learning rate of actor, critics and temperature.
        batch_size: replay minibatch size.
        gamma: discount factor.
        tau: Polyak rate of the target Q-networks (``SoftUpdate(tau=...)``).
        alpha_init: initial entropy temperature.
        init_random_frames: frames of uniform-random actions before the policy acts and
            learning starts (rounded up to a multiple of ``frames_per_batch`` by the collector).
        frames_per_batch: frames per collector batch.
        utd_ratio: gradient steps per collected frame.
        buffer_size: replay buffer capacity (frames).
        device: device of the networks, buffer and returned data.
        generator: CPU generator of the agent's randomness.
        seed: seeds the env and the default generator.

    Examples:
        >>> from torchrl.envs import GymEnv
        >>> agent = SACWarmup(GymEnv("Pendulum-v1"), hidden_sizes=[16], batch_size=8,
        ...                   init_random_frames=20, frames_per_batch=20, utd_ratio=0.1, seed=0)
        >>> data = agent.collect(40, progress=False)
        >>> data.batch_size, len(agent.replay_buffer), sorted(agent.last_losses)[:2]
        (torch.Size([40]), 40, ['alpha', 'entropy'])
        >>> agent.policy(data[:2].select("observation"))["action"].shape
        torch.Size([2, 1])
    """

    def __init__(
        self,
        env: EnvBase,
        *,
        hidden_sizes: Sequence[int] = (256, 256),
        lr: float = 3e-4,
        batch_size: int = 256,
        gamma: float = 0.99,
        tau: float = 0.005,
        alpha_init: float = 1.0,
        init_random_frames: int = 5000,
        frames_per_batch: int = 1000,
        utd_ratio: float = 1.0,
        buffer_size: int = 1_000_000,
        device: torch.device | str | None = None,
        generator: torch.Generator | None = None,
        seed: int | None = None,
    ) -> None:
        super().__init__(
            env, frames_per_batch=frames_per_batch, device=device, generator=generator, seed=seed
        )
        hidden_sizes = _check_hidden_sizes(hidden_sizes)
        lr = check_float("lr", lr, 0.0, low_open=True)
        self.batch_size = check_int("batch_size", batch_size, minimum=1)
        gamma = check_float("gamma", gamma, 0.0, 1.0)
        tau = check_float("tau", tau, 0.0, 1.0)
        alpha_init = check_float("alpha_init", alpha_init, 0.0, low_open=True)
        self.init_random_frames = check_int("init_random_frames", init_random_frames, minimum=0)
        self.utd_ratio = check_float("utd_ratio", utd_ratio, 0.0, low_open=True)
        buffer_size = check_int("buffer_size", buffer_size, minimum=1)
        self.num_updates = 0

        spec = env.action_spec_unbatched.to(self.device)
        obs_dim = env.observation_spec_unbatched["observation"].shape[-1]
        act_dim = spec.shape[-1]
        with torch.random.fork_rng(devices=[]):
            # Initialisation draws from the agent's generator, not the caller's global RNG.
            torch.set_rng_state(self.generator.get_state())
            actor_net = nn.Sequential(
                MLP(obs_dim, 2 * act_dim, num_cells=hidden_sizes, activation_class=nn.ReLU),
                NormalParamExtractor(scale_mapping="biased_softplus_1.0", scale_lb=0.1),
            ).to(self.device)
            q_net = MLP(obs_dim + act_dim, 1, num_cells=hidden_sizes, activation_class=nn.ReLU)
            q_net = q_net.to(self.device)
            self.generator.set_state(torch.get_rng_state())
        self.actor = ProbabilisticActor(
            TensorDictModule(actor_net, in_keys=["observation"], out_keys=["loc", "scale"]),
            in_keys=["loc", "scale"],
            spec=spec,
            distribution_class=TanhNormal,
            distribution_kwargs={"low": spec.space.low, "high": spec.space.high, "tanh_loc": False},
            default_interaction_type=InteractionType.RANDOM,
            return_log_prob=False,
        )
        qvalue = ValueOperator(q_net, in_keys=["action", "observation"])
        with _global_rng_from(self.generator, self.device):
            # SACLoss copies the Q-network into ``num_qvalue_nets`` independently re-initialised
            # critics, which draws from the (here: the agent's) RNG.
            self.loss_module = SACLoss(
                self.actor,
                qvalue,
                num_qvalue_nets=2,
                loss_function="l2",
                alpha_init=alpha_init,
                action_spec=spec,
                delay_actor=False,
                delay_qvalue=True,
            )
        self.loss_module.make_value_estimator(gamma=gamma)
        self.target_updater = SoftUpdate(self.loss_module, tau=tau)
        self.optimizer = torch.optim.Adam(
            [
                {"params": list(self.loss_module.actor_network_params.values(True, True))},
                {"params": list(self.loss_module.qvalue_network_params.values(True, True))},
                {"params": [self.loss_module.log_alpha]},
            ],
            lr=lr,
        )
        self.replay_buffer = TensorDictReplayBuffer(
            storage=LazyTensorStorage(buffer_size, device=self.device), batch_size=self.batch_size
        )
        self._policy = _deterministic_policy(actor_net, env, self.device)

    @property
    def policy(self) -> TensorDictModule:
        """Deterministic ``observation -> action``: the TanhNormal median ``tanh(loc)``."""
        return self._policy

    def _collector_policy(self) -> TensorDictModule:
        return self.actor

    def _init_random_frames_left(self) -> int:
        return max(0, self.init_random_frames - self.frames)

    def _store(self, batch: TensorDictBase) -> None:
        self.replay_buffer.extend(self._env_keys(batch).reshape(-1))

    def _learn(self, batch: TensorDictBase) -> None:
        self._store(batch)
        if self.frames >= self.init_random_frames:
            self._gradient_steps(int(self.utd_ratio * batch.numel()), progress=False)

    def gradient_steps(
        self,
        num_steps: int,
        *,
        sample: Callable[[], TensorDictBase] | None = None,
        progress: bool = False,
    ) -> dict[str, float]:
        """``num_steps`` SAC updates (actor, twin critics, temperature, then the targets).

        Args:
            num_steps: gradient steps, ``>= 0``.
            sample: ``() -> minibatch``, a tensordict of transitions with ``"observation"``,
                ``"action"`` and ``("next", ...)`` ``"observation"``, ``"reward"``, ``"done"``,
                ``"terminated"`` (e.g. MBPO's mix of real and model rows); called once per
                step inside the agent's :meth:`rng_scope`. ``None``: a minibatch of
                :attr:`replay_buffer`.
            progress: show a tqdm bar.

        Returns:
            The mean loss terms of these steps (:attr:`last_losses`; unchanged when
            ``num_steps`` is 0).
        """
        num_steps = check_int("num_steps", num_steps, minimum=0)
        if sample is not None and not callable(sample):
            raise ValueError(f"sample must be None or a callable, got {type(sample).__name__}")
        with self.rng_scope():
            self._gradient_steps(num_steps, progress=progress, sample=sample)
        return dict(self.last_losses)

    def _gradient_steps(
        self, n: int, *, progress: bool, sample: Callable[[], TensorDictBase] | None = None
    ) -> None:
        """``n`` SAC updates on minibatches of ``sample`` (default: the replay buffer's).

        The caller holds the agent's RNG scope.
        """
        if sample is None:
            sample = self.replay_buffer.sample
        sums = dict.fromkeys(_LOSS_KEYS, 0.0)
        for _ in tqdm(range(n), desc="SAC update", disable=not progress):
            loss_td = self.loss_module(sample())
            loss = loss_td["loss_actor"] + loss_td["loss_qvalue"] + loss_td["loss_alpha"]
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            self.target_updater.step()
            for key in _LOSS_KEYS:
                sums[key] += float(loss_td[key].detach())
        self.num_updates += n
        if n:
            self.last_losses = {key: value / n for key, value in sums.items()}

    def update(
        self, data: TensorDictBase, *, num_updates: int | None = None, progress: bool = True
    ) -> dict[str, float]:
        """Extend the replay buffer with ``data`` and train off-policy (Algorithm 1, last line).

        Args:
            data: new real transitions of D, any batch shape, with the keys ``collect`` returns.
            num_updates: gradient steps; defaults to ``utd_ratio * data.numel()``.
            progress: show a tqdm bar.

        Returns:
            Mean ``loss_actor``, ``loss_qvalue``, ``loss_alpha``, ``alpha``, ``entropy`` of these
            steps, ``num_updates`` and ``real_frames`` (0: SAC costs no extra real step).
        """
        if num_updates is None:
            num_updates = int(self.utd_ratio * data.numel())
        self.check_num_updates(num_updates)
        self.last_update_transitions = None
        self.replay_buffer.extend(self._env_keys(data.reshape(-1), strict=False).to(self.device))
        with _global_rng_from(self.generator, self.device):
            self._gradient_steps(num_updates, progress=progress)
        return {**self.last_losses, "num_updates": float(num_updates), "real_frames": 0.0}

    def _extra_state_dict(self) -> dict[str, Any]:
        return {
            "loss_module": self.loss_module.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "replay_buffer": self._replay_state_dict(),
            "num_updates": self.num_updates,
        }

    def _load_extra_state_dict(self, state: dict[str, Any]) -> None:
        self.loss_module.load_state_dict(state["loss_module"])
        self.optimizer.load_state_dict(state["optimizer"])
        self._load_replay_state_dict(state["replay_buffer"])
        self.num_updates = int(state["num_updates"])

    def _replay_state_dict(self) -> dict[str, Any]:
        return replay_state_dict(self.replay_buffer)

    def _load_replay_state_dict(self, state: dict[str, Any]) -> None:
        load_replay_state_dict(self.replay_buffer, state, self.device)


def replay_state_dict(buffer: ReplayBuffer) -> dict[str, Any]:
    """A replay buffer's state with only its filled rows, not its whole capacity.

    ``ReplayBuffer.state_dict`` holds the ``LazyTensorStorage`` at full capacity (1e6 rows:
    ~140 MB on Eidos-10 for a few hundred transitions); here ``"_storage"`` is replaced by
    ``{"rows": the first len(buffer) rows (a copy), "len": len(buffer)}``. Writer (cursor,
    write count), sampler and counters are kept as TorchRL saves them.

    Args:
        buffer: a ``ReplayBuffer`` on a ``LazyTensorStorage`` (round-robin writer).
    """
    state = buffer.state_dict()
    storage = buffer.storage
    n = len(storage)
    # A clone: saving a view would serialise the whole underlying storage again.
    rows = storage.get(slice(0, n)).clone() if n else None
    state["_storage"] = {"rows": rows, "len": n}
    return state


def load_replay_state_dict(
    buffer: ReplayBuffer, state: dict[str, Any], device: torch.device | str | None = None
) -> None:
    """Restore :func:`replay_state_dict` into ``buffer``: the same rows at the same indices.

    Args:
        buffer: a buffer built like the saved one (same storage capacity).
        state: what :func:`replay_state_dict` returned.
        device: where the rows go (the storage's device).
    """
    state = dict(state)
    saved = state.pop("_storage")
    buffer.empty()
    if saved["rows"] is None:
        return
    # Rows 0..n-1 in storage order (a wrapped buffer is full, so its order is kept too);
    # then TorchRL restores writer cursor, sampler and counters onto the filled storage.
    buffer.extend(saved["rows"].to(device) if device is not None else saved["rows"])
    buffer.load_state_dict({**state, "_storage": buffer.storage.state_dict()})
    if len(buffer) != saved["len"]:
        raise ValueError(f"replay buffer restored {len(buffer)} rows, expected {saved['len']}.")

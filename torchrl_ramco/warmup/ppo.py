"""PPO warm-up agent from TorchRL pieces (paper sec. 4.2.1; Schulman et al. 2017)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import AddStateIndependentNormalScale, InteractionType, TensorDictModule
from torch import nn
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers import SamplerWithoutReplacement
from torchrl.envs import EnvBase
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from torchrl_ramco._checks import ArgumentError, check_float, check_int, check_optional_int
from torchrl_ramco.warmup.base import WARMUP_AGENTS, WarmupAgent, _check_hidden_sizes
from torchrl_ramco.warmup.policy_heads import _deterministic_policy

__all__ = ["PPOWarmup"]

_LOSS_KEYS = ("loss_objective", "loss_critic", "loss_entropy")


def _orthogonal_(net: nn.Module, gain: float) -> None:
    for layer in net.modules():
        if isinstance(layer, nn.Linear):
            nn.init.orthogonal_(layer.weight, gain)
            nn.init.zeros_(layer.bias)


@WARMUP_AGENTS.register("ppo")
class PPOWarmup(WarmupAgent):
    """Clipped PPO trained from scratch while it collects D (sec. 4.2.1, Algorithm 1).

    Built from TorchRL's ``ProbabilisticActor`` (``TanhNormal`` with a state-independent scale),
    a ``ValueOperator`` critic, ``GAE`` and ``ClipPPOLoss``, as TorchRL's
    ``sota-implementations/ppo/ppo_mujoco.py``: after every collector batch of
    ``frames_per_batch`` frames, ``num_epochs`` epochs, each recomputing GAE and sweeping the
    batch in minibatches of ``minibatch_size`` without replacement (``SamplerWithoutReplacement``
    over a ``LazyTensorStorage``).

    PPO is on-policy: the planner's rollouts in D are not samples of its policy, and the clipped
    ratio of Eq. (7) of Schulman et al. is meaningless on them. :meth:`update` (Algorithm 1, last
    line) therefore trains PPO on ``update_frames`` *new real frames of its own*, as the authors'
    code updated PPO on its own rollouts; those frames are returned in
    ``last_update_transitions`` and belong in D. With ``update_frames=0`` (default) the update
    is skipped and costs no real step. The deterministic :attr:`policy` is ``tanh(loc)``, the
    median of the TanhNormal, used as the planner's warm start (Eq. 12).

    Args:
        env: the real environment (``"observation"``, ``Bounded`` ``"action"``).
        hidden_sizes: hidden layer widths of the actor and of the critic (tanh).
        lr: Adam learning rate (Adam ``eps`` 1e-5, as ``ppo_mujoco.py``).
        lr_anneal_frames: ``None``, or the frames over whose on-policy batches the learning
            rate decays linearly to 0 (``ppo_mujoco.py``'s ``anneal_lr`` over the run:
            ``lr * (1 - k / K)`` at gradient step ``k`` of ``K = (lr_anneal_frames //
            frames_per_batch) * num_epochs * ceil(frames_per_batch / minibatch_size)``).
        frames_per_batch: on-policy batch (the "horizon" of PPO).
        num_epochs: epochs over each batch.
        minibatch_size: minibatch size.
        clip_epsilon: ratio clipping.
        gamma: discount factor.
        lmbda: GAE lambda.
        entropy_coeff: entropy bonus weight.
        critic_coeff: value-loss weight.
        max_grad_norm: gradient-norm clipping of each step; ``None``: none.
        update_frames: real frames of its own that :meth:`update` collects and trains on.
        device: device of the networks and returned data.
        generator: CPU generator of the agent's randomness.
        seed: seeds the env and the default generator.

    Examples:
        >>> from torchrl.envs import GymEnv
        >>> agent = PPOWarmup(GymEnv("Pendulum-v1"), hidden_sizes=[16], frames_per_batch=32,
        ...                   num_epochs=1, minibatch_size=16, seed=0)
        >>> data = agent.collect(64, progress=False)
        >>> data.batch_size, sorted(agent.last_losses)
        (torch.Size([64]), ['loss_critic', 'loss_entropy', 'loss_objective'])
        >>> agent.update(data, progress=False)["real_frames"]  # update_frames=0: skipped
        0.0
    """

    def __init__(
        self,
        env: EnvBase,
        *,
        hidden_sizes: Sequence[int] = (64, 64),
        lr: float = 3e-4,
        lr_anneal_frames: int | None = None,
        frames_per_batch: int = 2048,
        num_epochs: int = 10,
        minibatch_size: int = 64,
        clip_epsilon: float = 0.2,
        gamma: float = 0.99,
        lmbda: float = 0.95,
        entropy_coeff: float = 0.0,
        critic_coeff: float = 0.5,
        max_grad_norm: float | None = 0.5,
        update_frames: int = 0,
        device: torch.device | str | None = None,
        generator: torch.Generator | None = None,
        seed: int | None = None,
    ) -> None:
        super().__init__(
            env, frames_per_batch=frames_per_batch, device=device, generator=generator, seed=seed
        )
        hidden_sizes = _check_hidden_sizes(hidden_sizes)
        self.lr = check_float("lr", lr, 0.0, low_open=True)
        self.num_epochs = check_int("num_epochs", num_epochs, minimum=1)
        minibatch_size = check_int("minibatch_size", minibatch_size, minimum=1)
        lr_anneal_frames = check_optional_int("lr_anneal_frames", lr_anneal_frames, minimum=1)
        # ppo_mujoco.py's schedule: linear to 0 over every gradient step of the run's batches
        self.anneal_updates = (
            None
            if lr_anneal_frames is None
            else max(1, lr_anneal_frames // self.frames_per_batch)
            * self.num_epochs
            * -(-self.frames_per_batch // minibatch_size)
        )
        clip_epsilon = check_float("clip_epsilon", clip_epsilon, 0.0, low_open=True)
        gamma = check_float("gamma", gamma, 0.0, 1.0)
        lmbda = check_float("lmbda", lmbda, 0.0, 1.0)
        entropy_coeff = check_float("entropy_coeff", entropy_coeff, 0.0)
        critic_coeff = check_float("critic_coeff", critic_coeff, 0.0, low_open=True)
        self.max_grad_norm = (
            None
            if max_grad_norm is None
            else check_float("max_grad_norm", max_grad_norm, 0.0, low_open=True)
        )
        self.update_frames = check_int("update_frames", update_frames, minimum=0)
        if self.update_frames % self.n_env:
            raise ArgumentError(
                "update_frames",
                f" ({update_frames}) must be a multiple of the env batch numel ({self.n_env}).",
            )
        self.num_updates = 0
        # collected batches (n_env, T) not learned from yet: the on-policy batch being filled
        self._pending: list[TensorDictBase] = []
        self._pending_frames = 0

        spec = env.action_spec_unbatched.to(self.device)
        obs_dim = env.observation_spec_unbatched["observation"].shape[-1]
        act_dim = spec.shape[-1]
        with self.rng_scope():
            # Initialisation draws from the agent's generator, not the caller's global RNG.
            policy_mlp = MLP(obs_dim, act_dim, num_cells=hidden_sizes, activation_class=nn.Tanh)
            _orthogonal_(policy_mlp, 1.0)
            value_mlp = MLP(obs_dim, 1, num_cells=hidden_sizes, activation_class=nn.Tanh)
            _orthogonal_(value_mlp, 0.01)
        actor_net = nn.Sequential(
            policy_mlp, AddStateIndependentNormalScale(act_dim, scale_lb=1e-8)
        )
        actor_net = actor_net.to(self.device)
        self.actor = ProbabilisticActor(
            TensorDictModule(actor_net, in_keys=["observation"], out_keys=["loc", "scale"]),
            in_keys=["loc", "scale"],
            spec=spec,
            distribution_class=TanhNormal,
            distribution_kwargs={"low": spec.space.low, "high": spec.space.high, "tanh_loc": False},
            default_interaction_type=InteractionType.RANDOM,
            return_log_prob=True,
        )
        self.critic = ValueOperator(value_mlp.to(self.device), in_keys=["observation"])
        self.advantage = GAE(gamma=gamma, lmbda=lmbda, value_network=self.critic, average_gae=False)
        self.loss_module = ClipPPOLoss(
            self.actor,
            self.critic,
            clip_epsilon=clip_epsilon,
            entropy_coeff=entropy_coeff,
            critic_coeff=critic_coeff,
            loss_critic_type="l2",
            normalize_advantage=True,
        )
        self.optimizer = torch.optim.Adam(self.loss_module.parameters(), lr=self.lr, eps=1e-5)
        self._minibatches = TensorDictReplayBuffer(
            storage=LazyTensorStorage(frames_per_batch, device=self.device),
            sampler=SamplerWithoutReplacement(),
            batch_size=minibatch_size,
        )
        self._policy = _deterministic_policy(actor_net, env, self.device)

    @property
    def policy(self) -> TensorDictModule:
        """Deterministic ``observation -> action``: the TanhNormal median ``tanh(loc)``."""
        return self._policy

    def _collector_policy(self) -> TensorDictModule:
        return self.actor

    def _learn(self, batch: TensorDictBase) -> None:
        """Keep a collected batch ``(n_env, T)``; learn once ``frames_per_batch`` are in.

        The on-policy batch is counted in frames, so the agent learns the same from one
        collector batch of ``frames_per_batch`` (:meth:`collect`) as from that many single
        steps (:meth:`stream`, the model-free loop).
        """
        if self._pending_frames + batch.numel() > self.frames_per_batch:
            self._learn_pending()  # never mix more than one on-policy batch
        self._pending.append(batch)
        self._pending_frames += batch.numel()
        if self._pending_frames >= self.frames_per_batch:
            self._learn_pending()

    def _end_collect(self) -> None:
        if self._pending:
            self._learn_pending()

    def _stream_closed(self) -> None:
        """Cut the on-policy batch where the stream stopped: its last step ends an episode.

        The next stream starts with a reset, so the last kept step is marked ``done`` (and
        ``truncated``): GAE then bootstraps from that step's next value and does not run on
        into the next episode. At an episode's end (where the loops close the stream) the
        flags are set already.
        """
        if not self._pending:
            return
        last = self._pending[-1].clone()  # the caller's data share the tensors
        for key in ("done", "truncated"):
            if ("next", key) in last.keys(True):
                last["next", key][..., -1, :] = True
        self._pending[-1] = last

    def _learn_pending(self) -> None:
        """``num_epochs`` PPO epochs on the kept on-policy batch ``(n_env, T)``."""
        batch = torch.cat(self._pending, dim=-1) if len(self._pending) > 1 else self._pending[0]
        self._pending, self._pending_frames = [], 0
        sums = dict.fromkeys(_LOSS_KEYS, 0.0)
        n = 0
        for _ in range(self.num_epochs):
            with torch.no_grad():
                # GAE is recomputed each epoch with the current critic, as ppo_mujoco.py does.
                batch = self.advantage(batch)
            self._minibatches.empty()
            self._minibatches.extend(batch.reshape(-1))
            for minibatch in self._minibatches:
                loss_td = self.loss_module(minibatch)
                loss = sum(loss_td[key] for key in _LOSS_KEYS)
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                if self.max_grad_norm is not None:
                    nn.utils.clip_grad_norm_(self.loss_module.parameters(), self.max_grad_norm)
                if self.anneal_updates is not None:
                    fraction = max(0.0, 1.0 - (self.num_updates + n) / self.anneal_updates)
                    for group in self.optimizer.param_groups:
                        group["lr"] = self.lr * fraction
                self.optimizer.step()
                for key in _LOSS_KEYS:
                    sums[key] += float(loss_td[key].detach())
                n += 1
        self.num_updates += n
        self.last_losses = {key: value / n for key, value in sums.items()}

    def update(
        self, data: TensorDictBase, *, num_updates: int | None = None, progress: bool = True
    ) -> dict[str, float]:
        """Algorithm 1's last line for PPO: train on ``update_frames`` real frames of its own.

        ``data`` (the planner's rollouts) is not used: it is off-policy for PPO. The frames PPO
        collects here are real and are left in :attr:`last_update_transitions` for D.

        Args:
            data: the new transitions of D (ignored, see above).
            num_updates: None (default: the update above) or 0 (skip: the policy is frozen);
                PPO's update size is ``update_frames``, not a number of gradient steps.
            progress: show a tqdm bar.

        Returns:
            ``real_frames`` (the real env steps spent, ``update_frames``) and, when positive,
            the mean ``loss_objective``, ``loss_critic``, ``loss_entropy`` of the last batch.
        """
        self.check_num_updates(num_updates)
        self.last_update_transitions = None
        if self.update_frames == 0 or num_updates == 0:
            return {"real_frames": 0.0}
        self.last_update_transitions = self.collect(self.update_frames, progress=progress)
        return {**self.last_losses, "real_frames": float(self.update_frames)}

    @classmethod
    def check_num_updates(cls, num_updates: int | None) -> None:
        """PPO accepts only None (``update_frames`` frames of its own) or 0 (frozen policy)."""
        if num_updates not in (None, 0) or isinstance(num_updates, bool):
            raise ArgumentError(
                "num_updates",
                " must be None (update_frames real frames of its own) or 0 (frozen) "
                f"for the on-policy PPO warm-up agent, got {num_updates!r}.",
            )

    def _extra_state_dict(self) -> dict[str, Any]:
        return {
            "loss_module": self.loss_module.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "num_updates": self.num_updates,
            # The part of the on-policy batch collected so far (a checkpoint between episodes
            # falls inside a batch of frames_per_batch frames).
            "pending": torch.cat(self._pending, dim=-1).clone() if self._pending else None,
        }

    def _load_extra_state_dict(self, state: dict[str, Any]) -> None:
        self.loss_module.load_state_dict(state["loss_module"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.num_updates = int(state["num_updates"])
        pending = state.get("pending")
        self._pending = [] if pending is None else [pending.to(self.device)]
        self._pending_frames = 0 if pending is None else pending.numel()

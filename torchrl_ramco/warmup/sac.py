"""SAC warm-up agent from TorchRL pieces (paper sec. 4.2.1; Haarnoja et al. 2018)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import InteractionType, TensorDictModule
from tensordict.nn.distributions import NormalParamExtractor
from torch import nn
from torchrl.envs import EnvBase
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SACLoss, SoftUpdate

from torchrl_ramco._checks import check_float
from torchrl_ramco.warmup.base import WARMUP_AGENTS, _check_hidden_sizes
from torchrl_ramco.warmup.collection import _global_rng_from

# The replay helpers moved to off_policy (shared with DDPG); re-exported where they were.
from torchrl_ramco.warmup.off_policy import (
    OffPolicyAgent,
    load_replay_state_dict,
    replay_state_dict,
)
from torchrl_ramco.warmup.policy_heads import _deterministic_policy

__all__ = ["SACWarmup", "load_replay_state_dict", "replay_state_dict"]


@WARMUP_AGENTS.register("sac")
class SACWarmup(OffPolicyAgent):
    """Soft Actor-Critic trained from scratch while it collects D (sec. 4.2.1, Algorithm 1).

    Built from TorchRL's ``ProbabilisticActor`` (``TanhNormal``), twin ``ValueOperator``
    Q-networks in ``SACLoss`` (automatic temperature), ``SoftUpdate`` target networks and a
    ``TensorDictReplayBuffer`` on ``LazyTensorStorage``, as TorchRL's
    ``sota-implementations/sac``. Collection goes through a TorchRL ``Collector``; the first
    ``init_random_frames`` frames are uniformly random, then after every batch of
    ``frames_per_batch`` frames it takes ``utd_ratio * frames_per_batch`` gradient steps.

    Other loops reuse this one SAC: the model-free baseline
    (:class:`~torchrl_ramco.trainers.model_free.ModelFreeTrainer`) streams it one real step at
    a time with the same schedule (:class:`~torchrl_ramco.warmup.off_policy.OffPolicyAgent`
    counts frames, not collector batches); MBPO's
    :meth:`~torchrl_ramco.warmup.base.WarmupAgent.stream` (``learn=False``) acts with the
    stochastic actor and only stores the transitions in :attr:`replay_buffer`, and
    :meth:`gradient_steps` trains on minibatches the caller supplies (MBPO's mix of real and
    model data, Janner et al. 2019).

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
            learning starts (``collect`` rounds it up to a multiple of ``frames_per_batch``).
        frames_per_batch: frames between two bursts of ``utd_ratio * frames_per_batch``
            gradient steps (the collector batch of ``collect``).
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

    OPTIMISED_TERMS = ("loss_actor", "loss_qvalue", "loss_alpha")
    REPORTED_TERMS = ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy")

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
            env,
            batch_size=batch_size,
            init_random_frames=init_random_frames,
            frames_per_batch=frames_per_batch,
            utd_ratio=utd_ratio,
            buffer_size=buffer_size,
            device=device,
            generator=generator,
            seed=seed,
        )
        hidden_sizes = _check_hidden_sizes(hidden_sizes)
        lr = check_float("lr", lr, 0.0, low_open=True)
        gamma = check_float("gamma", gamma, 0.0, 1.0)
        tau = check_float("tau", tau, 0.0, 1.0)
        alpha_init = check_float("alpha_init", alpha_init, 0.0, low_open=True)

        spec = env.action_spec_unbatched.to(self.device)
        obs_dim = env.observation_spec_unbatched["observation"].shape[-1]
        act_dim = spec.shape[-1]
        with self.rng_scope():
            # Initialisation draws from the agent's generator, not the caller's global RNG.
            actor_net = nn.Sequential(
                MLP(obs_dim, 2 * act_dim, num_cells=hidden_sizes, activation_class=nn.ReLU),
                NormalParamExtractor(scale_mapping="biased_softplus_1.0", scale_lb=0.1),
            ).to(self.device)
            q_net = MLP(obs_dim + act_dim, 1, num_cells=hidden_sizes, activation_class=nn.ReLU)
            q_net = q_net.to(self.device)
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
        self._policy = _deterministic_policy(actor_net, env, self.device)

    @property
    def policy(self) -> TensorDictModule:
        """Deterministic ``observation -> action``: the TanhNormal median ``tanh(loc)``."""
        return self._policy

    def _collector_policy(self) -> TensorDictModule:
        return self.actor

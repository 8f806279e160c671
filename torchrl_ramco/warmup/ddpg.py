"""DDPG from TorchRL pieces (Lillicrap et al. 2015), a model-free baseline of the paper (sec. 6).

The paper compares RAMCO with DDPG (Figs 8, 10-12); this agent is that learner, and, being a
:class:`~torchrl_ramco.warmup.base.WarmupAgent`, also a warm-up agent for RAMCO
(``warmup=ddpg``).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.envs import EnvBase
from torchrl.modules import MLP, Actor, AdditiveGaussianModule, ValueOperator
from torchrl.objectives import DDPGLoss, SoftUpdate

from torchrl_ramco._checks import check_float, check_int
from torchrl_ramco.warmup.base import WARMUP_AGENTS, _check_hidden_sizes
from torchrl_ramco.warmup.collection import _global_rng_from
from torchrl_ramco.warmup.off_policy import OffPolicyAgent
from torchrl_ramco.warmup.policy_heads import _NoGrad, _ToBox

__all__ = ["DDPGWarmup"]


@WARMUP_AGENTS.register("ddpg")
class DDPGWarmup(OffPolicyAgent):
    """Deep Deterministic Policy Gradient with Gaussian exploration (Lillicrap et al. 2015).

    Built from TorchRL's ``Actor`` (a tanh-squashed MLP onto the action box), a
    ``ValueOperator`` Q-network in ``DDPGLoss`` (a target copy of both, ``SoftUpdate``),
    ``AdditiveGaussianModule`` exploration noise and the replay schedule of
    :class:`~torchrl_ramco.warmup.off_policy.OffPolicyAgent`, as TorchRL's
    ``sota-implementations/ddpg``. The collector acts with ``actor + N(0, sigma^2)`` projected
    onto the box, ``sigma`` annealed linearly from ``sigma_init`` to ``sigma_end`` over
    ``annealing_num_steps`` frames (``AdditiveGaussianModule.step`` once per collected frame);
    the first ``init_random_frames`` frames are uniformly random. The actor's loss is
    ``-Q(s, mu(s))`` (the critic detached), the critic's the TD error against the target
    networks; both are optimised by one Adam with a learning rate each (``lr_actor``,
    ``lr_critic``) and ``weight_decay``.

    Gaussian rather than Ornstein-Uhlenbeck noise: TorchRL's OU module needs an ``is_init``
    entry from an ``InitTracker`` transform on the env, which this package shares unwrapped
    between agents, planner and loops; TF2RL's DDPG (the paper's implementation) uses Gaussian
    noise too, and Fujimoto et al. (2018) found no benefit of OU on MuJoCo tasks.

    Args:
        env: the real environment (``"observation"``, ``Bounded`` ``"action"``).
        hidden_sizes: hidden layer widths of the actor and of the Q-network (ReLU).
        lr_actor: Adam learning rate of the actor.
        lr_critic: Adam learning rate of the Q-network.
        weight_decay: Adam L2 weight decay of both.
        batch_size: replay minibatch size.
        gamma: discount factor.
        tau: Polyak rate of the target networks (``SoftUpdate(tau=...)``).
        sigma_init: initial standard deviation of the exploration noise, in action units.
        sigma_end: final standard deviation (``<= sigma_init``).
        annealing_num_steps: frames over which ``sigma`` goes from ``sigma_init`` to
            ``sigma_end``.
        init_random_frames: frames of uniform-random actions before the policy acts and
            learning starts.
        frames_per_batch: frames between two bursts of ``utd_ratio * frames_per_batch``
            gradient steps (the collector batch of ``collect``).
        utd_ratio: gradient steps per collected frame.
        buffer_size: replay buffer capacity (frames).
        device: device of the networks, buffer and returned data.
        generator: CPU generator of the agent's randomness.
        seed: seeds the env and the default generator.

    Examples:
        >>> from torchrl.envs import GymEnv
        >>> agent = DDPGWarmup(GymEnv("Pendulum-v1"), hidden_sizes=[16], batch_size=8,
        ...                    init_random_frames=20, frames_per_batch=20, utd_ratio=0.1, seed=0)
        >>> data = agent.collect(40, progress=False)
        >>> data.batch_size, len(agent.replay_buffer), sorted(agent.last_losses)
        (torch.Size([40]), 40, ['loss_actor', 'loss_value', 'pred_value'])
        >>> action = agent.policy(data[:2].select("observation"))["action"]
        >>> action.shape, bool(action.abs().max() <= 2.0)
        (torch.Size([2, 1]), True)
    """

    OPTIMISED_TERMS = ("loss_actor", "loss_value")
    REPORTED_TERMS = ("loss_actor", "loss_value", "pred_value")

    def __init__(
        self,
        env: EnvBase,
        *,
        hidden_sizes: Sequence[int] = (256, 256),
        lr_actor: float = 3e-4,
        lr_critic: float = 3e-4,
        weight_decay: float = 1e-4,
        batch_size: int = 256,
        gamma: float = 0.99,
        tau: float = 0.005,
        sigma_init: float = 0.1,
        sigma_end: float = 0.1,
        annealing_num_steps: int = 1000,
        init_random_frames: int = 25000,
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
        lr_actor = check_float("lr_actor", lr_actor, 0.0, low_open=True)
        lr_critic = check_float("lr_critic", lr_critic, 0.0, low_open=True)
        weight_decay = check_float("weight_decay", weight_decay, 0.0)
        gamma = check_float("gamma", gamma, 0.0, 1.0)
        tau = check_float("tau", tau, 0.0, 1.0)
        sigma_init = check_float("sigma_init", sigma_init, 0.0)
        sigma_end = check_float("sigma_end", sigma_end, 0.0, sigma_init)
        annealing_num_steps = check_int("annealing_num_steps", annealing_num_steps, minimum=1)

        spec = env.action_spec_unbatched.to(self.device)
        obs_dim = env.observation_spec_unbatched["observation"].shape[-1]
        act_dim = spec.shape[-1]
        with self.rng_scope():
            # Initialisation draws from the agent's generator, not the caller's global RNG.
            actor_net = nn.Sequential(
                MLP(obs_dim, act_dim, num_cells=hidden_sizes, activation_class=nn.ReLU),
                _ToBox(spec.space.low, spec.space.high),
            ).to(self.device)
            q_net = MLP(obs_dim + act_dim, 1, num_cells=hidden_sizes, activation_class=nn.ReLU)
            q_net = q_net.to(self.device)
        self.actor = Actor(actor_net, in_keys=["observation"], spec=spec)
        qvalue = ValueOperator(q_net, in_keys=["observation", "action"])
        with _global_rng_from(self.generator, self.device):
            self.loss_module = DDPGLoss(
                self.actor, qvalue, loss_function="l2", delay_actor=True, delay_value=True
            )
        self.loss_module.make_value_estimator(gamma=gamma)
        self.target_updater = SoftUpdate(self.loss_module, tau=tau)
        self.optimizer = torch.optim.Adam(
            [
                {
                    "params": list(self.loss_module.actor_network_params.values(True, True)),
                    "lr": lr_actor,
                },
                {
                    "params": list(self.loss_module.value_network_params.values(True, True)),
                    "lr": lr_critic,
                },
            ],
            weight_decay=weight_decay,
        )
        self.exploration = AdditiveGaussianModule(
            spec,
            sigma_init=sigma_init,
            sigma_end=sigma_end,
            annealing_num_steps=annealing_num_steps,
            device=self.device,
        )
        self._exploration_policy = TensorDictSequential(self.actor, self.exploration)
        self._policy = TensorDictModule(
            _NoGrad(actor_net), in_keys=["observation"], out_keys=["action"]
        )

    @property
    def policy(self) -> TensorDictModule:
        """Deterministic ``observation -> action``: the actor without exploration noise."""
        return self._policy

    def _collector_policy(self) -> TensorDictModule:
        return self._exploration_policy

    def _store(self, batch) -> None:
        super()._store(batch)
        if self.frames > self.init_random_frames:
            # Anneal over the frames the noisy actor took (the random ones take no noise).
            acted = min(batch.numel(), self.frames - self.init_random_frames)
            self.exploration.step(acted)

    def _extra_state_dict(self) -> dict:
        return {**super()._extra_state_dict(), "exploration": self.exploration.state_dict()}

    def _load_extra_state_dict(self, state: dict) -> None:
        super()._load_extra_state_dict(state)
        self.exploration.load_state_dict(state["exploration"])

"""Random-policy trajectories of a known system, shared by the world-model test files."""

import torch
from tensordict import TensorDict


def random_rollouts(step, num_traj, T, generator, *, obs_dim=3, action_dim=2, clamp_s0=True):
    """Trajectories ``(num_traj, T)`` of ``s' = step(s, a)`` under uniform actions in [-1, 1].

    ``s0 ~ N(0, I)``, clipped to [-1, 1] when ``clamp_s0``.
    """
    s = torch.randn(num_traj, obs_dim, generator=generator)
    if clamp_s0:
        s = s.clamp(-1, 1)
    obs, act, nxt = [], [], []
    for _ in range(T):
        a = torch.rand(num_traj, action_dim, generator=generator) * 2 - 1
        n = step(s, a)
        obs.append(s)
        act.append(a)
        nxt.append(n)
        s = n
    return TensorDict(
        {
            "observation": torch.stack(obs, 1),
            "action": torch.stack(act, 1),
            ("next", "observation"): torch.stack(nxt, 1),
        },
        batch_size=[num_traj, T],
    )

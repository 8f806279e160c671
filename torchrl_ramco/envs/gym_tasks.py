"""The transition functions of gymnasium's continuous-control tasks, written on observations.

Model-based RL scores imagined transitions with the benchmark's true reward and ends imagined
particles with its true termination rule (PETS, Chua et al. 2018; MBPO, Janner et al. 2019;
MBMF, Nagabandi et al. 2018; mbrl-lib's ``mbrl.env.reward_fns`` / ``termination_fns``). This
module holds those of gymnasium's classic-control and MuJoCo tasks as pure, batched functions
``fn(observation, action, next_observation) -> (*batch, 1)`` (a bool for termination), each
checking its argument dims; :mod:`torchrl_ramco.envs.rewards` registers them under their
gymnasium ids in ``REWARD_FNS`` / ``TERMINATION_FNS``.

| gymnasium id | reward | termination |
|---|---|---|
| ``"Pendulum-v1"`` | :func:`pendulum_reward` | none (never terminates) |
| ``"MountainCarContinuous-v0"`` | :func:`mountain_car_continuous_reward` | :func:`mountain_car_continuous_termination` |
| ``"InvertedPendulum-v5"`` | :func:`inverted_pendulum_reward` | :func:`inverted_pendulum_termination` |
| ``"InvertedDoublePendulum-v5"`` | none (see below) | :func:`inverted_double_pendulum_termination` |
| ``"Hopper-v5"`` | none (needs the x velocity) | :func:`hopper_termination` |
| ``"Walker2d-v5"`` | none (needs the x velocity) | :func:`walker2d_termination` |
| ``"Ant-v5"`` | none (needs the x velocity) | :func:`ant_termination` |

The MuJoCo rules are gymnasium 1.x's ``*_v5.py`` ``terminated`` (default arguments, so
``exclude_current_positions_from_observation=True``) written on the observation, checked in
``tests/envs/test_gym_env.py`` against the real env's ``terminated`` on random rollouts (float32
observations, as :class:`~torchrl_ramco.envs.gym.GymTaskEnv` gives them). Where gymnasium's rule
reads something the observation lacks, the docstring of the rule says what and when it matters.
No MuJoCo reward except InvertedPendulum's (``1`` while alive) is a function of
``(observation, action, next_observation)``: the locomotion rewards need the x velocity of the
excluded x position, and InvertedDoublePendulum's reads the tip's MuJoCo site position and the
unclipped joint velocities; the model's reward head learns those.

Examples:
    >>> obs = torch.tensor([[1.0, 0.0, 0.0]])  # upright and still: theta = 0, thdot = 0
    >>> pendulum_reward(obs, torch.tensor([[2.0]]), obs)
    tensor([[-0.0040]])
    >>> s = torch.zeros(2, 11)
    >>> s[:, 0] = torch.tensor([1.2, 0.5])  # torso height z: healthy above 0.7
    >>> hopper_termination(s, torch.zeros(2, 3), s).squeeze(-1)
    tensor([False,  True])
"""  # noqa: E501

from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = [
    "angle_normalize",
    "ant_termination",
    "hopper_termination",
    "inverted_double_pendulum_termination",
    "inverted_pendulum_reward",
    "inverted_pendulum_termination",
    "mountain_car_continuous_reward",
    "mountain_car_continuous_termination",
    "pendulum_reward",
    "walker2d_termination",
]


def angle_normalize(angle: Tensor) -> Tensor:
    """``angle`` wrapped into ``[-pi, pi)``, as gymnasium's Pendulum does."""
    return torch.remainder(angle + math.pi, 2 * math.pi) - math.pi


def pendulum_reward(observation: Tensor, action: Tensor, next_observation: Tensor) -> Tensor:
    """Gymnasium ``Pendulum-v1``: ``-(angle_normalize(th)^2 + 0.1 thdot^2 + 0.001 u^2)``.

    ``th`` and ``thdot`` are the state *before* the step, read from ``observation = (cos th,
    sin th, thdot)``; ``u`` is the action clipped to the torque box ``[-2, 2]``, as the env
    clips it. Gymnasium computes it in float64 from the exact state: from a float32 observation
    the two agree to about 1e-6.

    Args:
        observation: ``(*batch, 3)``.
        action: ``(*batch, 1)``.
        next_observation: ``(*batch, 3)``; unused (the cost is on the current state).

    Returns:
        ``(*batch, 1)``.
    """
    _check_dims(observation, action, next_observation, 3, 1)
    theta = torch.atan2(observation[..., 1:2], observation[..., 0:1])
    thdot = observation[..., 2:3]
    torque = action.clamp(-2.0, 2.0)
    return -(angle_normalize(theta).pow(2) + 0.1 * thdot.pow(2) + 0.001 * torque.pow(2))


#: MountainCarContinuous' goal: position >= 0.45 with velocity >= 0.
_GOAL_POSITION, _GOAL_VELOCITY = 0.45, 0.0


def mountain_car_continuous_termination(
    observation: Tensor, action: Tensor, next_observation: Tensor
) -> Tensor:
    """Gymnasium ``MountainCarContinuous-v0``: the car reached the goal in ``next_observation``.

    Args:
        observation: ``(*batch, 2)`` (position, velocity); unused.
        action: ``(*batch, 1)``; unused.
        next_observation: ``(*batch, 2)``.

    Returns:
        ``(*batch, 1)`` bool: ``position' >= 0.45 and velocity' >= 0``.
    """
    _check_dims(observation, action, next_observation, 2, 1)
    position, velocity = next_observation[..., 0:1], next_observation[..., 1:2]
    return (position >= _GOAL_POSITION) & (velocity >= _GOAL_VELOCITY)


def mountain_car_continuous_reward(
    observation: Tensor, action: Tensor, next_observation: Tensor
) -> Tensor:
    """Gymnasium ``MountainCarContinuous-v0``: ``100 [goal reached] - 0.1 a^2``.

    The control cost is on the action as given (gymnasium clips the force, not the cost).

    Args:
        observation: ``(*batch, 2)``.
        action: ``(*batch, 1)``.
        next_observation: ``(*batch, 2)``.

    Returns:
        ``(*batch, 1)``.
    """
    goal = mountain_car_continuous_termination(observation, action, next_observation)
    return 100.0 * goal.to(action.dtype) - 0.1 * action.pow(2)


# gymnasium MuJoCo (v5, default arguments) -----------------------------------------------------


def _inside(value: Tensor, low: float, high: float) -> Tensor:
    """``low < value < high``, ``False`` for ``nan`` (as gymnasium's comparisons)."""
    return (value > low) & (value < high)


def inverted_pendulum_termination(
    observation: Tensor, action: Tensor, next_observation: Tensor
) -> Tensor:
    """Gymnasium ``InvertedPendulum-v5``: ``s'`` is not finite or the pole leans past 0.2 rad.

    The observation is ``(cart x, pole angle, cart v, pole angular velocity)``; gymnasium ends
    the episode when ``not isfinite(s').all() or |s'[1]| > 0.2``, exactly this.

    Args:
        observation: ``(*batch, 4)``; unused.
        action: ``(*batch, 1)``; unused.
        next_observation: ``(*batch, 4)``.

    Returns:
        ``(*batch, 1)`` bool.
    """
    _check_dims(observation, action, next_observation, 4, 1)
    finite = torch.isfinite(next_observation).all(-1, keepdim=True)
    return ~finite | (next_observation[..., 1:2].abs() > 0.2)


def inverted_pendulum_reward(
    observation: Tensor, action: Tensor, next_observation: Tensor
) -> Tensor:
    """Gymnasium ``InvertedPendulum-v5``: ``1`` for a step that does not end the episode, else 0.

    Args:
        observation: ``(*batch, 4)``.
        action: ``(*batch, 1)``.
        next_observation: ``(*batch, 4)``.

    Returns:
        ``(*batch, 1)`` in ``next_observation``'s dtype.
    """
    ended = inverted_pendulum_termination(observation, action, next_observation)
    return (~ended).to(next_observation.dtype)


#: InvertedDoublePendulum's poles: both 0.6 long, the first hinged at the cart (height 0).
_POLE_LENGTH, _TIP_MIN_HEIGHT = 0.6, 1.0


def inverted_double_pendulum_termination(
    observation: Tensor, action: Tensor, next_observation: Tensor
) -> Tensor:
    """Gymnasium ``InvertedDoublePendulum-v5``: the tip of the second pole is at height ``<= 1``.

    The observation holds ``(x, sin q1, sin q2, cos q1, cos q2, ...)`` with ``q2`` the second
    hinge's angle relative to the first pole; both poles are 0.6 long and the first hinge sits
    at height 0 (``inverted_double_pendulum.xml``), so the tip's height is
    ``0.6 cos q1 + 0.6 cos(q1 + q2) = 0.6 (c1 + c1 c2 - s1 s2)``.

    Gymnasium reads the height from MuJoCo's ``site_xpos`` of the tip, which ``mj_step``'s RK4
    integrator leaves computed from an intermediate stage of the last substep rather than from
    the final angles that the observation holds: the two heights differ by a median of 2e-6 and
    at most 3e-3 (30,000 random steps), so this rule can disagree with gymnasium only for a tip
    that ends that close to the threshold (no disagreement in 30,000 random steps and 4,724
    episode ends; ``tests/envs/test_gym_env.py`` checks 3,000).

    Args:
        observation: ``(*batch, 9)``; unused.
        action: ``(*batch, 1)``; unused.
        next_observation: ``(*batch, 9)``.

    Returns:
        ``(*batch, 1)`` bool (``nan`` heights count as ended: gymnasium's ``y <= 1`` would not
        end them, but a diverged model particle should earn nothing).
    """
    _check_dims(observation, action, next_observation, 9, 1)
    s1, s2 = next_observation[..., 1:2], next_observation[..., 2:3]
    c1, c2 = next_observation[..., 3:4], next_observation[..., 4:5]
    height = _POLE_LENGTH * (c1 + c1 * c2 - s1 * s2)
    return ~(height > _TIP_MIN_HEIGHT)


def hopper_termination(observation: Tensor, action: Tensor, next_observation: Tensor) -> Tensor:
    """Gymnasium ``Hopper-v5``: unhealthy ``s'`` (``terminate_when_unhealthy=True``).

    The observation is ``qpos[1:]`` (z, torso angle, 3 joint angles) then ``qvel`` clipped to
    ``[-10, 10]`` (6). Gymnasium is healthy while ``0.7 < z``, ``-0.2 < angle < 0.2`` and every
    entry of ``state_vector()[2:]`` (the 4 angles and the *unclipped* ``qvel``) is in
    ``(-100, 100)``. The angles are ``s'[1:5]``; the velocities are only seen clipped, so the
    velocity bound is read on the clipped ``s'[5:]`` and is exact unless a joint spins faster than
    100 (random rollouts stay below 10). ``nan`` is unhealthy, as in gymnasium.

    Args:
        observation: ``(*batch, 11)``; unused.
        action: ``(*batch, 3)``; unused.
        next_observation: ``(*batch, 11)``.

    Returns:
        ``(*batch, 1)`` bool.
    """
    _check_dims(observation, action, next_observation, 11, 3)
    z, angle = next_observation[..., 0:1], next_observation[..., 1:2]
    state = _inside(next_observation[..., 1:], -100.0, 100.0).all(-1, keepdim=True)
    healthy = _inside(z, 0.7, math.inf) & _inside(angle, -0.2, 0.2) & state
    return ~healthy


def walker2d_termination(observation: Tensor, action: Tensor, next_observation: Tensor) -> Tensor:
    """Gymnasium ``Walker2d-v5``: unhealthy ``s'`` (``terminate_when_unhealthy=True``).

    The observation is ``qpos[1:]`` (z, torso angle, 6 joint angles) then ``qvel`` clipped to
    ``[-10, 10]`` (9); gymnasium is healthy while ``0.8 < z < 2`` and ``-1 < angle < 1``, both
    in the observation: exact. ``nan`` is unhealthy, as in gymnasium.

    Args:
        observation: ``(*batch, 17)``; unused.
        action: ``(*batch, 6)``; unused.
        next_observation: ``(*batch, 17)``.

    Returns:
        ``(*batch, 1)`` bool.
    """
    _check_dims(observation, action, next_observation, 17, 6)
    z, angle = next_observation[..., 0:1], next_observation[..., 1:2]
    return ~(_inside(z, 0.8, 2.0) & _inside(angle, -1.0, 1.0))


#: Ant-v5's ``qpos[2:]`` (13) and ``qvel`` (14) lead its observation; 78 contact forces follow
#: by default (``include_cfrc_ext_in_observation=True``).
_ANT_STATE_DIM, _ANT_OBS_DIMS = 27, (27, 105)


def ant_termination(observation: Tensor, action: Tensor, next_observation: Tensor) -> Tensor:
    """Gymnasium ``Ant-v5``: unhealthy ``s'`` (``terminate_when_unhealthy=True``).

    Gymnasium is healthy while ``state_vector()`` (``qpos``, ``qvel``) is finite and the torso's
    height ``qpos[2]`` is in ``[0.2, 1]`` (closed). The observation starts with ``qpos[2:]`` and
    ``qvel`` (27 entries, so the height is ``s'[0]``), then the clipped contact forces (78, unless
    ``include_cfrc_ext_in_observation=False``: both layouts are accepted). The finiteness check
    reads those 27: it misses only a non-finite x or y position (excluded from the observation)
    next to finite everything else, which a diverging simulation does not produce.

    Args:
        observation: ``(*batch, 105)`` or ``(*batch, 27)``; unused.
        action: ``(*batch, 8)``; unused.
        next_observation: as ``observation``.

    Returns:
        ``(*batch, 1)`` bool.
    """
    dim = next_observation.shape[-1] if next_observation.ndim else None
    if dim not in _ANT_OBS_DIMS:
        raise ValueError(
            f"next_observation must have shape (..., 105) or (..., 27), got "
            f"{tuple(next_observation.shape)}"
        )
    _check_dims(observation, action, next_observation, dim, 8)
    state = next_observation[..., :_ANT_STATE_DIM]
    z = next_observation[..., 0:1]
    healthy = torch.isfinite(state).all(-1, keepdim=True) & (z >= 0.2) & (z <= 1.0)
    return ~healthy


def _check_dims(
    observation: Tensor, action: Tensor, next_observation: Tensor, obs_dim: int, act_dim: int
) -> None:
    for name, value, dim in (
        ("observation", observation, obs_dim),
        ("action", action, act_dim),
        ("next_observation", next_observation, obs_dim),
    ):
        if value.ndim == 0 or value.shape[-1] != dim:
            raise ValueError(f"{name} must have shape (..., {dim}), got {tuple(value.shape)}")

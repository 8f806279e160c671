"""Controlled rollouts of a real env with an MPC planner as the policy (Algorithm 1, inner loops).

:class:`PlannerPolicy` turns any TorchRL :class:`~torchrl.modules.planners.MPCPlannerBase`
into a policy for :meth:`EnvBase.rollout` that also guarantees what a real robot needs:
every executed action is finite and inside the action spec, and a planner failure falls back
to the warm-up policy's action (and is counted): a non-finite planned action, or a
:class:`~torchrl_ramco.modules.world_model.NonFinitePredictionError` raised while planning.
It times every planning call and keeps the planner's per-step diagnostics
(``planner.last_info``) for logging.

Episodes end early when the env terminates (a fallen pendulum, a flipped robot), so the
episodes of :func:`controlled_rollouts` and :func:`random_rollouts` differ in length: each row
holds one episode padded after its end to the longest, and :data:`VALID_KEY` marks the real
steps (TorchRL's convention for padded trajectories, as ``split_trajectories`` writes it). The
padding's values are not data (zeros, or a batched row's last transition repeated). Read them with
:func:`valid_mask`, :func:`episode_lengths` and :func:`valid_steps`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import torch
from tensordict import TensorDictBase, pad
from torchrl.envs import EnvBase
from tqdm.auto import tqdm

from torchrl_ramco._checks import check_float, check_int
from torchrl_ramco.modules.world_model import NonFinitePredictionError
from torchrl_ramco.results.transitions import VALID_KEY
from torchrl_ramco.trainers.baselines import UniformPolicy
from torchrl_ramco.trainers.protocols import MPCPolicyProtocol

__all__ = ["PlannerPolicy", "controlled_rollouts", "random_rollouts"]


def _rollout(env: EnvBase, max_steps: int, policy: Callable) -> TensorDictBase:
    """One (batched) rollout of ``env`` to ``max_steps`` or until every episode in it is done.

    An unbatched env stops at its episode's done flag. A batched env runs until all its rows
    are done (TorchRL's ``break_when_all_done``): a row done earlier takes no further step
    (partial steps; an env that cannot skip rows steps them anyway) and repeats its last
    transition, which :func:`_join_episodes` marks as padding.
    """
    if env.batch_size:
        return env.rollout(max_steps, policy=policy, break_when_all_done=True)
    return env.rollout(max_steps, policy=policy, break_when_any_done=True)


def _join_episodes(rollouts: list[TensorDictBase]) -> TensorDictBase:
    """Join rollouts of batch ``(T_i,)`` or ``(*B, T_i)`` into padded ``(num_episodes, T)``.

    Every row is one episode, real up to its first done flag (included) and padding after it
    (a batched rollout's rows end at their own done flags); shorter rollouts are padded with
    zeros to the longest ``T``. :data:`VALID_KEY` marks the real steps.

    Examples:
        >>> from tensordict import TensorDict
        >>> def episode(length):
        ...     done = torch.zeros(length, 1, dtype=torch.bool)
        ...     done[-1] = True
        ...     return TensorDict({("next", "done"): done}, batch_size=[length])
        >>> joined = _join_episodes([episode(3), episode(1)])
        >>> joined.shape, joined[VALID_KEY].sum(-1).tolist()
        (torch.Size([2, 3]), [3, 1])
    """
    rows = []
    for td in rollouts:
        td = td.reshape(-1, td.shape[-1]) if td.ndim > 1 else td.unsqueeze(0)
        done = td.get(("next", "done")).reshape(*td.shape, -1).any(-1).long()
        rows.append(td.set(VALID_KEY, (done.cumsum(-1) - done) == 0))
    length = max(td.shape[-1] for td in rows)
    rows = [
        td if td.shape[-1] == length else pad(td, [0, 0, 0, length - td.shape[-1]]) for td in rows
    ]
    return torch.cat(rows, 0)


class PlannerPolicy:
    """A planner as a real-env policy: one planner call per real step for the whole env batch.

    Args:
        planner: a TorchRL MPC planner (e.g. ``CVaRPlanner``) called as ``planner(td)`` on a
            tensordict of batch ``(*batch,)`` holding ``"observation"``; it writes
            ``"action"`` of shape ``(*batch, action_dim)``.
        action_spec: the *real* env's action spec; executed actions are projected onto it.
        fallback_policy: a deterministic TensorDict policy (the warm-up agent's) used for the
            rows whose planned action is not finite; ``None`` falls back to the centre of the
            action box (zero for ``Bounded(-1, 1)``).
        progress: an optional tqdm bar advanced once per real step.
        action_noise: std of Gaussian noise added to every planned action before the
            projection onto the box (exploration in the real rollouts); ``0``: none.
        generator: randomness of that noise.

    Attributes:
        planning_ms: wall-clock milliseconds of every planning call.
        infos: the planner's ``last_info`` after every call (empty dicts if it has none).
        num_fallbacks: rows whose action came from the fallback policy instead of the planner.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> spec = Bounded(-1.0, 1.0, shape=(2,))
        >>> def broken_planner(td):
        ...     return td.set("action", torch.full((*td.batch_size, 2), float("nan")))
        >>> policy = PlannerPolicy(broken_planner, spec)
        >>> td = policy(TensorDict({"observation": torch.zeros(3, 4)}, batch_size=[3]))
        >>> td["action"].abs().max().item(), policy.num_fallbacks
        (0.0, 3)
    """

    def __init__(
        self,
        planner: Callable[[TensorDictBase], TensorDictBase],
        action_spec: Any,
        *,
        fallback_policy: Callable[[TensorDictBase], TensorDictBase] | None = None,
        progress: tqdm | None = None,
        action_noise: float = 0.0,
        generator: torch.Generator | None = None,
    ) -> None:
        self.action_noise = check_float("action_noise", action_noise, 0.0)
        self.generator = generator
        self.planner = planner
        self.action_spec = action_spec
        self.fallback_policy = fallback_policy
        self.progress = progress
        self.planning_ms: list[float] = []
        self.infos: list[dict[str, float]] = []
        self.num_fallbacks = 0

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Plan one action per batch row and write it to ``tensordict["action"]``."""
        start = time.perf_counter()
        try:
            action = self.planner(tensordict.select("observation").clone()).get("action")
        except NonFinitePredictionError:
            # The world model diverged on this state: no plan can be trusted, all rows fall back.
            action = torch.full(
                (*tensordict.batch_size, self.action_spec.shape[-1]),
                float("nan"),
                device=tensordict.device,
            )
        self.planning_ms.append(1e3 * (time.perf_counter() - start))
        bad = ~torch.isfinite(action).all(dim=-1)
        if bad.any():
            self.num_fallbacks += int(bad.sum())
            action = torch.where(bad.unsqueeze(-1), self._fallback(tensordict), action)
        if self.action_noise > 0:
            noise = torch.randn(
                action.shape, generator=self.generator, dtype=action.dtype, device=action.device
            )
            action = action + self.action_noise * noise
        # The planner already projects, but a real actuator must never see an action outside
        # the box whatever planner is plugged in, so project again against the real spec.
        tensordict.set("action", self.action_spec.project(action))
        if isinstance(self.planner, MPCPolicyProtocol):
            self.infos.append(_scalar_info(self.planner.last_info))
        else:
            self.infos.append({})
        if self.progress is not None:
            self.progress.update(1)
        return tensordict

    def _fallback(self, tensordict: TensorDictBase) -> torch.Tensor:
        if self.fallback_policy is not None:
            with torch.no_grad():
                out = self.fallback_policy(tensordict.select("observation").clone())
            action = out.get("action")
            if torch.isfinite(action).all():
                return action
        low, high = self.action_spec.space.low, self.action_spec.space.high
        centre = torch.where(torch.isfinite(low + high), (low + high) / 2, torch.zeros_like(low))
        return centre.expand(*tensordict.batch_size, *self.action_spec.shape[-1:])


def controlled_rollouts(
    env: EnvBase,
    planner: Callable[[TensorDictBase], TensorDictBase],
    num_episodes: int,
    *,
    max_steps: int,
    fallback_policy: Callable[[TensorDictBase], TensorDictBase] | None = None,
    progress: bool = True,
    description: str = "controlled rollouts",
    action_noise: float = 0.0,
    generator: torch.Generator | None = None,
) -> tuple[TensorDictBase, PlannerPolicy]:
    """Run ``num_episodes`` real episodes with the planner choosing every action (MPC).

    A real env of batch size ``(B,)`` runs ``ceil(num_episodes / B)`` batched rollouts; each
    real step is *one* planner call for all ``B`` rows. The planner's warm-start memory is
    cleared (``planner.reset()``) at the start of every rollout. An episode ends at
    ``max_steps`` or at its done flag (terminated or truncated); a batched rollout goes on
    until all its ``B`` episodes have ended, the rows done earlier waiting (TorchRL's partial
    steps, ``break_when_all_done``).

    Args:
        env: the real env, batch size ``()`` or ``(B,)``.
        planner: the MPC planner.
        num_episodes: episodes wanted (C of Algorithm 1); rounded up to a multiple of ``B``.
        max_steps: episode length cap (the envs truncate at 100 steps themselves).
        fallback_policy: see :class:`PlannerPolicy`.
        progress: show a tqdm bar of real steps.
        description: the bar's label.
        action_noise: see :class:`PlannerPolicy`.
        generator: randomness of the action noise.

    Returns:
        ``(rollouts, policy)``: ``rollouts`` of batch ``(num_rollouts * B, T)``, one episode
        per row, with the env's keys and :data:`VALID_KEY` (``T`` is the longest episode, the
        shorter ones are padded), and the :class:`PlannerPolicy` holding per-step timings and
        planner diagnostics.
    """
    num_episodes = check_int("num_episodes", num_episodes, minimum=1)
    batch = max(1, math.prod(env.batch_size))
    num_rollouts = math.ceil(num_episodes / batch)
    bar = tqdm(total=num_rollouts * max_steps, desc=description, disable=not progress)
    policy = PlannerPolicy(
        planner, env.action_spec, fallback_policy=fallback_policy, progress=bar,
        action_noise=action_noise, generator=generator,
    )  # fmt: skip
    episodes = []
    for _ in range(num_rollouts):
        if isinstance(planner, MPCPolicyProtocol):
            planner.reset()
        with torch.no_grad():
            episodes.append(_rollout(env, max_steps, policy))
    bar.close()
    return _join_episodes(episodes), policy


def random_rollouts(
    env: EnvBase, num_episodes: int, *, max_steps: int, generator: torch.Generator | None = None
) -> TensorDictBase:
    """Real episodes under uniformly random actions in the action box (the random baseline).

    Args:
        env: the real env, batch size ``()`` or ``(B,)``, with a bounded action spec.
        num_episodes: episodes wanted, rounded up to a multiple of ``B``.
        max_steps: episode length cap.
        generator: draws the actions (the global RNG is left alone).

    Returns:
        Rollouts of batch ``(num_rollouts * B, T)`` padded as :func:`controlled_rollouts`'.
    """
    num_episodes = check_int("num_episodes", num_episodes, minimum=1)
    uniform = UniformPolicy(env.action_spec, generator)
    batch = max(1, math.prod(env.batch_size))
    episodes = []
    for _ in range(math.ceil(num_episodes / batch)):
        episodes.append(_rollout(env, max_steps, uniform))
    return _join_episodes(episodes)


def _scalar_info(info: Any) -> dict[str, float]:
    """Reduce a planner's ``last_info`` to floats (batch entries are averaged)."""
    out: dict[str, float] = {}
    for key, value in (info or {}).items():
        if isinstance(value, torch.Tensor):
            if value.numel() == 0 or not (value.is_floating_point() or value.dtype == torch.long):
                continue
            out[key] = float(value.float().mean())
        elif isinstance(value, (int, float)) and not isinstance(value, bool):
            out[key] = float(value)
    return out

"""A run's episode log: one results row per real episode, read off the real data.

:class:`EpisodeLog` records the rows (:mod:`~torchrl_ramco.results.rows`) of every phase
of a loop from the real data it produced; the functions below read the per-episode quantities
(return, end, length, and the optional per-episode functions: forward displacement, hazard
steps) off that data.

Real episodes reach a loop in two layouts:

* *rollouts* of batch ``(num_episodes, T)``, one contiguous episode per row (what
  :func:`~torchrl_ramco.trainers.rollout.controlled_rollouts` returns), episodes shorter than
  ``T`` padded after their end, their real steps marked by
  :data:`~torchrl_ramco.results.transitions.VALID_KEY` (every step is real without it);
* an agent's *flat data* (what a warm-up agent's ``collect`` returns), a ``(N,)`` stream of
  transitions in which done flags delimit the episodes, and whose returns the agent reports
  itself (``episode_returns``).

Only an unbatched env's flat data are in time order (a batch's are ordered by env, then time):
its episodes' lengths, forward displacements and hazard steps are exact, a batched env's are
unknown (-1 and NaN). The rows these quantities go into are defined in
:mod:`~torchrl_ramco.results.rows`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from typing import Any

import torch
from tensordict import TensorDictBase

from torchrl_ramco.results.rows import episode_row
from torchrl_ramco.results.transitions import episode_lengths, valid_mask

__all__ = [
    "EpisodeFn",
    "EpisodeLog",
    "ForwardFn",
    "HazardFn",
    "rollout_returns",
    "rollout_values",
    "segment_ends",
    "segment_lengths",
    "segment_values",
]

#: A per-episode quantity: ``(*episodes, T)`` rollouts, each row one contiguous episode of real
#: steps, ``-> (*episodes,)``.
EpisodeFn = Callable[[TensorDictBase], torch.Tensor]
#: ``(*episodes, T)`` rollouts ``-> (*episodes,)`` forward displacement in metres.
ForwardFn = EpisodeFn
#: ``(*episodes, T)`` rollouts ``-> (*episodes,)`` steps whose next state lies in the env's
#: hazard region (e.g. :meth:`~torchrl_ramco.envs.eidos.EidosEnv.hazard_steps`).
HazardFn = EpisodeFn
#: ``(*episodes, T)`` rollouts ``-> (*episodes,)`` steps whose next state has the robot flipped
#: (e.g. :meth:`~torchrl_ramco.envs.antx.AntXEnv.flip_steps`).
FlipFn = EpisodeFn

_LOG = logging.getLogger(__name__)


def rollout_returns(rollouts: TensorDictBase) -> list[float]:
    """Undiscounted return of every episode of ``(num_episodes, T)`` rollouts (real steps only).

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl_ramco.trainers.rollout import VALID_KEY
        >>> td = TensorDict({("next", "reward"): torch.ones(2, 3, 1),
        ...                  VALID_KEY: torch.tensor([[True, True, True], [True, False, False]])},
        ...                 batch_size=[2, 3])
        >>> rollout_returns(td)
        [3.0, 1.0]
    """
    reward = rollouts.get(("next", "reward"))
    reward = torch.where(valid_mask(rollouts).unsqueeze(-1), reward, torch.zeros_like(reward))
    return [float(r) for r in reward.sum(dim=(-2, -1))]


def rollout_values(fn: EpisodeFn | None, rollouts: TensorDictBase) -> list[float]:
    """``fn`` of each ``(num_episodes, T)`` episode (NaN without ``fn``).

    ``fn`` sees each episode up to its last real step (padded episodes one at a time).
    """
    if fn is None:
        return [math.nan] * rollouts.shape[0]
    lengths = episode_lengths(rollouts).tolist()
    if all(length == rollouts.shape[-1] for length in lengths):
        return [float(d) for d in fn(rollouts)]
    return [float(fn(rollouts[k : k + 1, :length])[0]) for k, length in enumerate(lengths)]


def segment_ends(data: TensorDictBase, num_episodes: int, total: int) -> list[int]:
    """Step (1-based index in the flat ``data``) at which each of its episodes ended.

    Args:
        data: an agent's transitions, any batch shape (flattened in its order).
        num_episodes: episodes the agent reports for these data (``len`` of its new returns).
        total: transitions in ``data``.

    Returns:
        The done flags' positions if there are ``num_episodes`` of them, otherwise (an agent
        that reports its returns differently from the done flags) ``num_episodes`` ends
        spread evenly over ``total``.
    """
    done = data.reshape(-1).get(("next", "done")).reshape(-1)
    ends = (torch.nonzero(done).reshape(-1) + 1).tolist()
    if len(ends) == num_episodes:
        return ends
    return [round(total * (k + 1) / max(num_episodes, 1)) for k in range(num_episodes)]


def _in_time_order(data: TensorDictBase, ends: Sequence[int], batched: bool) -> bool:
    # Only an unbatched env's data are one time-ordered stream, and only done-flag ends
    # (not evenly spread ones) delimit its episodes.
    done = int(data.reshape(-1).get(("next", "done")).sum())
    return not batched and done == len(ends)


def segment_lengths(data: TensorDictBase, ends: Sequence[int], batched: bool) -> list[int]:
    """Steps of each episode of flat ``data`` ending at ``ends`` (-1 where unknown).

    The first episode counts from the start of ``data`` (an episode begun before, e.g. in an
    earlier ``collect`` call, counts only its steps here). Unknown (-1) for a batched env's
    data or ends that are not done flags (see :func:`segment_ends`).
    """
    if not _in_time_order(data, ends, batched):
        return [-1] * len(ends)
    starts = [0, *ends[:-1]]
    return [b - a for a, b in zip(starts, ends)]


def segment_values(
    fn: EpisodeFn | None, data: TensorDictBase, ends: Sequence[int], batched: bool
) -> list[float]:
    """``fn`` of the episodes of flat ``data`` ending at ``ends``, each as a ``(1, T)`` rollout.

    NaN without ``fn`` and where :func:`segment_lengths` is unknown.
    """
    if fn is None or not _in_time_order(data, ends, batched):
        return [math.nan] * len(ends)
    flat = data.reshape(-1)
    starts = [0, *ends[:-1]]
    return [float(fn(flat[a:b].unsqueeze(0))[0]) for a, b in zip(starts, ends)]


class EpisodeLog:
    """A run's results rows, one per real episode, recorded from the data each phase produced.

    The rows are :func:`~torchrl_ramco.results.rows.episode_row` dicts.

    Args:
        algorithm: the run's algorithm: the name of its training rows.
        env_name: the env's name in the rows, or ``None``.
        seed: the run's seed in the rows, or ``None``.
        batch_size: the real env's batch size, ``()`` or ``(B,)``: B episodes run side by side
            in a rollout, and a batched agent's flat data interleave the envs.
        forward_displacement: ``(*episodes, T)`` rollouts ``-> (*episodes,)`` forward
            displacement in metres, or ``None`` (no position: NaN).
        hazard_steps: ``(*episodes, T)`` rollouts ``-> (*episodes,)`` steps whose next state
            lies in the env's hazard region (``EidosEnv.hazard_steps``), or ``None`` (no
            hazard: NaN).
        flip_steps: ``(*episodes, T)`` rollouts ``-> (*episodes,)`` steps whose next state
            has the robot flipped (``AntXEnv.flip_steps``), or ``None`` (NaN).

    Attributes:
        rows: the rows, in the order recorded (plain dicts: checkpoint them as they are).

    Examples:
        >>> from tensordict import TensorDict
        >>> log = EpisodeLog(algorithm="pets", env_name="eidos", seed=0)
        >>> done = torch.zeros(2, 3, 1, dtype=torch.bool)
        >>> rollouts = TensorDict({("next", "reward"): torch.ones(2, 3, 1),
        ...                        ("next", "done"): done}, batch_size=[2, 3])
        >>> rows = log.record_rollouts("control", rollouts, real_steps=10, t0=0.0, t1=2.0)
        >>> [(r["episode"], r["real_steps_end"], r["return"], r["length"], r["wall_s"])
        ...  for r in rows]
        [(0, 13, 3.0, 3, 1.0), (1, 16, 3.0, 3, 2.0)]

        An episode that ended after its first step (padded, see
        :data:`~torchrl_ramco.results.transitions.VALID_KEY`) counts that step only:

        >>> from torchrl_ramco.trainers.rollout import VALID_KEY
        >>> rollouts[VALID_KEY] = torch.tensor([[True, True, True], [True, False, False]])
        >>> rows = log.record_rollouts("control", rollouts, real_steps=16, t0=2.0, t1=4.0)
        >>> [(r["real_steps_end"], r["return"], r["length"]) for r in rows]
        [(19, 3.0, 3), (20, 1.0, 1)]
    """

    def __init__(
        self,
        *,
        algorithm: str,
        env_name: str | None = None,
        seed: int | None = None,
        batch_size: Sequence[int] = (),
        forward_displacement: ForwardFn | None = None,
        hazard_steps: HazardFn | None = None,
        flip_steps: FlipFn | None = None,
    ) -> None:
        self.algorithm, self.env_name, self.seed = algorithm, env_name, seed
        self.batch = max(1, math.prod(batch_size))
        self.forward_displacement = forward_displacement
        self.hazard_steps = hazard_steps
        self.flip_steps = flip_steps
        self.rows: list[dict[str, Any]] = []

    @property
    def metric_fns(self) -> dict[str, EpisodeFn | None]:
        """The per-episode functions by the :func:`episode_row` argument they fill."""
        return {
            "forward_m": self.forward_displacement,
            "hazard_steps": self.hazard_steps,
            "flip_steps": self.flip_steps,
        }

    def record_rollouts(
        self,
        phase: str,
        rollouts: TensorDictBase,
        *,
        real_steps: int,
        t0: float,
        t1: float,
        iteration: int = -1,
        algorithm: str | None = None,
    ) -> list[dict[str, Any]]:
        """Rows of ``(num_episodes, T)`` rollouts, run from wall second ``t0`` to ``t1``.

        Args:
            phase: the rows' phase.
            rollouts: one episode per row, ``num_episodes`` a multiple of B, padded rows
                marked by :data:`~torchrl_ramco.results.transitions.VALID_KEY` (as
                :func:`~torchrl_ramco.trainers.rollout.controlled_rollouts` returns them).
                An episode's length, return, forward displacement, hazard and flip steps
                count its real steps.
            real_steps: real training steps before the rollouts. Episode ``k`` ended with
                batched rollout ``k // B``: at ``real_steps`` plus the real steps of the
                rollouts up to that one (``(k // B + 1) * B * T`` if no episode ended early;
                an ``eval`` phase takes no training step: at ``real_steps``), and at the
                share ``(k // B + 1) / num_rollouts`` of ``t0 -> t1``.
            t0: run wall seconds when the rollouts started.
            t1: run wall seconds when they ended.
            iteration: the rows' iteration (-1: none).
            algorithm: the rows' algorithm (an ``eval`` controller's name); default the run's.

        Returns:
            The new rows.
        """
        n = rollouts.shape[0]
        lengths = episode_lengths(rollouts).tolist()
        num_rollouts = math.ceil(n / self.batch)
        done = [(k // self.batch + 1) for k in range(n)]
        # Real steps when batched rollout d - 1 ended: those of its rows and the earlier ones'.
        steps = [sum(lengths[: d * self.batch]) for d in done]
        ends = [real_steps + (0 if phase == "eval" else s) for s in steps]
        return self._append(
            phase,
            rollout_returns(rollouts),
            ends,
            lengths,
            [t0 + (t1 - t0) * d / num_rollouts for d in done],
            {name: rollout_values(fn, rollouts) for name, fn in self.metric_fns.items()},
            iteration,
            algorithm,
        )

    def record_segment(
        self,
        phase: str,
        data: TensorDictBase,
        returns: Sequence[float],
        *,
        start: int,
        t0: float,
        t1: float,
        iteration: int = -1,
    ) -> list[dict[str, Any]]:
        """Rows of the episodes an agent completed in its flat ``data`` (one ``collect``).

        Args:
            phase: the rows' phase.
            data: the agent's transitions, which joined D after its first ``start``.
            returns: the agent's returns of the episodes completed in ``data``, in order.
            start: real training steps before ``data``; an episode ends at ``start`` plus its
                end in ``data`` (:func:`segment_ends`), and at the same share of ``t0 -> t1``
                as of ``data``'s steps (the agent returns all its episodes at once).
            t0: run wall seconds when the agent started collecting.
            t1: run wall seconds when it returned.
            iteration: the rows' iteration (-1: none).

        Returns:
            The new rows.
        """
        total = data.numel()
        ends = segment_ends(data, len(returns), total)
        batched = self.batch > 1
        return self._append(
            phase,
            [float(r) for r in returns],
            [start + end for end in ends],
            segment_lengths(data, ends, batched),
            [t0 + (t1 - t0) * end / total for end in ends],
            {name: segment_values(fn, data, ends, batched) for name, fn in self.metric_fns.items()},
            iteration,
            None,
        )

    def _append(
        self,
        phase: str,
        returns: Sequence[float],
        ends: Sequence[int],
        lengths: Sequence[int],
        walls: Sequence[float],
        metrics: dict[str, Sequence[float]],
        iteration: int,
        algorithm: str | None,
    ) -> list[dict[str, Any]]:
        first = len(self.rows)
        per_row = [dict(zip(metrics, v, strict=True)) for v in zip(*metrics.values(), strict=True)]
        columns = zip(returns, ends, lengths, walls, per_row, strict=True)
        for ret, end, length, wall, values in columns:
            self.rows.append(
                episode_row(
                    algorithm=algorithm or self.algorithm,
                    phase=phase,
                    episode=len(self.rows),
                    real_steps_end=end,
                    episode_return=ret,
                    wall_s=wall,
                    length=length,
                    env=self.env_name,
                    seed=self.seed,
                    iteration=iteration,
                    **values,
                )
            )
        return self.rows[first:]

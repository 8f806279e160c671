"""MBPO's model data (Janner et al. 2019, Alg. 2 lines 7-10): branched rollouts and ``D_model``.

:class:`BranchedRollouts` owns the model-data side of the MBPO loop
(:class:`~torchrl_ramco.trainers.mbpo.MBPOTrainer` composes one):

* **generation**: ``k`` rollouts, each from the observation of a real transition drawn from
  ``D_env`` (the SAC agent's replay buffer), of the current rollout length: actions from the
  stochastic SAC actor, a random elite per row and step, the next state drawn from its
  Gaussian, the reward from the env's known ``reward_fn`` (or the model's reward head), an
  optional ``termination_fn`` stopping terminated rows; rows whose prediction is not finite are
  dropped;
* **the buffer** ``D_model``: a ``TensorDictReplayBuffer`` on a ``LazyTensorStorage`` whose
  capacity keeps the rollouts of the last ``retain_epochs`` epochs (MBPO's
  ``model_retain_epochs``); with a ``rollout_schedule`` (:func:`rollout_length_at`) it is
  resized as the length grows, keeping its newest rows (MBPO's ``_reallocate_model_pool``);
* **the mix**: SAC minibatches of ``int(batch_size * real_ratio)`` real rows, the rest model
  rows (all real while ``D_model`` is empty).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from torchrl_ramco._checks import ArgumentError, check_float, check_int
from torchrl_ramco.results.transitions import TRANSITION_KEYS
from torchrl_ramco.warmup.sac import SACWarmup, load_replay_state_dict, replay_state_dict

__all__ = [
    "TRANSITION_KEYS",
    "BranchedRollouts",
    "TransitionFn",
    "check_schedule",
    "rollout_length_at",
]


#: ``(observation, action, next_observation) -> (..., 1)`` reward or bool termination.
TransitionFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]


def rollout_length_at(
    epoch: int, rollout_length: int, schedule: Sequence[int] | None = None
) -> int:
    """Branched-rollout length at an epoch: fixed, or MBPO's linear schedule.

    Args:
        epoch: epochs of the loop completed (``>= 0``).
        rollout_length: the length without a schedule.
        schedule: ``(min_epoch, max_epoch, min_length, max_length)``: ``min_length`` up to
            ``min_epoch``, ``max_length`` from ``max_epoch`` on, linear in between (rounded
            down, as MBPO's ``set_rollout_length``).

    Examples:
        >>> [rollout_length_at(e, 1, (20, 100, 1, 15)) for e in (0, 20, 60, 100, 300)]
        [1, 1, 8, 15, 15]
        >>> rollout_length_at(7, 3)
        3
    """
    if schedule is None:
        return rollout_length
    min_epoch, max_epoch, min_length, max_length = schedule
    frac = (epoch - min_epoch) / (max_epoch - min_epoch)
    value = min_length + frac * (max_length - min_length)
    return int(min(max(value, min_length), max_length))


def check_schedule(value: Any) -> tuple[int, int, int, int] | None:
    """``rollout_schedule`` checked: ``None`` or ``(min_epoch, max_epoch, min_length, max_length)``.

    Raises:
        ValueError: naming ``rollout_schedule`` (and the entry).
    """
    if value is None:
        return None
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence) or len(value) != 4:
        raise ArgumentError(
            "rollout_schedule",
            f" must be None or (min_epoch, max_epoch, min_length, max_length), got {value!r}",
        )
    min_epoch = check_int("rollout_schedule[0] (min_epoch)", value[0], minimum=0)
    max_epoch = check_int("rollout_schedule[1] (max_epoch)", value[1], minimum=min_epoch + 1)
    min_length = check_int("rollout_schedule[2] (min_length)", value[2], minimum=1)
    max_length = check_int("rollout_schedule[3] (max_length)", value[3], minimum=1)
    return (min_epoch, max_epoch, min_length, max_length)


class BranchedRollouts:
    """MBPO's branched rollouts from real states and the model buffer ``D_model`` they fill.

    Janner et al. 2019, Alg. 2: "sample s_t uniformly from D_env; perform k-step model rollout
    starting from s_t using policy pi; add to D_model" and "update policy parameters on model
    data" (here mixed with ``real_ratio`` real rows, as MBPO's code). See the module docstring.

    Args:
        model: the ``GaussianEnsembleWorldModel`` (``sample_elite_members``, ``reward_head``).
        agent: the :class:`~torchrl_ramco.warmup.sac.SACWarmup`: its replay buffer is ``D_env``,
            its stochastic ``actor`` acts in the model, its ``batch_size`` is the minibatch, its
            ``device`` that of ``D_model``; its ``rng_scope`` drives buffer sampling and actions.
        reward_fn: ``(obs, act, next_obs) -> (..., 1)`` reward of model transitions; ``None``:
            the model's reward head (``model.reward_head`` must be True).
        termination_fn: ``(obs, act, next_obs) -> bool (..., 1)``; a terminated model row is
            stored with ``terminated=True`` and its rollout stops. ``None``: never.
        model_rollouts_per_step: rollouts per real step (paper 400); sizes ``D_model``.
        rollout_length: model steps per rollout without a schedule (paper default 1).
        rollout_schedule: ``None`` or ``(min_epoch, max_epoch, min_length, max_length)``
            (:func:`rollout_length_at`).
        epoch_length: real steps per epoch (paper 1000).
        retain_epochs: epochs of rollouts ``D_model`` keeps: capacity :meth:`capacity`.
        real_ratio: fraction of real rows in each minibatch of :meth:`sample_batch`.
        generator: the generator of the members and Gaussian draws; ``None``: a fresh seeded one.

    Attributes:
        buffer: ``D_model``.
        length: the current rollout length.
        batches: calls of :meth:`generate` so far.
        rows_added: model transitions added so far.

    Examples:
        >>> import torch
        >>> from torchrl_ramco.envs.eidos import EidosEnv
        >>> from torchrl_ramco.modules.ensemble import GaussianEnsembleWorldModel
        >>> env = EidosEnv(state_dim=3, action_dim=2, hidden_dim=8, max_steps=10)
        >>> agent = SACWarmup(env, hidden_sizes=[16], batch_size=8, init_random_frames=20,
        ...                   seed=0)
        >>> _ = agent.stream(20, learn=False)
        >>> agent.close_stream()
        >>> model = GaussianEnsembleWorldModel(3, 2, ensemble_size=3, num_elites=2,
        ...                                    hidden_sizes=(16,))
        >>> rollouts = BranchedRollouts(model, agent, reward_fn=env.reward_fn,
        ...                             model_rollouts_per_step=4, epoch_length=5,
        ...                             rollout_schedule=(0, 2, 1, 3), real_ratio=0.25,
        ...                             generator=torch.Generator().manual_seed(0))
        >>> rollouts.generate(6), rollouts.capacity(1)
        (6, 20)
        >>> rollouts.set_epoch(2)  # length 3: D_model resized to 60 rows, its 6 rows kept
        >>> rollouts.length, rollouts.generate(5), len(rollouts.buffer)
        (3, 15, 21)
        >>> rollouts.sample_batch().shape  # 2 real rows, then 6 model rows
        torch.Size([8])
    """

    #: The arguments that are fields of :class:`~torchrl_ramco.trainers.settings.MBPOSettings`.
    SETTINGS: tuple[str, ...] = (
        "model_rollouts_per_step",
        "rollout_length",
        "rollout_schedule",
        "epoch_length",
        "retain_epochs",
        "real_ratio",
    )

    def __init__(
        self,
        model: torch.nn.Module,
        agent: SACWarmup,
        *,
        reward_fn: TransitionFn | None = None,
        termination_fn: TransitionFn | None = None,
        model_rollouts_per_step: int = 400,
        rollout_length: int = 1,
        rollout_schedule: Sequence[int] | None = None,
        epoch_length: int = 1000,
        retain_epochs: int = 1,
        real_ratio: float = 0.05,
        generator: torch.Generator | None = None,
    ) -> None:
        if reward_fn is None and not model.reward_head:
            raise ValueError("reward_fn is None and the model has no reward head: give one")
        for name, fn in (("reward_fn", reward_fn), ("termination_fn", termination_fn)):
            if fn is not None and not callable(fn):
                raise ValueError(f"{name} must be None or a callable, got {type(fn).__name__}")
        if generator is not None and not isinstance(generator, torch.Generator):
            raise ValueError(f"generator must be a torch.Generator, got {type(generator)}")
        self.model, self.agent = model, agent
        self.reward_fn, self.termination_fn = reward_fn, termination_fn
        self.model_rollouts_per_step = check_int(
            "model_rollouts_per_step", model_rollouts_per_step, minimum=1
        )
        self.rollout_length = check_int("rollout_length", rollout_length, minimum=1)
        self.rollout_schedule = check_schedule(rollout_schedule)
        self.epoch_length = check_int("epoch_length", epoch_length, minimum=1)
        self.retain_epochs = check_int("retain_epochs", retain_epochs, minimum=1)
        self.real_ratio = check_float("real_ratio", real_ratio, 0.0, 1.0)
        self.generator = generator if generator is not None else torch.Generator(model.device)
        if generator is None:
            self.generator.seed()
        self.batch_size = agent.batch_size
        self.device = agent.device
        self.length = rollout_length_at(0, self.rollout_length, self.rollout_schedule)
        self.buffer = self._make_buffer(self.length)
        self.batches = 0
        self.rows_added = 0

    def capacity(self, length: int) -> int:
        """Rows of ``D_model``: ``retain_epochs`` epochs of rollouts of ``length`` steps."""
        return self.retain_epochs * self.epoch_length * self.model_rollouts_per_step * length

    def set_epoch(self, epoch: int) -> None:
        """Follow the schedule at ``epoch`` (:func:`rollout_length_at`): :meth:`set_length`."""
        self.set_length(rollout_length_at(epoch, self.rollout_length, self.rollout_schedule))

    def set_length(self, length: int) -> None:
        """Resize ``D_model`` for a new rollout length, keeping its newest rows (MBPO)."""
        if length == self.length:
            return
        rows = _chronological_rows(self.buffer)
        self.buffer = self._make_buffer(length)
        if rows is not None:
            self.buffer.extend(rows[-self.capacity(length) :])
        self.length = length

    @torch.no_grad()
    def generate(self, num_rollouts: int) -> int:
        """``num_rollouts`` model rollouts from real states of ``D_env`` into ``D_model``.

        Each starts at the observation of a real transition drawn uniformly from ``D_env`` and
        runs :attr:`length` model steps (fewer when a row terminates or its prediction is not
        finite): the SAC actor samples the action, each row's member is a uniformly drawn elite
        at every step (``model.sample_elite_members``), its Gaussian is sampled
        (``sample=True``, :attr:`generator`).

        Args:
            num_rollouts: rollouts (rows started), ``>= 1``.

        Returns:
            The model transitions added to ``D_model``.
        """
        num_rollouts = check_int("num_rollouts", num_rollouts, minimum=1)
        with self.agent.rng_scope():
            start = _sample(self.agent.replay_buffer, num_rollouts)
            obs = start["observation"].to(self.model.device, self.model.dtype)
            added = 0
            for _ in range(self.length):
                n = obs.shape[0]
                td = TensorDict({"observation": obs.to(self.device)}, batch_size=[n])
                act = self.agent.actor(td)["action"].to(obs)
                members = self.model.sample_elite_members((n,), generator=self.generator)
                next_obs, head = self.model(
                    obs, act, members=members, sample=True, generator=self.generator
                )
                reward = head if self.reward_fn is None else self.reward_fn(obs, act, next_obs)
                reward = reward.reshape(n, 1).to(obs)
                if self.termination_fn is None:
                    term = torch.zeros(n, 1, dtype=torch.bool, device=obs.device)
                else:
                    term = self.termination_fn(obs, act, next_obs).reshape(n, 1).to(torch.bool)
                finite = torch.isfinite(next_obs).all(-1) & torch.isfinite(reward).all(-1)
                rows = TensorDict(
                    {
                        "observation": obs,
                        "action": act,
                        "next": {
                            "observation": next_obs,
                            "reward": reward,
                            "done": term,
                            "terminated": term,
                            "truncated": torch.zeros_like(term),
                        },
                    },
                    batch_size=[n],
                )[finite]
                if rows.numel():
                    self.buffer.extend(rows.to(self.device))
                    added += rows.numel()
                keep = finite & ~term.squeeze(-1)
                obs = next_obs[keep]
                if not obs.shape[0]:
                    break
        self.batches += 1
        self.rows_added += added
        return added

    def sample_batch(self) -> TensorDictBase:
        """One SAC minibatch: ``int(batch_size * real_ratio)`` real rows, then model rows.

        Real rows come from ``D_env`` (the agent's replay buffer), model rows from
        :attr:`buffer`, both uniformly with replacement (TorchRL's ``RandomSampler``); all real
        while ``D_model`` is empty. Keys: :data:`TRANSITION_KEYS`.
        """
        n_real = int(self.batch_size * self.real_ratio)
        if not len(self.buffer):
            n_real = self.batch_size
        parts = []
        with self.agent.rng_scope():
            if n_real:
                real = _sample(self.agent.replay_buffer, n_real).select(*TRANSITION_KEYS)
                parts.append(real)
            if n_real < self.batch_size:
                model = _sample(self.buffer, self.batch_size - n_real)
                parts.append(model.select(*TRANSITION_KEYS))
        return torch.cat(parts, 0)

    def buffer_state_dict(self) -> dict[str, Any]:
        """``D_model`` for a checkpoint: rows, writer cursor and sampler (``replay_state_dict``)."""
        return replay_state_dict(self.buffer)

    def restore(
        self, *, length: int, buffer_state: dict[str, Any], batches: int, rows_added: int
    ) -> None:
        """Continue from a checkpoint: a ``D_model`` of ``length``'s capacity, then its rows."""
        self.batches, self.rows_added = int(batches), int(rows_added)
        self.length = int(length)
        self.buffer = self._make_buffer(self.length)
        load_replay_state_dict(self.buffer, buffer_state, self.device)

    def _make_buffer(self, length: int) -> TensorDictReplayBuffer:
        return TensorDictReplayBuffer(
            storage=LazyTensorStorage(self.capacity(length), device=self.device)
        )


def _chronological_rows(buffer: TensorDictReplayBuffer) -> TensorDictBase | None:
    """The rows of a round-robin ``LazyTensorStorage`` buffer, oldest first (None if empty)."""
    storage = buffer.storage
    n = len(storage)
    if not n:
        return None
    rows = storage.get(slice(0, n))
    if n < storage.max_size:
        return rows.clone()
    cursor = int(buffer._writer._cursor) % n  # the next write goes over the oldest row
    return torch.cat([rows[cursor:], rows[:cursor]], 0)


def _sample(buffer: TensorDictReplayBuffer, n: int) -> TensorDictBase:
    """``n`` rows of ``buffer`` (its sampler), whatever its own ``batch_size``."""
    with warnings.catch_warnings():
        # TorchRL warns when sample(n) overrides the constructor's batch_size: intended here.
        warnings.filterwarnings("ignore", message="Got conflicting batch_sizes")
        return buffer.sample(n)

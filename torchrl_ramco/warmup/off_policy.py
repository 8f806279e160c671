"""What the replay-buffer agents (SAC, DDPG) share: storage, the update schedule, the steps.

:class:`OffPolicyAgent` is a :class:`~torchrl_ramco.warmup.base.WarmupAgent` that keeps every
real frame in a TorchRL ``TensorDictReplayBuffer`` on a ``LazyTensorStorage`` and, once its
first ``init_random_frames`` uniformly random frames are in, takes ``utd_ratio *
frames_per_batch`` gradient steps after every ``frames_per_batch`` frames, as TorchRL's
``sota-implementations/sac/sac.py`` and ``ddpg/ddpg.py`` do after each collector batch. The
schedule counts frames, not collector batches, so the one agent learns the same way whether
its frames come in collector batches of ``frames_per_batch`` (:meth:`~torchrl_ramco.warmup.
base.WarmupAgent.collect`, the RAMCO warm-up) or one step at a time
(:meth:`~torchrl_ramco.warmup.base.WarmupAgent.stream`, the model-free baselines' loop, which
must stop between any two steps to checkpoint at an episode's end).

A subclass builds its networks, ``loss_module`` (a TorchRL ``LossModule``), ``optimizer`` and
``target_updater`` (``SoftUpdate``), and names the loss terms it optimises and reports.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.data import LazyTensorStorage, ReplayBuffer, TensorDictReplayBuffer
from torchrl.envs import EnvBase
from tqdm.auto import tqdm

from torchrl_ramco._checks import check_float, check_int
from torchrl_ramco.warmup.base import WarmupAgent

__all__ = ["OffPolicyAgent", "load_replay_state_dict", "replay_state_dict"]


class OffPolicyAgent(WarmupAgent):
    """Base class of the replay-buffer agents (SAC, DDPG).

    :class:`~torchrl_ramco.warmup.sac.SACWarmup` and :class:`~torchrl_ramco.warmup.ddpg.
    DDPGWarmup` build their networks and loss on it. Every frame goes to
    :attr:`replay_buffer`. While fewer than ``init_random_frames`` frames have been collected
    the collector acts uniformly at random and nothing is learned; from the batch of
    ``frames_per_batch`` frames in which they end (whatever the collector's batch), the agent
    takes ``int(utd_ratio * frames_per_batch)`` gradient steps on minibatches of
    ``batch_size`` from the buffer after every ``frames_per_batch`` frames. A ``collect`` call
    that ends on a partial batch learns from it before returning (``int(utd_ratio * frames)``
    steps), as a collector batch of that size would.

    Subclasses set :attr:`loss_module`, :attr:`optimizer` (one optimiser over every trained
    parameter, param groups for per-network learning rates) and :attr:`target_updater`, and
    the class attributes :attr:`OPTIMISED_TERMS` (summed into the loss) and
    :attr:`REPORTED_TERMS` (averaged into :attr:`last_losses`).

    Args:
        env: the real environment (``"observation"``, ``Bounded`` ``"action"``).
        batch_size: replay minibatch size.
        init_random_frames: frames of uniform-random actions before the policy acts and
            learning starts.
        frames_per_batch: frames between two bursts of gradient steps (the collector batch of
            :meth:`collect`).
        utd_ratio: gradient steps per collected frame.
        buffer_size: replay buffer capacity (frames).
        device: device of the networks, buffer and returned data.
        generator: CPU generator of the agent's randomness.
        seed: seeds the env and the default generator.

    Attributes:
        num_updates: gradient steps taken so far.
        replay_buffer: the ``TensorDictReplayBuffer`` of every real frame (capacity
            ``buffer_size``, round-robin).
    """

    #: Loss terms summed into the optimised loss.
    OPTIMISED_TERMS: tuple[str, ...] = ()
    #: Loss terms averaged into :attr:`last_losses` after each burst of steps.
    REPORTED_TERMS: tuple[str, ...] = ()

    def __init__(
        self,
        env: EnvBase,
        *,
        batch_size: int,
        init_random_frames: int,
        frames_per_batch: int,
        utd_ratio: float,
        buffer_size: int,
        device: torch.device | str | None = None,
        generator: torch.Generator | None = None,
        seed: int | None = None,
    ) -> None:
        super().__init__(
            env, frames_per_batch=frames_per_batch, device=device, generator=generator, seed=seed
        )
        self.batch_size = check_int("batch_size", batch_size, minimum=1)
        self.init_random_frames = check_int("init_random_frames", init_random_frames, minimum=0)
        self.utd_ratio = check_float("utd_ratio", utd_ratio, 0.0, low_open=True)
        buffer_size = check_int("buffer_size", buffer_size, minimum=1)
        self.num_updates = 0
        # frames collected since the last burst of gradient steps (after the random ones)
        self._frames_to_learn = 0
        self.replay_buffer = TensorDictReplayBuffer(
            storage=LazyTensorStorage(buffer_size, device=self.device), batch_size=self.batch_size
        )

    # ------------------------------------------------------------------- the schedule
    def _init_random_frames_left(self) -> int:
        return max(0, self.init_random_frames - self.frames)

    def _store(self, batch: TensorDictBase) -> None:
        self.replay_buffer.extend(self._env_keys(batch).reshape(-1))

    def _learn(self, batch: TensorDictBase) -> None:
        self._store(batch)
        # Frames owed a burst of steps, at most one batch's worth: the batch in which the
        # random frames end is learned from (as TorchRL's loop learns after the collector
        # batch that reaches init_random_frames), the earlier random ones never.
        self._frames_to_learn = min(self._frames_to_learn + batch.numel(), self.frames_per_batch)
        if (
            self.frames >= self.init_random_frames
            and self._frames_to_learn >= self.frames_per_batch
        ):
            self._learn_pending()

    def _end_collect(self) -> None:
        if self._frames_to_learn and self.frames >= self.init_random_frames:
            self._learn_pending()

    def _learn_pending(self) -> None:
        steps = int(self.utd_ratio * self._frames_to_learn)
        self._frames_to_learn = 0
        self._gradient_steps(steps, progress=False)

    # ---------------------------------------------------------------- gradient steps
    def gradient_steps(
        self,
        num_steps: int,
        *,
        sample: Callable[[], TensorDictBase] | None = None,
        progress: bool = False,
    ) -> dict[str, float]:
        """``num_steps`` updates of every network, then of the target networks.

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
        """``n`` updates on minibatches of ``sample`` (default: the replay buffer's).

        The caller holds the agent's RNG scope.
        """
        if sample is None:
            sample = self.replay_buffer.sample
        sums = dict.fromkeys(self.REPORTED_TERMS, 0.0)
        name = type(self).__name__.removesuffix("Warmup")
        for _ in tqdm(range(n), desc=f"{name} update", disable=not progress):
            loss_td = self.loss_module(sample())
            loss = sum(loss_td[key] for key in self.OPTIMISED_TERMS)
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            self.target_updater.step()
            for key in self.REPORTED_TERMS:
                sums[key] += float(loss_td[key].detach().mean())
        self.num_updates += n
        if n:
            self.last_losses = {key: value / n for key, value in sums.items()}

    def update(
        self, data: TensorDictBase, *, num_updates: int | None = None, progress: bool = True
    ) -> dict[str, float]:
        """Extend the replay buffer with ``data`` and train off-policy (Algorithm 1, last line).

        An off-policy learner may train on any policy's data, here the planner's rollouts.

        Args:
            data: new real transitions of D, any batch shape, with the keys ``collect`` returns.
            num_updates: gradient steps; defaults to ``utd_ratio * data.numel()``.
            progress: show a tqdm bar.

        Returns:
            The mean :attr:`REPORTED_TERMS` of these steps, ``num_updates`` and
            ``real_frames`` (0: an off-policy update costs no extra real step).
        """
        if num_updates is None:
            num_updates = int(self.utd_ratio * data.numel())
        self.check_num_updates(num_updates)
        self.last_update_transitions = None
        self.replay_buffer.extend(self._env_keys(data.reshape(-1), strict=False).to(self.device))
        with self.rng_scope():
            self._gradient_steps(num_updates, progress=progress)
        return {**self.last_losses, "num_updates": float(num_updates), "real_frames": 0.0}

    # ------------------------------------------------------------------ checkpointing
    def _extra_state_dict(self) -> dict[str, Any]:
        return {
            "loss_module": self.loss_module.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "replay_buffer": replay_state_dict(self.replay_buffer),
            "num_updates": self.num_updates,
            "frames_to_learn": self._frames_to_learn,
        }

    def _load_extra_state_dict(self, state: dict[str, Any]) -> None:
        self.loss_module.load_state_dict(state["loss_module"])
        self.optimizer.load_state_dict(state["optimizer"])
        load_replay_state_dict(self.replay_buffer, state["replay_buffer"], self.device)
        self.num_updates = int(state["num_updates"])
        self._frames_to_learn = int(state.get("frames_to_learn", 0))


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

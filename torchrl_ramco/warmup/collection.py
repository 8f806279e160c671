"""How a warm-up agent acts in the real env: TorchRL collectors on the agent's own RNG stream.

Two pieces that :class:`~torchrl_ramco.warmup.base.WarmupAgent` composes for its
:meth:`~torchrl_ramco.warmup.base.WarmupAgent.collect` (Algorithm 1, line 1 of the paper) and
:meth:`~torchrl_ramco.warmup.base.WarmupAgent.stream` (MBPO's one real step at a time, Janner et
al. 2019, Alg. 2):

* :class:`CollectorStream`: an endless TorchRL :class:`~torchrl.collectors.Collector` over the
  shared env that also accounts for the returns of the episodes that end in its batches;
* :func:`_global_rng_from`: the scope in which TorchRL code that draws from the *global* torch
  RNG (collectors' random frames, replay samplers, distributions) draws from the agent's
  ``generator`` instead, so that an agent's randomness is one checkpointable stream (exact
  resume from ``state_dict``) and the caller's global stream is left untouched.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector
from torchrl.envs import EnvBase

__all__ = ["CollectorStream"]


class CollectorStream:
    """An endless TorchRL ``Collector`` over a shared env, with the episode returns it sees.

    The collector resets ``env`` before its first batch and never closes it (``total_frames=-1``:
    a finished ``Collector`` would close the shared env); episodes run on from batch to batch,
    and the undiscounted return of each episode that ends in a batch is reported with it.
    :meth:`close` shuts the collector down and abandons the running episode (its return is
    never reported).

    Args:
        env: the real env, batch size ``()`` or ``(B,)``; shared, not copied.
        policy: the exploration policy (``None``: TorchRL's uniform ``RandomPolicy``).
        frames_per_batch: frames per batch, all envs together (a multiple of the env batch
            numel).
        init_random_frames: frames the collector still takes uniformly at random first.
        device: policy and storing device.

    Examples:
        >>> from torchrl.envs import GymEnv
        >>> stream = CollectorStream(
        ...     GymEnv("Pendulum-v1"), None, frames_per_batch=150, init_random_frames=0,
        ...     device=torch.device("cpu"),
        ... )
        >>> batch, ended = stream.next_batch()
        >>> batch.batch_size, ended  # Pendulum's episodes last 200 steps
        (torch.Size([1, 150]), [])
        >>> len(stream.next_batch()[1])
        1
        >>> stream.close()
    """

    def __init__(
        self,
        env: EnvBase,
        policy: TensorDictModule | None,
        *,
        frames_per_batch: int,
        init_random_frames: int,
        device: torch.device,
    ) -> None:
        self.n_env = max(1, env.batch_size.numel())
        self._collector = Collector(
            env,
            policy,
            frames_per_batch=frames_per_batch,
            total_frames=-1,  # endless: a finished Collector would close the shared env
            init_random_frames=init_random_frames,
            policy_device=device,
            storing_device=device,
            auto_register_policy_transforms=False,
        )
        try:
            self._iterator: Iterator[TensorDictBase] = iter(self._collector)
        except BaseException:
            self.close()
            raise
        # the collector starts with a reset: no episode return carries over
        self._running = torch.zeros(self.n_env, dtype=torch.float64)

    def next_batch(self) -> tuple[TensorDictBase, list[float]]:
        """The next collector batch and the returns of the episodes that end in it.

        Returns:
            ``(batch, ended)``: the batch reshaped to ``(n_env, T)`` with the collector's keys,
            and the returns of its ending episodes, env by env, each env's in time order.
        """
        batch = next(self._iterator).reshape(self.n_env, -1)
        return batch, self._record_returns(batch)

    def close(self) -> None:
        """Shut the collector down; the env stays open."""
        self._collector.shutdown(close_env=False)

    def _record_returns(self, batch: TensorDictBase) -> list[float]:
        """Returns of episodes that end in ``batch`` (n_env, T); carry the rest."""
        reward = batch["next", "reward"].reshape(self.n_env, -1).to("cpu", torch.float64)
        done = batch["next", "done"].reshape(self.n_env, -1).to("cpu")
        running = self._running
        cum = reward.cumsum(-1) + running[:, None]
        out = running.clone()
        ended: list[float] = []
        for b in range(self.n_env):
            ends = cum[b][done[b]]
            if ends.numel():
                starts = torch.cat([ends.new_zeros(1), ends[:-1]])
                ended.extend((ends - starts).tolist())
                out[b] = cum[b, -1] - ends[-1]
            else:
                out[b] = cum[b, -1]
        self._running = out
        return ended


#: ids of the generators whose scope (:func:`_global_rng_from`) is open right now.
_ACTIVE_SCOPES: set[int] = set()


def _in_rng_scope(generator: torch.Generator) -> bool:
    """Whether a :func:`_global_rng_from` scope of ``generator`` is open (it is stale then)."""
    return id(generator) in _ACTIVE_SCOPES


@contextlib.contextmanager
def _global_rng_from(generator: torch.Generator, device: torch.device) -> Iterator[None]:
    """Run TorchRL code that draws from the global RNG on the agent's ``generator``.

    TorchRL's collectors (random frames), samplers and distributions draw from the global torch
    RNG. Inside this scope that RNG is forked: its state is *temporarily* replaced by the state of
    ``generator`` (and, on CUDA, the device RNG by a seed drawn from it); on exit the global state
    is restored and ``generator`` advanced to where the scope left off. The caller's global
    stream is never changed, and the agent's randomness is checkpointable through ``generator``.

    Re-entrant: inside an open scope of the same ``generator`` (a loop such as MBPO's that
    holds the scope around calls that open it themselves) it does nothing, so the draws go on
    in the one forked stream. While a scope is open, ``generator`` itself is stale (the stream
    lives in the global RNG): read its state only outside.
    """
    if id(generator) in _ACTIVE_SCOPES:
        yield
        return
    _ACTIVE_SCOPES.add(id(generator))
    try:
        with _forked_rng(generator, device):
            yield
    finally:
        _ACTIVE_SCOPES.discard(id(generator))


@contextlib.contextmanager
def _forked_rng(generator: torch.Generator, device: torch.device) -> Iterator[None]:
    cuda = [device] if device.type == "cuda" else []
    cuda_seed = int(torch.randint(0, 2**62, (), generator=generator)) if cuda else None
    with torch.random.fork_rng(devices=cuda, device_type="cuda"):
        torch.set_rng_state(generator.get_state())
        if cuda_seed is not None:
            torch.cuda.manual_seed(cuda_seed)
        try:
            yield
        finally:
            generator.set_state(torch.get_rng_state())

"""AntX: the paper's ant robot (sec. 5.1, Table 1) as a batched TorchRL environment."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence

import mujoco
import numpy as np
import torch
from mujoco.batch import Batch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from torchrl_ramco._checks import (
    ArgumentError,
    check_action,
    check_batch_size,
    check_device,
    check_float,
    check_int,
    check_optional_int,
)
from torchrl_ramco.envs._antx_model import (
    NUM_SUBSTEPS,
    antx_model,
    gymnasium_antx_kwargs,
    write_antx_xml,
)
from torchrl_ramco.modules.frames import HeadingFrame

OBSERVATION_DIM = 29
ACTION_DIM = 8
#: Seconds per AntX step: 20 RK4 substeps of 0.01 s.
DT = NUM_SUBSTEPS * 0.01


def antx_reward(
    observation: torch.Tensor,
    action: torch.Tensor,
    next_observation: torch.Tensor,
    dt: float = DT,
) -> torch.Tensor:
    """AntX reward ``(x' - x) / dt + 1 - 0.5 |a|^2`` (paper sec. 5.1, no contact cost).

    ``x`` is ``qpos[0]``, the torso's x position, the first observation entry (Table 1).
    The control cost is on the action as given (MuJoCo clamps the control to [-1, 1], gymnasium
    charges the unclamped action; so does AntX).

    Args:
        observation: ``(*batch, 29)``.
        action: ``(*batch, 8)``.
        next_observation: ``(*batch, 29)``.
        dt: seconds per step.

    Returns:
        ``(*batch, 1)``, differentiable in all three inputs.

    Examples:
        >>> obs, nxt = torch.zeros(2, 29), torch.zeros(2, 29)
        >>> nxt[:, 0] = 0.1
        >>> antx_reward(obs, torch.zeros(2, 8), nxt)
        tensor([[1.5000],
                [1.5000]])
    """
    if observation.shape[-1] != OBSERVATION_DIM or next_observation.shape[-1] != OBSERVATION_DIM:
        raise ValueError(
            f"observation and next_observation must end in {OBSERVATION_DIM}, got "
            f"{tuple(observation.shape)} and {tuple(next_observation.shape)}"
        )
    if action.shape[-1] != ACTION_DIM:
        raise ValueError(f"action must end in {ACTION_DIM}, got {tuple(action.shape)}")
    forward = (next_observation[..., 0:1] - observation[..., 0:1]) / dt
    return forward + 1.0 - 0.5 * action.pow(2).sum(-1, keepdim=True)


def torso_up(observation: torch.Tensor) -> torch.Tensor:
    """The world z component of the torso's up axis, ``(*batch,)``: 1 upright, < 0 flipped.

    ``1 - 2 (q_x^2 + q_y^2)`` of the torso's quaternion (``qpos[3:7]``, order w, x, y, z),
    normalised first.

    Examples:
        >>> obs = torch.zeros(2, OBSERVATION_DIM)
        >>> obs[0, 3] = 1.0  # identity: upright
        >>> obs[1, 4] = 1.0  # 180 degrees about x: upside down
        >>> torso_up(obs).tolist()
        [1.0, -1.0]
    """
    q = observation[..., 3:7]
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return 1 - 2 * (q[..., 1] ** 2 + q[..., 2] ** 2)


def antx_flip_termination(
    observation: torch.Tensor, action: torch.Tensor, next_observation: torch.Tensor
) -> torch.Tensor:
    """``(*batch, 1)`` bool: the next state has the ant flipped (:func:`torso_up` < 0).

    Not AntX's own rule (the real episode never ends, paper sec. 5.1): a planning prior for
    imagined particles (``world_model.model_env.termination_fn=antx_flip``), which then earn
    nothing after a flip, so the planner keeps off plans its model expects to flip the ant.
    """
    return (torso_up(next_observation) < 0).unsqueeze(-1)


def _default_num_threads(num_sims: int) -> int:
    """Threads of a MuJoCo batch of ``num_sims`` simulations: one per sim, at most the CPUs."""
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    return min(num_sims, cpus or os.cpu_count() or 1)


class AntXEnv(EnvBase):
    """AntX, the real-world-inspired ant of RAMCO (Yu & Rosendo 2021, sec. 5.1, Table 1).

    Gymnasium's ant (gear 150, read from the installed gymnasium package) with default geom
    friction ``1 1 0.5``; timestep 0.01 s with RK4, 20 substeps per step (dt = 0.2 s);
    100-step episodes that are never terminated, only truncated. The observation is
    ``qpos (15) + qvel (14)`` (quaternion order w, x, y, z), the action the 8 motor controls in
    [-1, 1]. The reward is :func:`antx_reward`, a function of (observation, action, next
    observation), also exposed as :meth:`reward_fn`.

    All ``batch_size`` simulations step together in MuJoCo's native multi-threaded batch
    (:class:`mujoco.batch.Batch`, C threads, bit-identical to one ``MjData`` per simulation at
    any thread count). Physics runs on the CPU in float64; tensors are cast to ``dtype`` and moved
    to ``device``. Reset noise is gymnasium Ant's: ``qpos0 + U(-s, s)``, ``s * N(0, 1)`` for
    ``qvel``, drawn from a ``numpy.random.Generator`` seeded by :meth:`set_seed`; at batch
    size 1 a seed gives gymnasium's ``reset(seed=...)`` state exactly. The first reset
    initialises every simulation (with noise) even when its ``"_reset"`` mask selects a few.

    Equivalence with gymnasium ``Ant-v5`` (configured by :func:`gymnasium_antx`): observations
    are bit-identical. Gymnasium's forward reward uses the torso's ``xpos``, which ``mj_step``
    leaves at the last RK4 stage of the last substep (a few 1e-4 m off ``qpos[0]``), so it is
    not a function of the observation; AntX uses ``qpos[0]``. The rewards differ by that
    (about 1e-3 per step); the survive and control terms agree.

    Keys: ``"observation"`` ``(*batch, 29)``, ``"action"`` ``(*batch, 8)``, ``"reward"``,
    ``"done"``, ``"terminated"`` (always False), ``"truncated"``, all ``(*batch, 1)``.

    Args:
        batch_size: ``()`` for one ant, ``(B,)`` (or any shape) for a batch.
        num_threads: threads of the MuJoCo batch; ``None`` uses ``min(batch, CPUs)``.
        device: where the tensors live (physics stays on the CPU).
        max_steps: episode length; ``truncated`` is set at this step.
        reset_noise_scale: half-width of the qpos noise and std of the qvel noise.
        dtype: floating dtype of observations, actions and rewards.

    Attributes:
        mujoco_version: ``mujoco.__version__`` of the physics (MuJoCo 4.0 changed RK4 for free
            joints, so AntX trajectories depend on it).

    Examples:
        >>> env = AntXEnv(batch_size=(4,), num_threads=1)
        >>> _ = env.set_seed(0)
        >>> td = env.rollout(3)
        >>> td["next", "observation"].shape, td["next", "reward"].shape
        (torch.Size([4, 3, 29]), torch.Size([4, 3, 1]))
        >>> r = env.reward_fn(td["observation"], td["action"], td["next", "observation"])
        >>> bool((r == td["next", "reward"]).all())
        True
    """

    _has_frame_skip = True  # the 20 substeps happen inside MuJoCo, not in TorchRL

    def __init__(
        self,
        batch_size: Sequence[int] | torch.Size | int = (),
        num_threads: int | None = None,
        device: torch.device | str | None = None,
        *,
        max_steps: int = 100,
        reset_noise_scale: float = 0.1,
        dtype: torch.dtype = torch.float32,
    ) -> None:
        batch_size = check_batch_size(batch_size)
        num_threads = check_optional_int("num_threads", num_threads, minimum=1)
        max_steps = check_int("max_steps", max_steps, minimum=1)
        reset_noise_scale = check_float("reset_noise_scale", reset_noise_scale, 0.0)
        if not dtype.is_floating_point:
            raise ArgumentError("dtype", f" must be a floating dtype, got {dtype}")
        device = check_device(device)
        super().__init__(device=device, batch_size=batch_size)
        self.max_steps = max_steps
        self.reset_noise_scale = reset_noise_scale
        self.dtype = dtype
        self.dt = DT
        self.mujoco_version = mujoco.__version__
        self.num_envs = math.prod(batch_size)
        if num_threads is None:
            num_threads = _default_num_threads(self.num_envs)
        self.num_threads = int(num_threads)

        self._model = antx_model()
        self._batch = Batch(self._model, self.num_envs, nthread=self.num_threads)
        self._qpos = self._batch.bind("qpos")
        self._qvel = self._batch.bind("qvel")
        self._ctrl = self._batch.bind("ctrl")
        self._step_count = np.zeros(self.num_envs, dtype=np.int64)
        self._rng = np.random.default_rng()
        self._obs: torch.Tensor | None = None
        self._make_specs()

    def _make_specs(self) -> None:
        bs, dev = self.batch_size, self.device
        self.observation_spec = Composite(
            observation=Unbounded((*bs, OBSERVATION_DIM), device=dev, dtype=self.dtype),
            shape=bs,
            device=dev,
        )
        self.action_spec = Bounded(-1.0, 1.0, (*bs, ACTION_DIM), device=dev, dtype=self.dtype)
        self.reward_spec = Unbounded((*bs, 1), device=dev, dtype=self.dtype)
        flag = Categorical(2, (*bs, 1), device=dev, dtype=torch.bool)
        self.done_spec = Composite(
            done=flag, terminated=flag.clone(), truncated=flag.clone(), shape=bs, device=dev
        )

    def reward_fn(
        self,
        observation: torch.Tensor,
        action: torch.Tensor,
        next_observation: torch.Tensor,
    ) -> torch.Tensor:
        """The env's reward, :func:`antx_reward`: pure, batched, differentiable.

        Args:
            observation: ``(*batch, 29)``.
            action: ``(*batch, 8)``.
            next_observation: ``(*batch, 29)``.

        Returns:
            ``(*batch, 1)``, equal to the env's ``("next", "reward")``.
        """
        return antx_reward(observation, action, next_observation, self.dt)

    @staticmethod
    def heading_frame() -> HeadingFrame:
        """The torso's heading frame for a world model (qpos x at 0, quaternion at 3, qvel x at 15).

        The ant's physics on its flat floor does not depend on where the torso stands or which
        way it faces; a model in this frame learns one step for every heading
        (:class:`~torchrl_ramco.modules.frames.HeadingFrame`, ``world_model.frame=heading``).
        """
        return HeadingFrame(position_index=0, quaternion_index=3, velocity_index=15)

    @staticmethod
    def flip_steps(episodes: TensorDictBase) -> torch.Tensor:
        """Steps of each episode whose next state has the ant flipped (the episode log's count).

        Flipped: the torso's up axis points below horizontal (:func:`torso_up` < 0), AntX's
        catastrophe; an ant on its back does not right itself.

        Args:
            episodes: rollouts of batch ``(*episodes, T)`` with ``("next", "observation")``,
                each row one contiguous episode of real steps.

        Returns:
            ``(*episodes,)`` float counts.
        """
        up = torso_up(episodes.get(("next", "observation")))
        return (up < 0).sum(-1).to(torch.float32)

    def _observe(self) -> torch.Tensor:
        state = np.concatenate([self._qpos, self._qvel], axis=-1)
        obs = torch.from_numpy(state).to(self.dtype)
        return obs.reshape(*self.batch_size, OBSERVATION_DIM).to(self.device)

    def _flags(self) -> dict[str, torch.Tensor]:
        truncated = torch.from_numpy(self._step_count >= self.max_steps)
        truncated = truncated.reshape(*self.batch_size, 1).to(self.device)
        return {
            "done": truncated.clone(),
            "terminated": torch.zeros_like(truncated),
            "truncated": truncated,
        }

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        ids = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(self.num_envs).cpu().numpy()
            ids = np.flatnonzero(mask)
            if self._obs is None:
                ids = None  # the first reset initialises every sim, with reset noise
            elif len(ids) == 0:
                return TensorDict(
                    {"observation": self._obs, **self._flags()},
                    batch_size=self.batch_size,
                    device=self.device,
                )
        n = self.num_envs if ids is None else len(ids)
        rows = slice(None) if ids is None else ids
        s = self.reset_noise_scale
        # same draws, in the same order, as gymnasium's Ant reset_model
        qpos = self._model.qpos0 + self._rng.uniform(-s, s, size=(n, self._model.nq))
        qvel = s * self._rng.standard_normal((n, self._model.nv))
        self._batch.reset(ids, stage=mujoco.mjtStage.mjSTAGE_NONE)
        self._qpos[rows] = qpos
        self._qvel[rows] = qvel
        self._batch.forward(ids)  # as gymnasium's set_state
        self._step_count[rows] = 0
        self._obs = self._observe()
        return TensorDict(
            {"observation": self._obs, **self._flags()},
            batch_size=self.batch_size,
            device=self.device,
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self._obs is None:
            raise RuntimeError("AntXEnv.step called before reset")
        action = check_action(tensordict.get("action"), self.action_spec.shape, "AntXEnv")
        action = action.to(self.dtype)
        self._ctrl[:] = action.detach().reshape(self.num_envs, ACTION_DIM).cpu().numpy()
        self._batch.step(nstep=NUM_SUBSTEPS)
        self._step_count += 1
        obs, next_obs = self._obs, self._observe()
        self._obs = next_obs
        return TensorDict(
            {
                "observation": next_obs,
                "reward": self.reward_fn(obs, action, next_obs),
                **self._flags(),
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    def _set_seed(self, seed: int | None) -> None:
        self._rng = np.random.default_rng(seed)


def gymnasium_antx(xml_dir: str | None = None, **kwargs):
    """Gymnasium ``Ant-v5`` configured as AntX (for comparison and for gymnasium users).

    Observations are bit-identical to :class:`AntXEnv` from the same state; the reward differs
    in its forward term (gymnasium uses the torso's ``xpos``, see :class:`AntXEnv`). Needs
    gymnasium's MuJoCo extra (``imageio``).

    Args:
        xml_dir: where to write the patched ``antx.xml``; a temporary directory if ``None``.
        **kwargs: passed to ``gymnasium.make`` (e.g. ``max_episode_steps``), overriding ours.

    Returns:
        The ``gymnasium.Env`` (with gymnasium's usual wrappers).
    """
    import gymnasium

    options = {**gymnasium_antx_kwargs(write_antx_xml(xml_dir)), "max_episode_steps": 100}
    return gymnasium.make("Ant-v5", **{**options, **kwargs})

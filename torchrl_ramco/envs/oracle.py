"""Oracle model envs: the true dynamics of a real env behind the model-env interface.

A planner that rolls out on an oracle env plans with a perfect model, so its score is the upper
bound of every learned model at the same planner budget ("the planner on the true dynamics"),
and the gap between the two is the model's share of the error. The oracles are batch-unlocked
model envs (``batch_size=()``) like :class:`~torchrl_ramco.envs.model_based.DropoutModelEnv`:
each row of a tensordict is one imagined particle, started from its ``"observation"``. They
never emit ``done`` and never reset mid-horizon (``any_done``/``maybe_reset`` are no-ops).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import torch
from mujoco.batch import Batch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.data import Composite, Unbounded
from torchrl.envs import EnvBase

from torchrl_ramco._checks import check_bool, check_optional_int
from torchrl_ramco.envs._antx_model import NUM_SUBSTEPS, antx_model
from torchrl_ramco.envs.antx import AntXEnv, _default_num_threads, antx_reward
from torchrl_ramco.envs.eidos import EidosEnv, add_snr_noise
from torchrl_ramco.envs.imagined import ImaginedEnvBase


class _OracleEnvBase(ImaginedEnvBase):
    """Specs from a real env; reset from a given observation, never done (shared by oracles).

    Subclasses implement :meth:`_next` ``(observation, action) -> (next_observation, reward)``.
    """

    def __init__(self, env: EnvBase, dynamics: nn.Module) -> None:
        super().__init__(dynamics, device=env.device, batch_size=torch.Size(()))
        index = (0,) * len(env.batch_size)
        obs_spec = env.observation_spec["observation"]
        act_spec = env.full_action_spec[env.action_key]
        if index:
            obs_spec, act_spec = obs_spec[index], act_spec[index]
        self.observation_spec = Composite(observation=obs_spec.clone(), shape=())
        self.action_spec = act_spec.clone()
        self.reward_spec = Unbounded((1,), dtype=obs_spec.dtype, device=self.device)
        self._set_done_spec()

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get("observation")
        next_obs, reward = self._next(obs, tensordict.get(self.action_key))
        dtype = self.observation_spec["observation"].dtype
        out = TensorDict(
            {"observation": next_obs.to(dtype), "reward": reward.to(self.reward_spec.dtype)},
            batch_size=tensordict.batch_size,
            device=self.device,
        )
        return out.update(self._done_td(tensordict.batch_size))

    def _next(
        self, observation: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        raise NotImplementedError

    def _set_seed(self, seed: int | None) -> None:
        """Oracles are deterministic: nothing to seed."""


class EidosOracleEnv(_OracleEnvBase):
    """The Eidos world's own networks as a batch-unlocked model env (paper sec. 5.2).

    Each row's observation is taken as the (permuted) state, stepped through the world's
    dynamics network and observed again; the reward is the world's reward network. Noise-free:
    with the default 60 dB observation noise the real env observes ``s + noise``, and the oracle
    plans from that noisy observation as if it were the state (as ``EidosEnv.reward_fn`` does).
    It needs every state dim observed (``observation_dim == state_dim``): in a POMDP the next
    state depends on dims the observation does not show. A hazard Eidos' penalty is included
    (``hazard_penalty`` where the imagined next state lies in the hazard), as the real env
    and ``EidosEnv.reward_fn`` charge it.

    Process noise. An Eidos with ``state_snr_db`` draws noise on every next state, so the
    outcome of a plan is uncertain and a plan close to the hazard may cross it. With
    ``process_noise=True`` the oracle draws that noise too, in the env's form (Gaussian, RMS
    the next state's RMS over the SNR factor), independently for every row: a planner's M
    particles of one candidate then see M outcomes, as they would on the real env, and a risk
    measure has something to weigh. The hazard penalty is charged on the noisy next state, as
    in the real env. Without state noise the option changes nothing.

    Args:
        env: the real :class:`~torchrl_ramco.envs.eidos.EidosEnv` (its world, specs and
            device; any batch size).
        process_noise: draw the env's state noise on every imagined step (see above).
        generator: the noise's generator (``None``: a new one seeded from the global RNG).

    Raises:
        ValueError: for a partially observed Eidos, or a ``generator`` that is not a
            ``torch.Generator``.

    Examples:
        >>> env = EidosEnv(state_dim=4, action_dim=2, hidden_dim=8, observation_snr_db=None)
        >>> oracle = EidosOracleEnv(env)
        >>> td = env.reset()
        >>> real = env.step(td.set("action", torch.full((2,), 0.5)))["next"]
        >>> start = oracle.reset(td.select("observation").expand(3))
        >>> imagined = oracle.step(start.set("action", torch.full((3, 2), 0.5)))["next"]
        >>> torch.allclose(imagined["observation"][0], real["observation"], atol=1e-6)
        True
        >>> torch.allclose(imagined["reward"][0], real["reward"], atol=1e-6)
        True
    """

    def __init__(
        self,
        env: EidosEnv,
        process_noise: bool = False,
        generator: torch.Generator | None = None,
    ) -> None:
        process_noise = check_bool("process_noise", process_noise)
        if generator is not None and not isinstance(generator, torch.Generator):
            raise ValueError(
                f"generator must be None or a torch.Generator, got {type(generator).__name__}"
            )
        if not isinstance(env, EidosEnv):
            raise ValueError(f"env must be an EidosEnv, got {type(env).__name__}")
        if env.observation_dim != env.state_dim:
            raise ValueError(
                f"EidosOracleEnv needs every state dim observed, got observation_dim="
                f"{env.observation_dim} < state_dim={env.state_dim} (a POMDP)"
            )
        super().__init__(env, env.world)
        self.hazard = env.hazard  # None without a hazard
        #: The env's state-noise factor when this oracle draws it, else None.
        self.noise_factor = env._state_noise if process_noise else None
        if generator is None:
            generator = torch.Generator(device=env.device)
            generator.manual_seed(int(torch.randint(0, 2**62, ()).item()))
        self.generator = generator

    def _next(
        self, observation: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        world = self.world_model
        state = world.unobserve(observation.to(world.dynamics_w1.dtype))
        next_state, reward = world.step(state, action.to(state.dtype).clamp(-1.0, 1.0))
        next_state = add_snr_noise(next_state, self.noise_factor, self.generator)  # one per row
        if self.hazard is not None:
            reward = self.hazard.penalise(reward, next_state)
        return world.observe(next_state), reward

    def _set_seed(self, seed: int | None) -> None:
        """Seeds the process noise's generator (nothing else is random)."""
        if seed is not None:
            self.generator.manual_seed(seed)


class AntXOracleEnv(_OracleEnvBase):
    """AntX's own MuJoCo physics as a batch-unlocked model env (paper sec. 5.1).

    Each row's observation ``qpos (15) + qvel (14)`` is written, in float64, into one simulation
    of a :class:`mujoco.batch.Batch` of the AntX model; the row's action becomes the control
    (MuJoCo clamps it to [-1, 1]) and the same 20 RK4 substeps of 0.01 s as
    :class:`~torchrl_ramco.envs.antx.AntXEnv` advance all rows at once. The reward is
    :func:`~torchrl_ramco.envs.antx.antx_reward` on the action as given, in the env's dtype, as
    the real env computes it. Rows of any batch shape are flattened; one batch of the largest
    row count seen so far is kept and a smaller call steps its first rows.

    Exactness. Every row restarts from the model defaults (``mj_resetData``) with only qpos
    and qvel set, so the step is a deterministic function of ``(observation, action)``. The
    rest of the real simulation's integration state is not in the observation: ``time`` and
    ``act`` do not enter the ant's dynamics (no time-dependent terms, no actuator
    activations), and the ``mj_forward`` that AntX's reset runs after writing the state leaves
    the stored state unchanged (a non-persistent batch recomputes every derived quantity at the
    next step), so neither is replicated. The constraint solver's warm start
    ``qacc_warmstart`` does change the result: the solver stops at its tolerance, so the
    solution depends slightly on where it started: one step from an observation right after
    reset (the real warm start is zero, as here) is bit-identical to the real env's, later
    ones agree to rounding, and a float32 ``AntXEnv`` to float32 precision (the measured
    agreement: docs/envs.md, "Oracle model envs").

    One batch of the largest row count is kept; a smaller call steps a prefix of it.

    Args:
        env: the real :class:`~torchrl_ramco.envs.antx.AntXEnv` (its specs, dtype, device
            and ``dt``; any batch size).
        num_threads: threads of the MuJoCo batch; ``None`` uses ``min(rows, CPUs)`` for the
            largest row count seen.

    Raises:
        ValueError: if ``env`` is not an ``AntXEnv``, or ``num_threads`` is not an int >= 1.

    Examples:
        >>> env = AntXEnv(num_threads=1, dtype=torch.float64)
        >>> _ = env.set_seed(0)
        >>> oracle = AntXOracleEnv(env, num_threads=1)
        >>> td = env.reset()
        >>> real = env.step(td.set("action", torch.full((8,), 0.5, dtype=torch.float64)))
        >>> start = oracle.reset(td.select("observation").expand(3))
        >>> action = torch.full((3, 8), 0.5, dtype=torch.float64)
        >>> imagined = oracle.step(start.set("action", action))["next"]
        >>> bool((imagined["observation"] == real["next", "observation"]).all())
        True
        >>> bool((imagined["reward"] == real["next", "reward"]).all())
        True
    """

    def __init__(self, env: AntXEnv, num_threads: int | None = None) -> None:
        if not isinstance(env, AntXEnv):
            raise ValueError(f"env must be an AntXEnv, got {type(env).__name__}")
        num_threads = check_optional_int("num_threads", num_threads, minimum=1)
        # ModelBasedEnvBase holds an nn.Module world model; the physics lives in the batch.
        super().__init__(env, nn.Identity())
        self.num_threads = num_threads
        self.dt = env.dt
        self._dtype = env.dtype
        self._model = antx_model()
        self._batch: Batch | None = None

    def _sims(self, n: int) -> Batch:
        """The cached batch, rebuilt with ``n`` simulations when ``n`` exceeds its size."""
        if self._batch is None or self._batch.nsim < n:
            threads = self.num_threads or _default_num_threads(n)
            self._batch = Batch(self._model, n, nthread=threads)
        return self._batch

    def _next(
        self, observation: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        batch_shape = observation.shape[:-1]
        obs = observation.to(self._dtype)
        act = action.to(self._dtype)
        n = math.prod(batch_shape)
        if n == 0:
            return obs.clone(), antx_reward(obs, act, obs, self.dt)
        sims = self._sims(n)
        ids = None if n == sims.nsim else np.arange(n)
        rows = slice(None, n)
        state = obs.detach().reshape(n, -1).cpu().numpy().astype(np.float64)
        # A full reset, not only qpos/qvel: the previous call's warm start (another particle's)
        # must not leak into this one, so each row is a function of (observation, action).
        sims.reset(ids, stage=mujoco.mjtStage.mjSTAGE_NONE)
        sims.bind("qpos")[rows] = state[:, : self._model.nq]
        sims.bind("qvel")[rows] = state[:, self._model.nq :]
        sims.bind("ctrl")[rows] = act.detach().reshape(n, -1).cpu().numpy()
        sims.step(ids, nstep=NUM_SUBSTEPS)
        next_state = np.concatenate([sims.bind("qpos")[rows], sims.bind("qvel")[rows]], axis=-1)
        next_obs = torch.from_numpy(next_state).to(self._dtype).reshape(obs.shape)
        next_obs = next_obs.to(self.device)
        return next_obs, antx_reward(obs, act, next_obs, self.dt)

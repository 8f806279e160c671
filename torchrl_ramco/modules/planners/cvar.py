"""Risk-aware model-predictive control: ``CVaRPlanner`` (RAMCO, Yu & Rosendo 2021, sec. 4.3-4.5).

For every real state the planner searches action sequences ``A_t = (a_t, ..., a_{t+H-1})`` with a
batched black-box optimiser (CMA-ES, Eq. 11), scores each candidate by a risk measure of the
returns of ``M`` imagined particle trajectories (Gaussian CVaR of the loss ``-V``, Eq. 2 and 10)
and returns the first action of the solution (MPC, sec. 4.5). The optimiser's initial mean
comes from a warm-start policy rolled through the model (Eq. 12) and/or the previous step's
solution shifted by one step.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from typing import Any

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from torch import Tensor
from torchrl.data import Bounded
from torchrl.envs import EnvBase
from torchrl.modules.planners.common import MPCPlannerBase

from torchrl_ramco._checks import (
    ArgumentError,
    check_bool,
    check_device,
    check_entries,
    check_float,
    check_int,
)
from torchrl_ramco.modules.planners import _rollout
from torchrl_ramco.modules.planners.imagination import (
    ExpectedStepEnv,
    ParticleEnv,
    discount_weights,
)
from torchrl_ramco.modules.planners.registry import PLANNERS
from torchrl_ramco.objectives.risk import RiskMeasure, make_risk_measure
from torchrl_ramco.optimizers import Optimizer, make_optimizer


def _cuda_sync(device: torch.device | None) -> None:
    if device is not None and device.type == "cuda":
        torch.cuda.synchronize(device)


@PLANNERS.register("cvar")
class CVaRPlanner(MPCPlannerBase):
    """Risk-aware MPC planner of RAMCO: an optimiser over action sequences scored by a risk measure.

    Reference: Yu & Rosendo, "Risk-Aware Model-Based Control", 2021, Eq. 2, 9-12.

    For a tensordict of batch size ``(*B)`` the planner solves ``prod(B)`` independent problems
    in one call (one optimiser state each). Per optimiser generation it asks for
    ``num_candidates`` sequences ``(*B, N, H * A)``, rolls out ``num_particles`` trajectories of
    each for ``planning_horizon`` steps, accumulates ``V_m = sum_t discount^t r_t`` (rewards after
    the first ``done`` are ignored, as in TorchRL's planners), and tells the optimiser the loss
    ``risk_measure(V_1..V_M)``. With the default :class:`~torchrl_ramco.objectives.GaussianCVaR`
    the loss is the CVaR of ``-V`` under the moment-matched Gaussian of the ``M`` returns (Eq. 2,
    10): ``alpha^-1 phi(Phi^-1(alpha)) sigma_V - mu_V``; ``alpha = 1`` is risk-neutral,
    ``alpha -> 0`` the worst case. The first action of the solution (the optimiser's
    ``solution``: its final mean, re-scored on the same particles, or the best evaluated
    candidate) is returned; :meth:`MPCPlannerBase.forward` projects it onto the action spec and
    writes ``action_key``.

    The search runs in box coordinates ``u`` (``a = centre + half * clip(u, -1, 1)``); an
    unbounded spec uses ``a = u``. The optimiser gets the box ``[-1, 1]`` and its
    ``box_handling`` says how it meets it: ``"squash"`` (CMA-ES and CEM default) searches all of
    ``R^(H*A)`` and every candidate is scored and executed at its clip onto the box;
    ``"project"`` (random shooting's default) clips the samples inside the optimiser (how the
    two compare: docs/planner.md, ``benchmarks/planner_quality.py``).

    Imagined returns come from the env (:mod:`~torchrl_ramco.modules.planners.imagination`):
    an env with ``particle_rollout`` (a :class:`ParticleEnv`, e.g. ``DropoutModelEnv``) returns
    them from plain tensors, ``M`` particles per problem fixed for the whole call and shared by
    all candidates (common random numbers); any other batch-unlocked env is rolled out with
    ``env.rollout`` on the tensordict expanded to ``(*B, N, M)``. With ``fast_path=False`` a
    ``ParticleEnv`` is rolled out with ``env.rollout`` from its particles' state, which gives the
    same returns (tested).

    Args:
        env: batch-unlocked env with a 1-D continuous action spec (a model env).
        planning_horizon: ``H``, imagined steps per candidate.
        optim_steps: ``G``, optimiser generations per call.
        num_candidates: ``N``, candidates per generation (the optimiser's population).
        num_particles: ``M``, imagined trajectories per candidate.
        optimizer: an :class:`~torchrl_ramco.optimizers.Optimizer` (reset every call), or a
            name in :data:`~torchrl_ramco.optimizers.OPTIMIZERS` (``"cmaes"``, ``"sep_cmaes"``,
            ``"cem"``, ``"random_shooting"``) for its defaults.
        risk_measure: a :class:`~torchrl_ramco.objectives.RiskMeasure` (or any callable
            ``returns (..., M) -> loss (...)`` to minimise), or a name in
            :data:`~torchrl_ramco.objectives.RISK_MEASURES` for its defaults
            (``"gaussian_cvar"``: ``alpha = 0.05``, the paper's).
        discount: per-step discount of the imagined rewards (the original used 0.95).
        warm_start_policy: a TensorDictModule reading the env's observation and writing
            ``action_key``, or a callable ``Tensor -> Tensor``; initial mean by Eq. 12 (its
            actions are projected onto the action box before each model step), rolled through
            ``env.expected_step`` when the env has it (:class:`ExpectedStepEnv`), else through
            ``env.rollout``.
        shift_warm_start: start from the previous call's solution shifted by one step (tail
            filled with the policy's action, else the box centre). Call :meth:`reset` between
            episodes; rows with ``"is_init"`` set in the input tensordict start fresh.
        generator: generator for the optimiser, the particles and the warm start.

    Keyword Args:
        action_key: where the base class writes the action; ``None`` (default): the env's
            ``action_key``.
        warm_start_advance_state: advance the state while rolling out the warm-start policy
            (Eq. 12); ``False`` repeats ``pi(s_t)`` ``H`` times, as the original code did.
        fast_path: ``None`` (use ``particle_rollout`` when the env has it), ``True`` (require
            it) or ``False`` (always ``env.rollout``).

    Attributes:
        last_info: diagnostics of the last call: ``return_mean``, ``return_std`` and ``risk``
            (loss) of the returned plan, shape ``(*B,)``, ``num_nonfinite`` (candidates with a
            non-finite score), ``fallback`` (bool ``(*B,)``), ``planning_ms`` (wall time,
            CUDA synchronised).
        num_fallbacks: problems so far in which no candidate (and not the mean) scored finite;
            the planner then warns (once per planner) and returns the warm-start policy's
            action ``pi(s_t)`` when it has a policy, else the first action of the shifted
            previous plan when one is stored, else the box centre (zero for an unbounded spec).
            With ``solution="mean"`` a non-finite mean alone falls back to the best finite
            candidate.

    Examples:
        >>> from torchrl.testing.mocking_classes import MockBatchedUnLockedEnv
        >>> from torchrl_ramco.objectives import GaussianCVaR
        >>> env = MockBatchedUnLockedEnv()
        >>> planner = CVaRPlanner(env, planning_horizon=2, optim_steps=2, num_candidates=8,
        ...                       num_particles=2, risk_measure=GaussianCVaR(alpha=0.1),
        ...                       generator=torch.Generator().manual_seed(0))
        >>> planner(env.reset())["action"].shape
        torch.Size([1])
    """

    def __init__(
        self,
        env: EnvBase,
        planning_horizon: int = 5,
        optim_steps: int = 5,
        num_candidates: int = 500,
        num_particles: int = 10,
        optimizer: Optimizer | str = "cmaes",
        risk_measure: RiskMeasure | Callable[[Tensor], Tensor] | str = "gaussian_cvar",
        discount: float = 1.0,
        warm_start_policy: Callable | None = None,
        shift_warm_start: bool = True,
        generator: torch.Generator | None = None,
        *,
        action_key: NestedKey | None = None,
        warm_start_advance_state: bool = True,
        fast_path: bool | None = None,
    ) -> None:
        self.planning_horizon = check_int("planning_horizon", planning_horizon, minimum=1)
        self.optim_steps = check_int("optim_steps", optim_steps, minimum=1)
        self.num_candidates = check_int("num_candidates", num_candidates, minimum=1)
        self.num_particles = check_int("num_particles", num_particles, minimum=1)
        self.discount = check_float("discount", discount, 0.0, 1.0, low_open=True)
        if isinstance(optimizer, str):
            optimizer = make_optimizer(optimizer)
        if not isinstance(optimizer, Optimizer):
            raise ArgumentError(
                "optimizer",
                " must be a torchrl_ramco.optimizers.Optimizer or a registered name, "
                f"got {type(optimizer).__name__}",
            )
        optimizer.check_population_size(num_candidates, "num_candidates")
        risk = make_risk_measure(risk_measure)
        if env.batch_locked:
            raise ValueError(
                f"env must be batch-unlocked (got a batch-locked {type(env).__name__}): the "
                "planner steps it on tensordicts of shape (*batch, num_candidates, num_particles)"
            )
        action_key = env.action_key if action_key is None else action_key
        spec = env.full_action_spec[env.action_key]
        if spec.domain != "continuous":
            raise ValueError(f"env's action spec must be continuous, got {type(spec).__name__}")
        if len(spec.shape) - len(env.batch_size) != 1:
            raise ValueError(
                f"env's action spec must be 1-D (action_dim,), got shape {tuple(spec.shape)}"
            )
        particles = isinstance(env, ParticleEnv)
        if fast_path is not None:
            check_bool("fast_path", fast_path)
        if fast_path and not particles:
            raise ValueError(
                f"fast_path=True needs an env with particle_rollout (a ParticleEnv); "
                f"{type(env).__name__} has none"
            )
        super().__init__(env=env, action_key=action_key)
        self.action_spec = spec  # the base class takes env.action_spec, a Composite for other keys
        self.optimizer = optimizer
        self.risk_measure = risk
        self.warm_start_policy = warm_start_policy
        self.shift_warm_start = check_bool("shift_warm_start", shift_warm_start)
        self.warm_start_advance_state = check_bool(
            "warm_start_advance_state", warm_start_advance_state
        )
        self.generator = generator
        self.observation_keys = list(env.observation_keys)
        self.reward_key = ("next", env.reward_key)
        self.action_dim = spec.shape[-1]
        self.is_particle_env = particles
        self.fast_path = particles if fast_path is None else fast_path
        low, high = _finite_box(spec)
        self.bounded = low is not None
        if self.bounded:
            # Halves first: (high - low) overflows to inf for bounds near +-3.4e38.
            self._centre, self._half = high / 2 + low / 2, high / 2 - low / 2
        else:
            self._centre = self._half = None
        self.num_fallbacks = 0
        self.last_info: dict[str, Any] = {}
        self._prev: tuple[tuple, Tensor] | None = None

    def reset(self) -> None:
        """Forget the stored solution used by ``shift_warm_start`` (call between episodes)."""
        self._prev = None

    def to(self, *args: Any, **kwargs: Any) -> CVaRPlanner:
        """``nn.Module.to``; a device this machine lacks raises the envs' ``ValueError``."""
        device = torch._C._nn._parse_to(*args, **kwargs)[0]
        if device is not None:
            check_device(device)
        return super().to(*args, **kwargs)

    # -- action <-> normalised coordinates -------------------------------------------------
    def _to_action(self, u: Tensor) -> Tensor:
        if not self.bounded:
            return u
        return self._centre.to(u) + self._half.to(u) * u.clamp(-1.0, 1.0)

    def _project(self, a: Tensor) -> Tensor:
        """Clip env-unit actions onto the action box (identity for an unbounded spec)."""
        return a if not self.bounded else self._to_action(self._to_unit(a))

    def _to_unit(self, a: Tensor) -> Tensor:
        if not self.bounded:
            return a
        return ((a - self._centre.to(a)) / self._half.to(a)).clamp(-1.0, 1.0)

    # -- initial mean (Eq. 12 and shifted previous solution) -------------------------------
    def _warm_start(self, td: TensorDictBase) -> Tensor | None:
        """Warm-start sequence ``(b, H, A)`` in env units, or ``None`` without a policy."""
        if self.warm_start_policy is None:
            return None
        policy, h, key = self.warm_start_policy, self.planning_horizon, self.action_key
        if not isinstance(self.env, ExpectedStepEnv) or len(self.observation_keys) != 1:
            return _rollout.env_warm_start(
                self.env, policy, td, h, self.warm_start_advance_state, key, self._project
            )
        obs_key = self.observation_keys[0]
        obs, out = td.get(obs_key), []
        for t in range(h):
            state = TensorDict({obs_key: obs}, batch_size=obs.shape[:-1])
            a = self._project(_rollout.policy_action(policy, state, obs_key, key))
            out.append(a)
            if not self.warm_start_advance_state:
                return torch.stack([a] * h, dim=-2)
            if t < h - 1:
                obs = self.env.expected_step(obs, a, generator=self.generator)
        return torch.stack(out, dim=-2)

    def _initial_mean(self, td: TensorDictBase, like: Tensor, key: tuple) -> tuple[Tensor, Tensor]:
        """Initial mean ``(b, H, A)`` and the all-non-finite fallback plan (normalised)."""
        b, h, a_dim = td.shape[0], self.planning_horizon, self.action_dim
        warm = self._warm_start(td)
        warm = None if warm is None else self._to_unit(warm.to(like.dtype))
        fresh = warm if warm is not None else like.new_zeros(b, h, a_dim)
        if not self.shift_warm_start or self._prev is None or self._prev[0] != key:
            return fresh, fresh
        prev = self._prev[1]
        shifted = torch.cat([prev[:, 1:], fresh[:, -1:]], dim=1)
        if "is_init" in td.keys():
            is_init = td.get("is_init").reshape(b, -1).any(-1)
            shifted = torch.where(is_init[:, None, None], fresh, shifted)
        # Fallback: the policy's own action pi(s_t) if any, else the shifted plan (or zero).
        return shifted, (fresh if warm is not None else shifted)

    # -- planning -----------------------------------------------------------------------------
    def planning(self, td: TensorDictBase) -> Tensor:
        """Plan one action per problem in ``td``.

        Args:
            td: tensordict of batch size ``(*B)`` with the env's observation entries (checked
                against its spec: shape, dtype, finite values). Never modified.

        Returns:
            the first action of the solution, ``(*B, action_dim)``.

        Raises:
            ValueError: an observation entry is missing, has the wrong shape or dtype, or holds
                NaN or infinity.
        """
        check_entries(
            td, self.env.observation_spec, self.observation_keys, type(self).__name__, finite=True
        )
        _cuda_sync(self.action_spec.device)
        start = time.perf_counter()
        with torch.no_grad():
            action = self._plan(td)
        _cuda_sync(self.action_spec.device)
        self.last_info["planning_ms"] = 1e3 * (time.perf_counter() - start)
        return action

    def _returns_fn(self, flat: TensorDictBase) -> Callable[[Tensor], Tensor]:
        """``actions (b, N, H, A) -> returns (b, N, M)`` for this call's particles."""
        b, m, env = flat.shape[0], self.num_particles, self.env
        particles = None
        if self.is_particle_env:
            particles = env.particle_rollout(flat, m, generator=self.generator)
        if self.fast_path:
            return lambda actions: particles.returns(actions, self.discount)
        base = flat.exclude("next", self.action_key, env.action_key).unsqueeze(-1).expand(b, m)
        if particles is not None:
            base = base.to_tensordict().update(particles.state)
        base = base.unsqueeze(1).expand(b, self.num_candidates, m).to_tensordict()

        def returns(actions: Tensor) -> Tensor:
            weights = discount_weights(actions.shape[-2], self.discount, actions)
            start = base[:, : actions.shape[1]]
            return _rollout.generic_returns(env, start, actions, weights, self.reward_key)

        return returns

    def _plan(self, td: TensorDictBase) -> Tensor:
        batch_shape = td.batch_size
        b, h, a_dim = batch_shape.numel(), self.planning_horizon, self.action_dim
        flat = td.reshape(b)
        obs = flat.get(self.observation_keys[0]) if self.observation_keys else None
        floating = obs is not None and obs.is_floating_point()
        dtype = obs.dtype if floating else self.action_spec.dtype
        like = torch.zeros((), dtype=dtype, device=td.device)
        key = (tuple(batch_shape), td.device, dtype)
        mean0, fallback_plan = (x.to(dtype) for x in self._initial_mean(flat, like, key))
        evaluate = self._returns_fn(flat)

        opt = self.optimizer
        box = (-1.0, 1.0) if self.bounded else (None, None)
        opt.reset(
            mean0.reshape(b, h * a_dim), population_size=self.num_candidates,
            lower=box[0], upper=box[1], generator=self.generator,
        )  # fmt: skip
        best_loss = mean0.new_full((b,), float("inf"))
        best_u = mean0.reshape(b, h * a_dim).clone()
        best_mu, best_sd = mean0.new_full((b,), float("nan")), mean0.new_full((b,), float("nan"))
        num_nonfinite = torch.zeros((), dtype=torch.long, device=mean0.device)  # one sync, below

        def score(u: Tensor) -> tuple[Tensor, Tensor]:
            returns = evaluate(self._to_action(u.reshape(b, u.shape[1], h, a_dim))).to(dtype)
            loss = self.risk_measure(returns)
            finite = torch.isfinite(returns).all(-1) & torch.isfinite(loss)
            return torch.where(finite, loss, torch.full_like(loss, float("inf"))), returns

        for _ in range(self.optim_steps):
            u = opt.ask()
            loss, returns = score(u)
            num_nonfinite += torch.isinf(loss).sum()
            opt.tell(u, loss)
            # Track the best candidate with its return statistics (the optimiser lacks them).
            g_loss, idx = loss.min(-1)
            better = g_loss < best_loss
            pick = idx[:, None, None]
            cand = torch.take_along_dim(u, pick, dim=1).squeeze(1)
            r_best = torch.take_along_dim(returns, pick, dim=1).squeeze(1)
            best_loss = torch.where(better, g_loss, best_loss)
            best_u = torch.where(better[:, None], cand, best_u)
            best_mu = torch.where(better, r_best.mean(-1), best_mu)
            best_sd = torch.where(better, r_best.std(-1, correction=0), best_sd)

        if opt.solution == "mean":
            # Re-score the final mean on the same particles (one extra candidate per problem);
            # a non-finite mean falls back to the best finite candidate.
            u_mean = opt.mean.reshape(b, 1, h * a_dim)
            m_loss, m_ret = (x.squeeze(1) for x in score(u_mean))
            ok = torch.isfinite(m_loss)
            best_u = torch.where(ok[:, None], u_mean.squeeze(1), best_u)
            best_loss = torch.where(ok, m_loss, best_loss)
            best_mu = torch.where(ok, m_ret.mean(-1), best_mu)
            best_sd = torch.where(ok, m_ret.std(-1, correction=0), best_sd)
        if self.bounded:
            best_u = best_u.clamp(-1.0, 1.0)  # the plan as executed (an unbounded search)
        fallback = ~torch.isfinite(best_loss)
        # Non-finite candidates never win; with none finite use the fallback plan.
        best_u = torch.where(fallback[:, None], fallback_plan.reshape(b, -1), best_u)
        self._count_fallbacks(int(fallback.sum()))
        plan = best_u.reshape(b, h, a_dim)
        self._prev = (key, plan) if self.shift_warm_start else None
        self.last_info = {
            "return_mean": best_mu.reshape(batch_shape),
            "return_std": best_sd.reshape(batch_shape),
            "risk": best_loss.reshape(batch_shape),
            "num_nonfinite": int(num_nonfinite),
            "fallback": fallback.reshape(batch_shape),
        }
        action = self._to_action(plan[:, 0])
        return action.reshape(*batch_shape, a_dim).to(self.action_spec.dtype)

    def _count_fallbacks(self, count: int) -> None:
        if count and not self.num_fallbacks:
            warnings.warn(
                f"CVaRPlanner: no candidate scored a finite risk in {count} problem(s) (the "
                "imagined returns diverged); the fallback plan was used. Further fallbacks are "
                "only counted (planner.num_fallbacks, last_info['fallback']).",
                RuntimeWarning,
                stacklevel=4,
            )
        self.num_fallbacks += count


def _finite_box(spec: Any) -> tuple[Tensor | None, Tensor | None]:
    """``(low, high)`` of a bounded spec with finite bounds, else ``(None, None)``."""
    if not isinstance(spec, Bounded):
        return None, None
    low, high = spec.space.low.flatten(), spec.space.high.flatten()
    low, high = low[-spec.shape[-1] :], high[-spec.shape[-1] :]
    if not (torch.isfinite(low).all() and torch.isfinite(high).all()):
        return None, None
    return low.clone(), high.clone()

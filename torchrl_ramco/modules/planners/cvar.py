"""Risk-aware model-predictive control: ``CVaRPlanner`` (RAMCO, Yu & Rosendo 2021, sec. 4.3-4.5).

For every real state the planner searches action sequences ``A_t = (a_t, ..., a_{t+H-1})`` with a
batched black-box optimiser (CMA-ES, Eq. 11), scores each candidate by a risk measure of the
returns of ``M`` imagined particle trajectories (Gaussian CVaR of the loss ``-V``, Eq. 2 and 10)
and returns the first action of the solution (the optimiser's final mean, or the best evaluated
candidate with ``solution="best"``; MPC, sec. 4.5). The optimiser's initial mean
comes from a warm-start policy rolled through the model (Eq. 12) and/or the previous step's
solution shifted by one step.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, Literal

import torch
from tensordict import NestedKey, TensorDictBase
from torch import Tensor
from torchrl.data import Bounded
from torchrl.envs import EnvBase
from torchrl.modules.planners.common import MPCPlannerBase

from torchrl_ramco.envs.model_based import DropoutModelEnv
from torchrl_ramco.modules.planners import _rollout
from torchrl_ramco.modules.planners.cmaes import make_optimizer
from torchrl_ramco.objectives.risk import get_risk_measure

_SPREAD_KWARG = {"cmaes": "sigma", "sep_cmaes": "sigma", "cem": "std", "random_shooting": "std"}


def _cuda_sync(device: torch.device | None) -> None:
    if device is not None and device.type == "cuda":
        torch.cuda.synchronize(device)


def _check_int(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be an int >= 1, got {value!r}")


class CVaRPlanner(MPCPlannerBase):
    """Risk-aware MPC planner of RAMCO: CMA-ES over action sequences scored by CVaR.

    Reference: Yu & Rosendo, "Risk-Aware Model-Based Control", 2021, Eq. 2, 9-12.

    For a tensordict of batch size ``(*B)`` the planner solves ``prod(B)`` independent problems
    in one call (one optimiser state each). Per optimiser generation it asks for
    ``num_candidates`` sequences ``(*B, N, H * A)``, rolls out ``num_particles`` trajectories of
    each for ``planning_horizon`` steps, accumulates ``V_m = sum_t discount^t r_t`` (rewards after
    the first ``done`` are ignored, as in TorchRL's planners), and tells the optimiser the loss
    ``risk_measure(V_1..V_M)``. With the default ``"gaussian_cvar"`` the loss is the CVaR of
    ``-V`` under the moment-matched Gaussian of the ``M`` returns (Eq. 2, 10):
    ``alpha^-1 phi(Phi^-1(alpha)) sigma_V - mu_V``; ``alpha = 1`` is risk-neutral, ``alpha -> 0``
    the worst case. The first action of the solution is returned (``solution``, below);
    :meth:`MPCPlannerBase.forward` projects it onto the action spec and writes ``action_key``.

    The search runs in box coordinates ``u`` (``a = centre + half * clip(u, -1, 1)``, spread
    0.5); an unbounded spec uses ``a = u`` with unit spread (as TorchRL's ``CEMPlanner``). How the
    optimiser meets the box is ``box_handling``: by default (``"squash"``) it searches all of
    ``R^(H*A)`` and every candidate is scored and executed at its clip onto the box, so the mean
    and step size may leave the box and a coordinate saturates exactly at a bound (random
    shooting samples uniformly in the box instead). The paper does not say how CMA-ES meets the
    action box; saturated plans are common (on Eidos 97 % of the coordinates of a long-optimised
    plan lie on a bound), and projecting the samples (``"project"``, the distribution kept
    inside) leaves the mean short of the bounds: on Eidos-10 with the true dynamics (H=5, N=200,
    G=5) ``"project"`` scores 44.7 per episode, below greedy H=1 with the same projection
    (56.2), and ``"squash"`` 62.8 (``benchmarks/planner_quality.py``). For long optimisation
    (G >> 5) of an interior optimum, ``"squash"``'s mean can drift out of the box along flat
    directions (AntX, G=30); prefer ``"project"`` or ``solution="best"`` there (docs/planner.md).

    Two rollout paths (see :mod:`~torchrl_ramco.modules.planners._rollout`): on a
    :class:`~torchrl_ramco.envs.model_based.DropoutModelEnv` a pure-tensor fast path (one
    world-model forward per imagined step over ``(*B, N, M)``); on any other batch-unlocked env
    ``env.rollout`` on the expanded tensordict. For a ``DropoutModelEnv`` the per-particle dropout
    masks are sampled once per call, shape ``(*B, M, f)``, and shared by all candidates (common
    random numbers); the generic path plants the same masks under ``env.mask_keys``, so both
    paths give the same action for the same generator state.

    Args:
        env: batch-unlocked env with a 1-D continuous action spec (a model env).
        planning_horizon: ``H``, imagined steps per candidate.
        optim_steps: ``G``, optimiser generations per call.
        num_candidates: ``N``, candidates per generation (the optimiser's population).
        num_particles: ``M``, imagined trajectories per candidate.
        alpha: CVaR level in ``(0, 1]`` (paper: 0.05).
        optimizer: ``"cmaes"``, ``"sep_cmaes"``, ``"cem"``, ``"random_shooting"`` (see
            :func:`~torchrl_ramco.modules.planners.cmaes.make_optimizer`), or a factory with
            ``make_optimizer``'s signature minus the name.
        risk_measure: a name known to :func:`~torchrl_ramco.objectives.risk.get_risk_measure`
            or a callable ``returns (..., M) -> loss (...)`` to minimise.
        discount: per-step discount of the imagined rewards (the original used 0.95).
        warm_start_policy: a TensorDictModule reading ``"observation"`` and writing
            ``action_key``, or a callable ``Tensor -> Tensor``; initial mean by Eq. 12 (its
            actions are projected onto the action box before each model step).
        shift_warm_start: start from the previous call's solution shifted by one step (tail
            filled with the policy's action, else the box centre). Call :meth:`reset` between
            episodes; rows with ``"is_init"`` set in the input tensordict start fresh.
        generator: generator for the optimiser and the dropout masks.

    Keyword Args:
        num_samples: dropout samples ``K`` per imagined step on a ``DropoutModelEnv``; ``K > 1``
            uses the moment-matched step of Eq. 9 (the original planned with ``K = 1``).
        action_key: where the base class writes the action.
        reward_key: reward entry of the generic path's rollouts.
        box_handling: ``"squash"``: the optimiser is unbounded and each candidate is scored at
            its clip onto the action box; ``"project"``: the optimiser clips its samples onto
            the box and updates with the clipped ones (this project's behaviour before issue 8;
            see above). ``None`` (default): ``"project"`` for ``"random_shooting"`` (uniform
            samples in the box), else ``"squash"``. Ignored for an unbounded spec.
        solution: ``"mean"``: the optimiser's final mean, re-scored on the same particles for
            ``last_info`` (the original code and TorchRL's ``CEMPlanner``); robust to noisy
            scores, where the best evaluated candidate is biased by lucky draws (winner's
            curse). ``"best"``: the best candidate evaluated in any generation, for
            deterministic scores. ``None`` (default): ``"best"`` for ``"random_shooting"``
            (whose mean never moves), else ``"mean"``.
        risk_kwargs: extra parameters of a named risk measure, e.g. ``{"k": 2.0}`` for
            ``"mean_std"``; ``alpha`` is always bound from ``alpha`` for the CVaR measures.
        warm_start_advance_state: advance the state through the moment-matched step while
            rolling out the warm-start policy (Eq. 12); ``False`` repeats ``pi(s_t)`` ``H``
            times, as the original code did.
        warm_start_num_samples: ``K`` of the warm start's moment-matched step (original: 5).
        initial_spread: initial ``sigma`` (CMA-ES) / ``std`` (CEM) in normalised coordinates;
            default 0.5 for a box, 1.0 for an unbounded spec.
        optimizer_kwargs: extra keyword arguments for the optimiser.
        fast_path: ``None`` (use it on a ``DropoutModelEnv``), ``True`` or ``False``.

    Attributes:
        last_info: diagnostics of the last call: ``return_mean``, ``return_std`` and ``risk``
            (loss) of the returned plan, shape ``(*B,)``, ``num_nonfinite`` (candidates with a
            non-finite score), ``fallback`` (bool ``(*B,)``), ``planning_ms`` (wall time,
            CUDA synchronised).
        num_fallbacks: problems so far in which no candidate (and not the mean) scored finite;
            the planner then returns the warm-start policy's action ``pi(s_t)`` when it has a
            policy, else the first action of the shifted previous plan when one is stored,
            else the box centre (zero for an unbounded spec). With ``solution="mean"`` a
            non-finite mean alone falls back to the best finite candidate.

    Examples:
        >>> from torchrl.testing.mocking_classes import MockBatchedUnLockedEnv
        >>> env = MockBatchedUnLockedEnv()
        >>> planner = CVaRPlanner(env, planning_horizon=2, optim_steps=2, num_candidates=8,
        ...                       num_particles=2, generator=torch.Generator().manual_seed(0))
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
        alpha: float = 0.05,
        optimizer: Literal["cmaes", "sep_cmaes", "cem", "random_shooting"] | Callable = "cmaes",
        risk_measure: str | Callable[[Tensor], Tensor] = "gaussian_cvar",
        discount: float = 1.0,
        warm_start_policy: Callable | None = None,
        shift_warm_start: bool = True,
        generator: torch.Generator | None = None,
        *,
        num_samples: int | None = None,
        action_key: NestedKey = "action",
        reward_key: NestedKey = ("next", "reward"),
        solution: Literal["mean", "best"] | None = None,
        box_handling: Literal["squash", "project"] | None = None,
        risk_kwargs: dict[str, Any] | None = None,
        warm_start_advance_state: bool = True,
        warm_start_num_samples: int = 5,
        initial_spread: float | None = None,
        optimizer_kwargs: dict[str, Any] | None = None,
        fast_path: bool | None = None,
    ) -> None:
        for name, value in (
            ("planning_horizon", planning_horizon),
            ("optim_steps", optim_steps),
            ("num_candidates", num_candidates),
            ("num_particles", num_particles),
            ("warm_start_num_samples", warm_start_num_samples),
        ):
            _check_int(name, value)
        if num_samples is not None:
            _check_int("num_samples", num_samples)
        if not 0.0 < float(alpha) <= 1.0:
            raise ValueError(f"alpha must lie in (0, 1], got {alpha!r}")
        if not 0.0 < float(discount) <= 1.0:
            raise ValueError(f"discount must lie in (0, 1], got {discount!r}")
        if initial_spread is not None and not initial_spread > 0:
            raise ValueError(f"initial_spread must be > 0, got {initial_spread!r}")
        if env.batch_locked:
            raise ValueError(
                f"env must be batch-unlocked (got a batch-locked {type(env).__name__}): the "
                "planner steps it on tensordicts of shape (*batch, num_candidates, num_particles)"
            )
        spec = env.action_spec
        if spec.domain != "continuous":
            raise ValueError(f"env's action spec must be continuous, got {type(spec).__name__}")
        if len(spec.shape) - len(env.batch_size) != 1:
            raise ValueError(
                f"env's action spec must be 1-D (action_dim,), got shape {tuple(spec.shape)}"
            )
        is_dropout_env = isinstance(env, DropoutModelEnv)
        if fast_path and not is_dropout_env:
            raise ValueError("fast_path=True needs a DropoutModelEnv")
        env_k = env.num_samples if is_dropout_env else 1
        if num_samples is not None and num_samples != env_k:
            raise ValueError(
                f"num_samples={num_samples} differs from the env's {env_k}: the dropout samples "
                "per step are a property of the model env (DropoutModelEnv(num_samples=...))"
            )
        if isinstance(optimizer, str) and optimizer not in _SPREAD_KWARG:
            raise ValueError(
                "optimizer must be 'cmaes', 'sep_cmaes', 'cem', 'random_shooting' or a callable, "
                f"got {optimizer!r}"
            )
        if solution not in (None, "mean", "best"):
            raise ValueError(f"solution must be 'mean', 'best' or None, got {solution!r}")
        if box_handling not in (None, "squash", "project"):
            raise ValueError(
                f"box_handling must be 'squash', 'project' or None, got {box_handling!r}"
            )
        if box_handling is None:
            box_handling = "project" if optimizer == "random_shooting" else "squash"
        if solution is None:
            solution = "best" if optimizer == "random_shooting" else "mean"
        super().__init__(env=env, action_key=action_key)
        self.solution = solution
        self.box_handling = box_handling
        self.planning_horizon = planning_horizon
        self.optim_steps = optim_steps
        self.num_candidates = num_candidates
        self.num_particles = num_particles
        self.alpha = float(alpha)
        self.discount = float(discount)
        self.num_samples = env_k
        self.optimizer = optimizer
        self.optimizer_kwargs = dict(optimizer_kwargs or {})
        self.risk_measure = risk_measure
        self.risk_kwargs = dict(risk_kwargs or {})
        self._risk = _make_risk(risk_measure, self.alpha, self.risk_kwargs)
        self.warm_start_policy = warm_start_policy
        self.shift_warm_start = shift_warm_start
        self.warm_start_advance_state = warm_start_advance_state
        self.warm_start_num_samples = warm_start_num_samples
        self.generator = generator
        self.reward_key = reward_key
        self.action_dim = spec.shape[-1]
        self.is_dropout_env = is_dropout_env
        self.fast_path = is_dropout_env if fast_path is None else bool(fast_path)
        low, high = _finite_box(spec)
        self.bounded = low is not None
        if self.bounded:
            # Halves first: (high - low) overflows to inf for bounds near +-3.4e38.
            self._centre, self._half = high / 2 + low / 2, high / 2 - low / 2
        else:
            self._centre = self._half = None
        self.initial_spread = initial_spread or (0.5 if self.bounded else 1.0)
        self.num_fallbacks = 0
        self.last_info: dict[str, Any] = {}
        self._prev: tuple[tuple, Tensor] | None = None

    def reset(self) -> None:
        """Forget the stored solution used by ``shift_warm_start`` (call between episodes)."""
        self._prev = None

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
    def _warm_start(self, td: TensorDictBase, obs: Tensor) -> Tensor | None:
        """Warm-start sequence ``(b, H, A)`` in normalised coordinates, or ``None``."""
        if self.warm_start_policy is None:
            return None
        h, adv = self.planning_horizon, self.warm_start_advance_state
        if self.is_dropout_env:
            a = _rollout.model_warm_start(
                self.env.world_model,
                self.warm_start_policy,
                obs,
                h,
                self.warm_start_num_samples,
                adv,
                self.action_key,
                self.generator,
                self._project,
            )
        else:
            a = _rollout.env_warm_start(
                self.env, self.warm_start_policy, td, h, adv, self.action_key, self._project
            )
        return self._to_unit(a.to(obs.dtype))

    def _initial_mean(self, td: TensorDictBase, obs: Tensor, key: tuple) -> tuple[Tensor, Tensor]:
        """Initial mean ``(b, H, A)`` and the all-non-finite fallback plan (normalised)."""
        b, h, a_dim = obs.shape[0], self.planning_horizon, self.action_dim
        warm = self._warm_start(td, obs)
        fresh = warm if warm is not None else obs.new_zeros(b, h, a_dim)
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
            td: tensordict of batch size ``(*B)`` with the env's observation entries (at least
                ``"observation"`` on a ``DropoutModelEnv``). Never modified.

        Returns:
            the first action of the solution, ``(*B, action_dim)``.
        """
        _cuda_sync(self.action_spec.device)
        start = time.perf_counter()
        model = self.env.world_model if self.is_dropout_env else None
        check = getattr(model, "check_finite", False)
        try:
            # A diverging particle must score +inf, not raise: the model's check is off.
            if model is not None:
                model.check_finite = False
            with torch.no_grad():
                action = self._plan(td)
        finally:
            if model is not None:
                model.check_finite = check
        _cuda_sync(self.action_spec.device)
        self.last_info["planning_ms"] = 1e3 * (time.perf_counter() - start)
        return action

    def _plan(self, td: TensorDictBase) -> Tensor:
        batch_shape = td.batch_size
        b, n, m = batch_shape.numel(), self.num_candidates, self.num_particles
        h, a_dim = self.planning_horizon, self.action_dim
        flat = td.reshape(b)
        obs = flat.get("observation") if "observation" in flat.keys() else None
        if obs is None:
            obs = torch.zeros(b, 0, dtype=self.action_spec.dtype, device=td.device)
        dtype = obs.dtype if obs.is_floating_point() else self.action_spec.dtype
        key = (tuple(batch_shape), obs.device, dtype)
        mean0, fallback_plan = (x.to(dtype) for x in self._initial_mean(flat, obs, key))
        weights = _rollout.discount_weights(h, self.discount, mean0)

        masks = None
        if self.is_dropout_env and self.env.mask_keys:
            # One sampled model per particle for the whole call, shared by all candidates.
            shape = (b, m) if self.num_samples == 1 else (b, m, self.num_samples)
            masks = self.env.world_model.sample_masks(shape, generator=self.generator)
        if self.fast_path:
            net = None
            if _rollout._ParticleNetwork.supported(self.env.world_model, masks, self.num_samples):
                net = _rollout._ParticleNetwork(self.env.world_model, masks)

            def evaluate(actions: Tensor) -> Tensor:
                return _rollout.fast_returns(self.env, obs, actions, masks, weights, m, net)
        else:
            base = flat.exclude("next", self.action_key)
            base = base.unsqueeze(-1).unsqueeze(-1).expand(b, n, m).to_tensordict()
            if masks is not None:
                for mk_key, mk in zip(self.env.mask_keys, masks):
                    base.set(mk_key, mk.unsqueeze(1).expand(b, n, *mk.shape[1:]))

            def evaluate(actions: Tensor) -> Tensor:
                start = base[:, : actions.shape[1]]
                return _rollout.generic_returns(self.env, start, actions, weights, self.reward_key)

        opt = self._make_optimizer(mean0.reshape(b, h * a_dim))
        best_loss = mean0.new_full((b,), float("inf"))
        best_u = mean0.reshape(b, h * a_dim).clone()
        best_mu, best_sd = mean0.new_full((b,), float("nan")), mean0.new_full((b,), float("nan"))
        num_nonfinite = torch.zeros((), dtype=torch.long, device=mean0.device)  # one sync, below

        def score(u: Tensor) -> tuple[Tensor, Tensor]:
            returns = evaluate(self._to_action(u.reshape(b, u.shape[1], h, a_dim))).to(dtype)
            loss = self._risk(returns)
            finite = torch.isfinite(returns).all(-1) & torch.isfinite(loss)
            return torch.where(finite, loss, torch.full_like(loss, float("inf"))), returns

        for _ in range(self.optim_steps):
            u = opt.ask()
            loss, returns = score(u)
            num_nonfinite += torch.isinf(loss).sum()
            opt.tell(u, loss)
            # Track the best candidate with its return statistics (opt.best_* lacks them).
            g_loss, idx = loss.min(-1)
            better = g_loss < best_loss
            pick = idx[:, None, None]
            cand = torch.take_along_dim(u, pick, dim=1).squeeze(1)
            r_best = torch.take_along_dim(returns, pick, dim=1).squeeze(1)
            best_loss = torch.where(better, g_loss, best_loss)
            best_u = torch.where(better[:, None], cand, best_u)
            best_mu = torch.where(better, r_best.mean(-1), best_mu)
            best_sd = torch.where(better, r_best.std(-1, correction=0), best_sd)

        if self.solution == "mean":
            # Re-score the final mean on the same particles (one extra candidate per problem);
            # a non-finite mean falls back to the best finite candidate.
            u_mean = opt.state.mean.reshape(b, 1, h * a_dim)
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
        self.num_fallbacks += int(fallback.sum())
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

    def _make_optimizer(self, mean: Tensor) -> Any:
        dim = mean.shape[-1]
        project = self.bounded and self.box_handling == "project"
        lower, upper = (-1.0, 1.0) if project else (None, None)
        kwargs = dict(self.optimizer_kwargs)
        if not callable(self.optimizer) and self.optimizer in _SPREAD_KWARG:
            kwargs.setdefault(_SPREAD_KWARG[self.optimizer], self.initial_spread)
        common = dict(mean=mean, lower=lower, upper=upper, generator=self.generator, **kwargs)
        if callable(self.optimizer):
            return self.optimizer(dim, self.num_candidates, **common)
        return make_optimizer(self.optimizer, dim, self.num_candidates, **common)


def _make_risk(
    risk_measure: str | Callable, alpha: float, kwargs: dict[str, Any]
) -> Callable[[Tensor], Tensor]:
    if callable(risk_measure):
        return get_risk_measure(risk_measure, **kwargs) if kwargs else risk_measure
    if "cvar" in risk_measure:
        if "alpha" in kwargs:
            raise ValueError("risk_kwargs must not set 'alpha' for a CVaR measure: use alpha=")
        return get_risk_measure(risk_measure, alpha=alpha, **kwargs)
    return get_risk_measure(risk_measure, **kwargs)


def _finite_box(spec: Any) -> tuple[Tensor | None, Tensor | None]:
    """``(low, high)`` of a bounded spec with finite bounds, else ``(None, None)``."""
    if not isinstance(spec, Bounded):
        return None, None
    low, high = spec.space.low.flatten(), spec.space.high.flatten()
    low, high = low[-spec.shape[-1] :], high[-spec.shape[-1] :]
    if not (torch.isfinite(low).all() and torch.isfinite(high).all()):
        return None, None
    return low.clone(), high.clone()

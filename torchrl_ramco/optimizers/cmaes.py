"""Batched CMA-ES in pure torch (paper Eq. 11), full-covariance and separable (diagonal).

Reference: N. Hansen, "The CMA Evolution Strategy: A Tutorial" (arXiv:1604.00772), whose
default parameters (Table 1) and update equations (Appendix A, non-active variant) are used
unchanged; ``paper Eq. N`` in comments means the RAMCO paper. The separable variant is
sep-CMA-ES (Ros & Hansen, PPSN 2008).

The paper samples action sequences as ``A ~ N(m, sigma^2 C)`` (Eq. 11) and says it "simplifies
the evolution path" following VkD-CMA (Akimoto & Hansen 2016) for large dimensions. Our reading
of that sentence is the separable variant ``covariance="diagonal"`` (:class:`SepCMAES`): the
same evolution paths, but a diagonal ``C`` with learning rates ``c_1, c_mu`` scaled by
``(n + 2) / 3``, which costs ``O(n)`` instead of ``O(n^2)`` per candidate. The authors' code
defaults to neither: its "simplified CMA-ES" is a diagonal cross-entropy method (see
:class:`~torchrl_ramco.optimizers.CEM`).

Static parameters (population, weights, learning rates) live in :class:`CMAESParameters`
(``opt.params``, computed by ``reset`` from ``dim`` and the population, as pycma's
``purecma.CMAESParameters``); the evolving quantities in :class:`CMAESState` (``opt.state``).

Numerical safeguards, none of which changes the algorithm in exact arithmetic on an
unconstrained problem: after every update ``C`` is rescaled to a largest diagonal entry of 1
and the scale moved into ``sigma`` (``sigma^2 C``, the paths and ``C^-1/2 y`` are invariant);
the condition number of ``C`` used for sampling is capped (1e14 as pycma, or ``1/eps`` in
float32); a problem whose ``sigma`` falls below the float resolution of its mean stops
updating (it has converged).

Bounds under ``box_handling="project"`` are handled by projection: :meth:`CMAES.ask` samples
``x ~ N(m, sigma^2 C)`` and clips ``x`` onto the box, and :meth:`CMAES.tell` updates with the
candidates as told, i.e. the projected ones. Every elite is then feasible, so the mean (a
positive-weight recombination of elites) stays in the box; when the optimum lies on a face,
the clipped steps shorten the evolution paths in that coordinate and the distribution
contracts onto the face instead of drifting outside it. Under ``box_handling="squash"`` (the
default) the search is unbounded and the caller scores each candidate at its clip onto the box.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Literal

import torch
from torch import Tensor

from torchrl_ramco._checks import check_choice, check_optional_int
from torchrl_ramco.optimizers.base import Optimizer
from torchrl_ramco.optimizers.registry import OPTIMIZERS
from torchrl_ramco.optimizers.state import OptimizerState, check_spread

__all__ = ["CMAES", "CMAESParameters", "CMAESState", "SepCMAES"]


@dataclasses.dataclass
class CMAESState(OptimizerState):
    """Evolving state of :class:`CMAES` (all tensors batched over ``*batch``).

    Attributes:
        sigma: step size, ``(*batch,)``.
        cov: covariance ``C``: ``(*batch, dim, dim)`` (full) or its diagonal ``(*batch, dim)``.
        p_sigma: conjugate evolution path, ``(*batch, dim)``.
        p_c: evolution path, ``(*batch, dim)``.
        eig_basis: ``B`` of ``C = B diag(D^2) B^T``, ``(*batch, dim, dim)`` (full only, else None).
        eig_scale: ``D`` (square roots of the eigenvalues), ``(*batch, dim)`` (full only).
        eigen_generation: generation at which ``B, D`` were last computed.
    """

    sigma: Tensor
    cov: Tensor
    p_sigma: Tensor
    p_c: Tensor
    eig_basis: Tensor | None
    eig_scale: Tensor | None
    eigen_generation: int


@dataclasses.dataclass(frozen=True)
class CMAESParameters:
    """Static strategy parameters of :class:`CMAES` for one dimension and population.

    Defaults of Hansen's tutorial, Table 1 (sep-CMA-ES: ``c_1, c_mu`` scaled by ``(n + 2) / 3``).

    Attributes:
        mu: number of elites ``floor(lambda / 2)``.
        weights: recombination weights ``w_1 >= ... >= w_mu > 0``, summing to 1, ``(mu,)``.
        mu_eff: variance-effective selection mass ``1 / sum w_i^2``.
        c_sigma: cumulation rate of the conjugate path.
        d_sigma: step-size damping.
        c_c: cumulation rate of the path.
        c_1: rank-one learning rate.
        c_mu: rank-mu learning rate.
        chi_n: ``E||N(0, I)||``.
        eigen_interval: generations between eigendecompositions of ``C`` (full variant).
        condition_limit: largest condition number of ``C`` used for sampling.
    """

    mu: int
    weights: Tensor
    mu_eff: float
    c_sigma: float
    d_sigma: float
    c_c: float
    c_1: float
    c_mu: float
    chi_n: float
    eigen_interval: int
    condition_limit: float

    @classmethod
    def compute(
        cls,
        n: int,
        lam: int,
        covariance: Literal["full", "diagonal"],
        eigen_interval: int | None,
        like: Tensor,
    ) -> CMAESParameters:
        """Parameters for dimension ``n`` and population ``lam``; ``like``: dtype and device."""
        # Selection and recombination: mu = floor(lambda/2), w'_i = ln((lambda+1)/2) - ln i,
        # w_i = w'_i / sum_j w'_j, mu_eff = 1 / sum_i w_i^2.
        mu = lam // 2
        w = math.log((lam + 1) / 2) - torch.log(torch.arange(1, mu + 1, dtype=torch.float64))
        w = w / w.sum()
        mu_eff = float(1.0 / (w**2).sum())

        # Step-size control: c_sigma = (mu_eff + 2) / (n + mu_eff + 5),
        # d_sigma = 1 + 2 max(0, sqrt((mu_eff - 1) / (n + 1)) - 1) + c_sigma.
        c_sigma = (mu_eff + 2) / (n + mu_eff + 5)
        d_sigma = 1 + 2 * max(0.0, math.sqrt((mu_eff - 1) / (n + 1)) - 1) + c_sigma
        # Covariance adaptation: c_c = (4 + mu_eff/n) / (n + 4 + 2 mu_eff/n),
        # c_1 = 2 / ((n + 1.3)^2 + mu_eff),
        # c_mu = min(1 - c_1, 2 (mu_eff - 2 + 1/mu_eff) / ((n + 2)^2 + mu_eff)).
        c_c = (4 + mu_eff / n) / (n + 4 + 2 * mu_eff / n)
        c_1 = 2 / ((n + 1.3) ** 2 + mu_eff)
        c_mu = 2 * (mu_eff - 2 + 1 / mu_eff) / ((n + 2) ** 2 + mu_eff)
        if covariance == "diagonal":
            # sep-CMA-ES: a diagonal C has n instead of n(n+1)/2 free parameters, so it can
            # learn (n + 2) / 3 times faster (Ros & Hansen 2008, Eq. 3).
            c_1, c_mu = c_1 * (n + 2) / 3, c_mu * (n + 2) / 3
        c_1 = min(1.0, c_1)
        c_mu = min(1.0 - c_1, c_mu)
        if eigen_interval is None:
            # As purecma: max(1, floor(1 / (10 n (c_1 + c_mu)))).
            eigen_interval = max(1, int(1 / (10 * n * (c_1 + c_mu))))
        return cls(
            mu=mu,
            weights=w.to(like.dtype).to(like.device),
            mu_eff=mu_eff,
            c_sigma=c_sigma,
            d_sigma=d_sigma,
            c_c=c_c,
            c_1=c_1,
            c_mu=c_mu,
            # chi_n = E||N(0, I)|| ~ sqrt(n) (1 - 1/(4n) + 1/(21 n^2)).
            chi_n=math.sqrt(n) * (1 - 1 / (4 * n) + 1 / (21 * n**2)),
            eigen_interval=eigen_interval,
            # pycma's 1e14, or 1/eps in float32 (smaller eigenvalues are rounding noise of
            # eigh there).
            condition_limit=min(1e14, 1 / torch.finfo(like.dtype).eps),
        )


@OPTIMIZERS.register("cmaes")
class CMAES(Optimizer):
    """Batched CMA-ES with cumulative step-size adaptation and rank-one + rank-mu updates.

    Minimises; each element of the batch shape of the mean given to :meth:`reset` is an
    independent problem with its own state. Draw order is deterministic: :meth:`ask` makes one
    ``torch.randn`` call of shape ``(*batch, population, dim)``, so problem ``b`` uses
    ``z[b]``; passing ``noise=z[b]`` to a single-problem optimiser reproduces it exactly (this
    is how batching is tested). Under ``box_handling="project"`` candidates are clipped onto
    the box and the update uses the clipped ones (module docstring). Non-finite losses never
    become elites or :attr:`best_solution`.

    Args:
        sigma: initial step size ``sigma^(0)``, a float or a tensor broadcastable to
            ``(*batch,)``; default ``0.25 *`` the box width averaged over coordinates when both
            bounds are given to :meth:`reset` (0.5 on ``[-1, 1]``), else 1.
        stds: optional per-coordinate scaling of the initial covariance,
            ``C^(0) = diag(stds^2)`` (broadcastable to ``(*batch, dim)``); default identity.
        covariance: ``"full"`` (CMA-ES) or ``"diagonal"`` (sep-CMA-ES); ``None``: the class's
            ``default_covariance`` (``"full"``; :class:`SepCMAES`: ``"diagonal"``).
        eigen_interval: generations between eigendecompositions of ``C`` (full variant);
            default, as purecma, ``max(1, floor(1 / (10 n (c_1 + c_mu))))``.
        population_size: ``lambda``; default ``4 + floor(3 ln n)``; at least 2.
        box_handling: ``"squash"`` or ``"project"`` (see :class:`Optimizer`).
        solution: :meth:`recommend` returns the ``"mean"`` or the ``"best"`` candidate.

    Attributes:
        params: the :class:`CMAESParameters` of the current problems (set by :meth:`reset`).

    Examples:
        >>> g = torch.Generator().manual_seed(0)
        >>> opt = CMAES(sigma=0.5).reset(torch.ones(2, 4, dtype=torch.float64), generator=g)
        >>> for _ in range(150):
        ...     x = opt.ask()
        ...     opt.tell(x, (x**2).sum(-1))
        >>> x.shape, opt.best_loss.shape
        (torch.Size([2, 8, 4]), torch.Size([2]))
        >>> bool((opt.best_loss < 1e-10).all()), opt.num_evaluations
        (True, 1200)
    """

    min_population_size = 2
    default_covariance = "full"
    state: CMAESState
    params: CMAESParameters

    def __init__(
        self,
        *,
        sigma: float | Tensor | None = None,
        stds: Tensor | float | None = None,
        covariance: Literal["full", "diagonal"] | None = None,
        eigen_interval: int | None = None,
        population_size: int | None = None,
        box_handling: Literal["squash", "project"] = "squash",
        solution: Literal["mean", "best"] = "mean",
    ) -> None:
        super().__init__(
            population_size=population_size, box_handling=box_handling, solution=solution
        )
        self.sigma = check_spread("sigma", sigma)
        self.stds = check_spread("stds", stds)
        covariance = self.default_covariance if covariance is None else covariance
        self.covariance = check_choice("covariance", covariance, ("full", "diagonal"))
        self.eigen_interval = check_optional_int("eigen_interval", eigen_interval, minimum=1)

    def default_population_size(self, dim: int) -> int:
        """``4 + floor(3 ln dim)`` (Hansen's tutorial, Table 1)."""
        return 4 + int(3 * math.log(dim))

    def initial_state(self, common: dict[str, Any]) -> CMAESState:
        """``sigma^(0)``, ``C^(0) = diag(stds^2)``, zero paths, and :attr:`params`."""
        m = common["mean"]
        self.params = CMAESParameters.compute(
            self.dim, self.population_size, self.covariance, self.eigen_interval, m
        )
        if self.sigma is None:
            sigma = self.default_spread().mean(-1)
        else:
            sigma = torch.as_tensor(self.sigma, dtype=m.dtype, device=m.device)
        if sigma.ndim > len(self.batch_shape):
            raise ValueError(f"sigma must be of shape () or {tuple(self.batch_shape)}")
        try:
            sigma = torch.broadcast_to(sigma, self.batch_shape).clone()
        except RuntimeError as err:
            raise ValueError(f"sigma must be of shape () or {tuple(self.batch_shape)}") from err
        var = torch.ones_like(m)
        if self.stds is not None:
            stds = torch.as_tensor(self.stds, dtype=m.dtype, device=m.device)
            try:
                var = var * stds**2
            except RuntimeError as err:
                raise ValueError(f"stds do not broadcast to {tuple(m.shape)}") from err
            if var.shape != m.shape:
                raise ValueError(f"stds do not broadcast to {tuple(m.shape)}")
        full = self.covariance == "full"
        return CMAESState(
            **common,
            sigma=sigma,
            cov=torch.diag_embed(var) if full else var,
            p_sigma=torch.zeros_like(m),
            p_c=torch.zeros_like(m),
            eig_basis=torch.diag_embed(torch.ones_like(m)) if full else None,
            eig_scale=var.sqrt() if full else None,
            eigen_generation=0,
        )

    def ask(self, noise: Tensor | None = None) -> Tensor:
        """Sample ``x_k = m + sigma y_k``, ``y_k = B D z_k ~ N(0, C)`` (paper Eq. 11).

        Args:
            noise: optional standard-normal draws ``z`` of shape ``(*batch, population, dim)``;
                drawn from the generator when ``None``.

        Returns:
            Candidates ``(*batch, population, dim)``, inside the box under ``"project"``.
        """
        s = self.state
        shape = self.sample_shape
        z = self.randn() if noise is None else noise.to(s.mean)
        if tuple(z.shape) != shape:
            raise ValueError(f"noise must have shape {shape}, got {tuple(z.shape)}")
        if self.covariance == "full":
            y = (z * s.eig_scale.unsqueeze(-2)) @ s.eig_basis.transpose(-1, -2)
        else:
            y = z * s.cov.sqrt().unsqueeze(-2)
        return self.constrain(s.mean.unsqueeze(-2) + s.sigma[..., None, None] * y)

    def _inv_sqrt_cov(self, v: Tensor) -> Tensor:
        """``C^{-1/2} v = B D^{-1} B^T v`` for ``v`` of shape ``(*batch, dim)``."""
        s = self.state
        if self.covariance == "diagonal":
            return v / s.cov.sqrt()
        bt_v = (s.eig_basis.transpose(-1, -2) @ v.unsqueeze(-1)).squeeze(-1)
        return (s.eig_basis @ (bt_v / s.eig_scale).unsqueeze(-1)).squeeze(-1)

    def tell(self, x: Tensor, losses: Tensor) -> None:
        """Update mean, paths, covariance and step size from told candidates (minimisation).

        Non-finite losses rank last and get zero recombination weight (the remaining elite
        weights are renormalised); a problem whose candidates are all non-finite keeps its
        distribution unchanged.

        Args:
            x: candidates ``(*batch, population, dim)``, normally those returned by :meth:`ask`.
            losses: ``(*batch, population)``.
        """
        x, losses = self.record(x, losses)
        s, n, p = self.state, self.dim, self.params
        g = s.generation  # generations completed, including this one

        order = torch.argsort(losses, dim=-1, stable=True)[..., : p.mu]
        x_elite = torch.take_along_dim(x, order.unsqueeze(-1), dim=-2)  # (*batch, mu, n)
        w = p.weights * torch.isfinite(torch.gather(losses, -1, order))
        w_sum = w.sum(-1, keepdim=True)
        valid = w_sum.squeeze(-1) > 0
        w = w / w_sum.clamp_min(torch.finfo(w.dtype).tiny)
        sigma = s.sigma[..., None]
        y = (x_elite - s.mean.unsqueeze(-2)) / sigma.unsqueeze(-1)  # y_i = (x_i:lambda - m) / sigma
        y_w = (w.unsqueeze(-1) * y).sum(-2)

        # Mean: m <- m + c_m sigma y_w, with c_m = 1.
        mean = s.mean + sigma * y_w

        # Conjugate path: p_sigma <- (1 - c_s) p_sigma + sqrt(c_s (2 - c_s) mu_eff) C^-1/2 y_w.
        cs = p.c_sigma
        p_sigma = (1 - cs) * s.p_sigma + math.sqrt(cs * (2 - cs) * p.mu_eff) * (
            self._inv_sqrt_cov(y_w)
        )
        ps_norm = p_sigma.norm(dim=-1)

        # Stall indicator: h_sigma = 1 iff ||p_sigma|| / sqrt(1 - (1 - c_s)^(2(g+1)))
        # < (1.4 + 2/(n+1)) chi_n; it stops p_c from growing while sigma is too small.
        threshold = (1.4 + 2 / (n + 1)) * p.chi_n * math.sqrt(1 - (1 - cs) ** (2 * g))
        h_sigma = (ps_norm < threshold).to(x.dtype)[..., None]

        # Path: p_c <- (1 - c_c) p_c + h_sigma sqrt(c_c (2 - c_c) mu_eff) y_w.
        cc = p.c_c
        p_c = (1 - cc) * s.p_c + h_sigma * math.sqrt(cc * (2 - cc) * p.mu_eff) * y_w

        # Covariance: C <- (1 + c_1 delta(h) - c_1 - c_mu sum w) C + c_1 p_c p_c^T
        #                  + c_mu sum_i w_i y_i y_i^T, delta(h) = (1 - h) c_c (2 - c_c).
        c1, cmu = p.c_1, p.c_mu
        decay = 1 + c1 * (1 - h_sigma) * cc * (2 - cc) - c1 - cmu  # sum w = 1
        if self.covariance == "full":
            rank_one = p_c.unsqueeze(-1) * p_c.unsqueeze(-2)
            rank_mu = (y.transpose(-1, -2) * w.unsqueeze(-2)) @ y
            cov = decay.unsqueeze(-1) * s.cov + c1 * rank_one + cmu * rank_mu
        else:
            cov = decay * s.cov + c1 * p_c**2 + cmu * (w.unsqueeze(-1) * y**2).sum(-2)

        # Step size: sigma <- sigma exp((c_s / d_s) (||p_sigma|| / chi_n - 1)).
        new_sigma = s.sigma * torch.exp((cs / p.d_sigma) * (ps_norm / p.chi_n - 1))

        # Keep C's largest diagonal entry at 1 by moving its scale into sigma: an exact
        # reparametrisation (sigma^2 C, p_sigma and C^-1/2 y are unchanged), so a distribution
        # that collapses onto a bound (where clipped steps vanish) cannot underflow C.
        diag = torch.diagonal(cov, dim1=-2, dim2=-1) if cov.ndim > p_c.ndim else cov
        scale = diag.amax(-1).clamp_min(torch.finfo(x.dtype).tiny)
        root = scale.sqrt()
        cov = cov / (scale[..., None, None] if cov.ndim > p_c.ndim else scale[..., None])
        p_c = p_c / root[..., None]
        new_sigma = new_sigma * root

        # Problems without a finite elite, or whose step is below the float resolution of
        # the mean (converged; y would be 0/0 next), keep their state.
        eps = torch.finfo(x.dtype).eps
        active = valid & (s.sigma > eps * (1 + s.mean.abs().amax(-1)))
        keep = active[..., None]
        s.mean = torch.where(keep, mean, s.mean)
        s.p_sigma = torch.where(keep, p_sigma, s.p_sigma)
        s.p_c = torch.where(keep, p_c, s.p_c)
        s.sigma = torch.where(active, new_sigma, s.sigma)
        if self.covariance == "diagonal":
            s.cov = torch.where(keep, cov.clamp_min(1 / p.condition_limit), s.cov)
            return
        s.cov = torch.where(keep[..., None], cov, s.cov)
        s.eig_scale = torch.where(keep, s.eig_scale / root[..., None], s.eig_scale)

        # Lazy eigendecomposition C = B diag(D^2) B^T (O(n^3), amortised as in purecma), with
        # the condition number of the sampling distribution capped as pycma does.
        if g - s.eigen_generation >= p.eigen_interval:
            s.cov = 0.5 * (s.cov + s.cov.transpose(-1, -2))
            eigvals, s.eig_basis = torch.linalg.eigh(s.cov)
            floor = eigvals.amax(-1, keepdim=True) / p.condition_limit
            s.eig_scale = torch.maximum(eigvals, floor).sqrt()
            s.eigen_generation = g


@OPTIMIZERS.register("sep_cmaes")
class SepCMAES(CMAES):
    """sep-CMA-ES (Ros & Hansen 2008): :class:`CMAES` whose default covariance is diagonal.

    ``O(n)`` per candidate instead of ``O(n^2)``, with ``c_1, c_mu`` scaled by ``(n + 2) / 3``.

    Examples:
        >>> opt = SepCMAES(population_size=6).reset(torch.zeros(2, 5))
        >>> opt.covariance, opt.state.cov.shape
        ('diagonal', torch.Size([2, 5]))
    """

    default_covariance = "diagonal"

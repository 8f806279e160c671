"""Batched CMA-ES in pure torch (paper Eq. 11), full-covariance and separable (diagonal).

Reference: N. Hansen, "The CMA Evolution Strategy: A Tutorial" (arXiv:1604.00772), whose
default parameters (Table 1) and update equations (Appendix A, non-active variant) are used
unchanged; ``paper Eq. N`` in comments means the RAMCO paper. The separable variant is
sep-CMA-ES (Ros & Hansen, PPSN 2008).

The paper samples action sequences as ``A ~ N(m, sigma^2 C)`` (Eq. 11) and says it "simplifies
the evolution path" following VkD-CMA (Akimoto & Hansen 2016) for large dimensions. Our reading
of that sentence is the separable variant ``covariance="diagonal"``: the same evolution paths,
but a diagonal ``C`` with learning rates ``c_1, c_mu`` scaled by ``(n + 2) / 3``, which costs
``O(n)`` instead of ``O(n^2)`` per candidate. The authors' code defaults to neither: its
"simplified CMA-ES" is a diagonal cross-entropy method (see :class:`CEM`).

Numerical safeguards, none of which changes the algorithm in exact arithmetic on an
unconstrained problem: after every update ``C`` is rescaled to a largest diagonal entry of 1
and the scale moved into ``sigma`` (``sigma^2 C``, the paths and ``C^-1/2 y`` are invariant);
the condition number of ``C`` used for sampling is capped (1e14 as pycma, or ``1/eps`` in
float32); a problem whose ``sigma`` falls below the float resolution of its mean stops
updating (it has converged).

Bounds (when ``lower``/``upper`` are given) are handled by projection: :meth:`CMAES.ask`
samples ``x ~ N(m, sigma^2 C)`` and clips ``x`` onto the box, and :meth:`CMAES.tell` updates
with the candidates as told, i.e. the projected ones. Every elite is then feasible, so the mean
(a positive-weight recombination of elites) stays in the box; when the optimum lies on a face,
the clipped steps shorten the evolution paths in that coordinate and the distribution
contracts onto the face instead of drifting outside it.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Literal

import torch
from torch import Tensor

from torchrl_ramco.modules.planners._optimizer_base import OptimizerState, _BaseOptimizer
from torchrl_ramco.modules.planners.sampling_optimizers import CEM, RandomShooting

__all__ = ["CMAES", "CMAESState", "make_optimizer"]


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


class CMAES(_BaseOptimizer):
    """Batched CMA-ES with cumulative step-size adaptation and rank-one + rank-mu updates.

    Minimises; each element of the batch shape of ``mean`` is an independent problem with its
    own state. Draw order is deterministic: :meth:`ask` makes one ``torch.randn`` call of shape
    ``(*batch, population, dim)``, so problem ``b`` uses ``z[b]``; passing ``noise=z[b]`` to a
    single-problem optimiser reproduces it exactly (this is how batching is tested).
    With bounds, candidates are clipped onto the box and the update uses the clipped ones
    (module docstring). Non-finite losses never become elites or :attr:`best_solution`.

    Args:
        dim: search-space dimension ``n``.
        population_size: ``lambda``; default ``4 + floor(3 ln n)``.
        mean: initial mean ``m^(0)``, ``(*batch, dim)``; batch shape, dtype and device.
        sigma: initial step size, a float or ``(*batch,)``.
        stds: optional per-coordinate scaling of the initial covariance,
            ``C^(0) = diag(stds^2)`` (broadcastable to ``(*batch, dim)``); default identity.
        lower: lower box bound (broadcastable to ``(*batch, dim)``) or ``None``.
        upper: upper box bound or ``None``.
        covariance: ``"full"`` (CMA-ES) or ``"diagonal"`` (sep-CMA-ES).
        eigen_interval: generations between eigendecompositions of ``C`` (full variant);
            default, as purecma, ``max(1, floor(1 / (10 n (c_1 + c_mu))))``.
        generator: random generator for all draws.

    Examples:
        >>> g = torch.Generator().manual_seed(0)
        >>> opt = CMAES(4, mean=torch.ones(2, 4, dtype=torch.float64), sigma=0.5, generator=g)
        >>> for _ in range(150):
        ...     x = opt.ask()
        ...     opt.tell(x, (x**2).sum(-1))
        >>> x.shape, opt.best_loss.shape
        (torch.Size([2, 8, 4]), torch.Size([2]))
        >>> bool((opt.best_loss < 1e-10).all()), opt.num_evaluations
        (True, 1200)
    """

    state: CMAESState

    def __init__(
        self,
        dim: int,
        population_size: int | None = None,
        *,
        mean: Tensor,
        sigma: float | Tensor = 0.5,
        stds: Tensor | float | None = None,
        lower: Tensor | float | None = None,
        upper: Tensor | float | None = None,
        covariance: Literal["full", "diagonal"] = "full",
        eigen_interval: int | None = None,
        generator: torch.Generator | None = None,
    ) -> None:
        if population_size is None and isinstance(dim, int) and dim >= 1:
            population_size = 4 + int(3 * math.log(dim))
        if isinstance(population_size, int) and population_size < 2:
            raise ValueError(f"population_size must be >= 2 for CMA-ES, got {population_size}")
        super().__init__(
            dim, population_size, mean=mean, lower=lower, upper=upper, generator=generator
        )
        if covariance not in ("full", "diagonal"):
            raise ValueError(f"covariance must be 'full' or 'diagonal', got {covariance!r}")
        self.covariance = covariance
        n, lam = dim, population_size

        # Selection and recombination: mu = floor(lambda/2), w'_i = ln((lambda+1)/2) - ln i,
        # w_i = w'_i / sum_j w'_j, mu_eff = 1 / sum_i w_i^2.
        self.mu = lam // 2
        w = math.log((lam + 1) / 2) - torch.log(torch.arange(1, self.mu + 1, dtype=torch.float64))
        w = w / w.sum()
        self.mu_eff = float(1.0 / (w**2).sum())
        self.weights = w.to(mean.dtype).to(mean.device)
        mu_eff = self.mu_eff

        # Step-size control: c_sigma = (mu_eff + 2) / (n + mu_eff + 5),
        # d_sigma = 1 + 2 max(0, sqrt((mu_eff - 1) / (n + 1)) - 1) + c_sigma.
        self.c_sigma = (mu_eff + 2) / (n + mu_eff + 5)
        self.d_sigma = 1 + 2 * max(0.0, math.sqrt((mu_eff - 1) / (n + 1)) - 1) + self.c_sigma
        # Covariance adaptation: c_c = (4 + mu_eff/n) / (n + 4 + 2 mu_eff/n),
        # c_1 = 2 / ((n + 1.3)^2 + mu_eff),
        # c_mu = min(1 - c_1, 2 (mu_eff - 2 + 1/mu_eff) / ((n + 2)^2 + mu_eff)).
        self.c_c = (4 + mu_eff / n) / (n + 4 + 2 * mu_eff / n)
        c_1 = 2 / ((n + 1.3) ** 2 + mu_eff)
        c_mu = 2 * (mu_eff - 2 + 1 / mu_eff) / ((n + 2) ** 2 + mu_eff)
        if covariance == "diagonal":
            # sep-CMA-ES: a diagonal C has n instead of n(n+1)/2 free parameters, so it can
            # learn (n + 2) / 3 times faster (Ros & Hansen 2008, Eq. 3).
            c_1, c_mu = c_1 * (n + 2) / 3, c_mu * (n + 2) / 3
        self.c_1 = min(1.0, c_1)
        self.c_mu = min(1.0 - self.c_1, c_mu)
        # chi_n = E||N(0, I)|| ~ sqrt(n) (1 - 1/(4n) + 1/(21 n^2)).
        self.chi_n = math.sqrt(n) * (1 - 1 / (4 * n) + 1 / (21 * n**2))
        if eigen_interval is None:
            eigen_interval = max(1, int(1 / (10 * n * (self.c_1 + self.c_mu))))
        self.eigen_interval = eigen_interval
        # Largest condition number of C used for sampling: pycma's 1e14, or 1/eps in float32
        # (smaller eigenvalues are rounding noise of eigh there).
        self.condition_limit = min(1e14, 1 / torch.finfo(mean.dtype).eps)

        m = self._init_common["mean"]
        sigma = torch.as_tensor(sigma, dtype=m.dtype, device=m.device)
        if sigma.ndim > len(self.batch_shape) or not bool((sigma > 0).all()):
            raise ValueError(f"sigma must be positive, of shape () or {tuple(self.batch_shape)}")
        sigma = torch.broadcast_to(sigma, self.batch_shape).clone()
        var = torch.ones_like(m)
        if stds is not None:
            stds = torch.as_tensor(stds, dtype=m.dtype, device=m.device)
            if not bool((stds > 0).all()):
                raise ValueError("stds must be positive")
            var = var * stds**2
        full = covariance == "full"
        self.state = CMAESState(
            **self._init_common,
            sigma=sigma,
            cov=torch.diag_embed(var) if full else var,
            p_sigma=torch.zeros_like(m),
            p_c=torch.zeros_like(m),
            eig_basis=torch.diag_embed(torch.ones_like(m)) if full else None,
            eig_scale=var.sqrt() if full else None,
            eigen_generation=0,
        )

    @property
    def sigma(self) -> Tensor:
        """Step size ``sigma``, ``(*batch,)``; the covariance is ``sigma^2 C``."""
        return self.state.sigma

    def ask(self, noise: Tensor | None = None) -> Tensor:
        """Sample ``x_k = m + sigma y_k``, ``y_k = B D z_k ~ N(0, C)`` (paper Eq. 11), projected.

        Args:
            noise: optional standard-normal draws ``z`` of shape ``(*batch, population, dim)``;
                drawn from the generator when ``None``.

        Returns:
            Candidates ``(*batch, population, dim)``, inside the box when bounds are set.
        """
        s = self.state
        shape = (*self.batch_shape, self.population_size, self.dim)
        z = self._randn(shape) if noise is None else noise.to(s.mean)
        if tuple(z.shape) != shape:
            raise ValueError(f"noise must have shape {shape}, got {tuple(z.shape)}")
        if self.covariance == "full":
            y = (z * s.eig_scale.unsqueeze(-2)) @ s.eig_basis.transpose(-1, -2)
        else:
            y = z * s.cov.sqrt().unsqueeze(-2)
        return self.project(s.mean.unsqueeze(-2) + s.sigma[..., None, None] * y)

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
        x, losses = self._check_tell(x, losses)
        s, n = self.state, self.dim
        self._update_best(x, losses)
        g = s.generation  # generations completed, including this one

        order = torch.argsort(losses, dim=-1, stable=True)[..., : self.mu]
        x_elite = torch.take_along_dim(x, order.unsqueeze(-1), dim=-2)  # (*batch, mu, n)
        w = self.weights * torch.isfinite(torch.gather(losses, -1, order))
        w_sum = w.sum(-1, keepdim=True)
        valid = w_sum.squeeze(-1) > 0
        w = w / w_sum.clamp_min(torch.finfo(w.dtype).tiny)
        sigma = s.sigma[..., None]
        y = (x_elite - s.mean.unsqueeze(-2)) / sigma.unsqueeze(-1)  # y_i = (x_i:lambda - m) / sigma
        y_w = (w.unsqueeze(-1) * y).sum(-2)

        # Mean: m <- m + c_m sigma y_w, with c_m = 1.
        mean = s.mean + sigma * y_w

        # Conjugate path: p_sigma <- (1 - c_s) p_sigma + sqrt(c_s (2 - c_s) mu_eff) C^-1/2 y_w.
        cs = self.c_sigma
        p_sigma = (1 - cs) * s.p_sigma + math.sqrt(cs * (2 - cs) * self.mu_eff) * (
            self._inv_sqrt_cov(y_w)
        )
        ps_norm = p_sigma.norm(dim=-1)

        # Stall indicator: h_sigma = 1 iff ||p_sigma|| / sqrt(1 - (1 - c_s)^(2(g+1)))
        # < (1.4 + 2/(n+1)) chi_n; it stops p_c from growing while sigma is too small.
        threshold = (1.4 + 2 / (n + 1)) * self.chi_n * math.sqrt(1 - (1 - cs) ** (2 * g))
        h_sigma = (ps_norm < threshold).to(x.dtype)[..., None]

        # Path: p_c <- (1 - c_c) p_c + h_sigma sqrt(c_c (2 - c_c) mu_eff) y_w.
        cc = self.c_c
        p_c = (1 - cc) * s.p_c + h_sigma * math.sqrt(cc * (2 - cc) * self.mu_eff) * y_w

        # Covariance: C <- (1 + c_1 delta(h) - c_1 - c_mu sum w) C + c_1 p_c p_c^T
        #                  + c_mu sum_i w_i y_i y_i^T, delta(h) = (1 - h) c_c (2 - c_c).
        c1, cmu = self.c_1, self.c_mu
        decay = 1 + c1 * (1 - h_sigma) * cc * (2 - cc) - c1 - cmu  # sum w = 1
        if self.covariance == "full":
            rank_one = p_c.unsqueeze(-1) * p_c.unsqueeze(-2)
            rank_mu = (y.transpose(-1, -2) * w.unsqueeze(-2)) @ y
            cov = decay.unsqueeze(-1) * s.cov + c1 * rank_one + cmu * rank_mu
        else:
            cov = decay * s.cov + c1 * p_c**2 + cmu * (w.unsqueeze(-1) * y**2).sum(-2)

        # Step size: sigma <- sigma exp((c_s / d_s) (||p_sigma|| / chi_n - 1)).
        new_sigma = s.sigma * torch.exp((cs / self.d_sigma) * (ps_norm / self.chi_n - 1))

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
            s.cov = torch.where(keep, cov.clamp_min(1 / self.condition_limit), s.cov)
            return
        s.cov = torch.where(keep[..., None], cov, s.cov)
        s.eig_scale = torch.where(keep, s.eig_scale / root[..., None], s.eig_scale)

        # Lazy eigendecomposition C = B diag(D^2) B^T (O(n^3), amortised as in purecma), with
        # the condition number of the sampling distribution capped as pycma does.
        if g - s.eigen_generation >= self.eigen_interval:
            s.cov = 0.5 * (s.cov + s.cov.transpose(-1, -2))
            eigvals, s.eig_basis = torch.linalg.eigh(s.cov)
            floor = eigvals.amax(-1, keepdim=True) / self.condition_limit
            s.eig_scale = torch.maximum(eigvals, floor).sqrt()
            s.eigen_generation = g


def make_optimizer(
    name: Literal["cmaes", "sep_cmaes", "cem", "random_shooting"],
    dim: int,
    population_size: int | None,
    *,
    mean: Tensor,
    lower: Tensor | float | None = None,
    upper: Tensor | float | None = None,
    generator: torch.Generator | None = None,
    **kwargs: Any,
) -> CMAES | CEM | RandomShooting:
    """Build an optimiser by name; extra keyword arguments go to its constructor.

    Args:
        name: ``"cmaes"`` (full CMA-ES), ``"sep_cmaes"`` (diagonal), ``"cem"`` or
            ``"random_shooting"``.
        dim: search-space dimension.
        population_size: candidates per generation (``None``: CMA-ES default; required
            for ``"cem"`` and ``"random_shooting"``).
        mean: initial mean ``(*batch, dim)``.
        lower: lower box bound or ``None``.
        upper: upper box bound or ``None``.
        generator: random generator.
        **kwargs: e.g. ``sigma`` (CMA-ES), ``std``, ``elite_fraction`` (CEM).

    Returns:
        The optimiser.

    Examples:
        >>> opt = make_optimizer("sep_cmaes", 3, 10, mean=torch.zeros(3), lower=-1, upper=1)
        >>> type(opt).__name__, opt.covariance, opt.ask().shape
        ('CMAES', 'diagonal', torch.Size([10, 3]))
    """
    common = dict(mean=mean, lower=lower, upper=upper, generator=generator)
    if name in ("cmaes", "sep_cmaes"):
        covariance = "full" if name == "cmaes" else "diagonal"
        return CMAES(dim, population_size, covariance=covariance, **common, **kwargs)
    if name in ("cem", "random_shooting"):
        if population_size is None:
            raise ValueError(f"population_size is required for optimizer {name!r}")
        cls = CEM if name == "cem" else RandomShooting
        return cls(dim, population_size, **common, **kwargs)
    raise ValueError(
        f"optimizer name must be one of 'cmaes', 'sep_cmaes', 'cem', 'random_shooting', "
        f"got {name!r}"
    )

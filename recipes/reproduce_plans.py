"""What each figure of ``recipes/reproduce.py`` needs at each scale: its groups of runs.

A :class:`RunGroup` is one Hydra multirun (a recipe, the overrides all its jobs share, the swept
ones); :func:`plan` lists a figure's groups at ``smoke``, ``quick`` or ``paper`` scale. The
budgets of every scale live here, one function per figure family (learning curves, the model
study, the alpha study, the ablation); ``recipes/reproduce.py`` launches, skips and resumes
them and draws the figure.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

SCALES = ("smoke", "quick", "paper")
FIGURE_NAMES = ("5", "6", "7", "8", "9", "10", "11", "12", "alpha", "ablation")


class UsageError(ValueError):
    """A bad argument of this command (exit status 2)."""


@dataclass(frozen=True)
class RunGroup:
    """One multirun: a recipe, the overrides every job shares and the swept ones.

    Attributes:
        name: the group's folder under ``<root>/<scale>/`` (shared by every figure that needs
            the same runs, e.g. Fig. 9 reads Fig. 8's).
        recipe: ``ramco``, ``baselines`` or ``model_study`` (``recipes/<recipe>.py``).
        fixed: ``key=value`` overrides of every job.
        sweep: ``key=v1,v2,...`` overrides whose product are the jobs.
        seconds_per_step: the CPU seconds per real step assumed by the compute estimate when no
            finished run of the group has measured it (a rough prior, printed as such).
    """

    name: str
    recipe: str
    fixed: tuple[str, ...] = ()
    sweep: tuple[str, ...] = ()
    seconds_per_step: float = 0.1
    steps_per_run: int = 0

    def jobs(self) -> list[tuple[str, ...]]:
        """Every job's named overrides (fixed, then one value of each swept key), in order."""
        axes = []
        for item in self.sweep:
            key, values = item.split("=", 1)
            axes.append([f"{key}={v}" for v in _split_values(values)])
        return [(*self.fixed, *combo) for combo in itertools.product(*axes)]


def _split_values(values: str) -> list[str]:
    """``a,b,[c,d]`` -> ``["a", "b", "[c,d]"]`` (commas inside brackets are kept)."""
    out, depth, current = [], 0, ""
    for char in values:
        depth += char in "[{("
        depth -= char in "]})"
        if char == "," and depth == 0:
            out.append(current)
            current = ""
        else:
            current += char
    out.append(current)
    return out


# ------------------------------------------------------------------------------------- scales
#: Seeds per scale (the paper averages three trials; the alpha study asks for five). One at
#: smoke: it checks the pipeline (launch, collect, resume, draw), the fast suite pays for it, and
#: tests/figures/test_figures.py checks the statistics over seeds on synthetic runs.
SEEDS = {"smoke": "0", "quick": "0,1,2", "paper": "0,1,2"}
ALPHA_SEEDS = {"smoke": "0,1", "quick": "0,1,2,3,4", "paper": "0,1,2,3,4"}
#: Real steps of every algorithm of a learning-curve figure (paper: 8e4).
TOTAL = {"smoke": 200, "quick": 2000, "paper": 80000}
#: The paper's preset of each env (conf/experiment/paper_*.yaml).
PAPER_PRESET = {"antx": "paper_antx", "eidos": "paper_eidos10", "eidos100": "paper_eidos100",
                "eidos1000": "paper_eidos1000"}  # fmt: skip
CURVE_ENVS = {"8": "antx", "9": "antx", "10": "eidos", "11": "eidos100", "12": "eidos1000"}
MODEL_BASED = "pets,mbmf,mbpo"


def _ramco_budget(scale: str) -> tuple[str, ...]:
    """RAMCO at ``scale``: ``quick``: 1000 warm-up steps + 5 iterations of C = 2 (2000 steps)."""
    if scale == "smoke":
        return ("experiment=smoke",)
    if scale == "quick":
        return ("trainer.warmup_frames=1000", "trainer.num_iterations=5")
    return ()


#: CPU seconds per real step assumed for a group with no finished run, RAMCO and the
#: model-based baselines, per env. ``quick``: measured at quick scale on 2 cores
#: (AntX RAMCO 0.04-0.06; Eidos-10 RAMCO 0.2-0.5 and PETS / MBMF / MBPO up to 0.6, its planner
#: scoring the reward network, on a loaded machine; Eidos-100 RAMCO 0.10-0.17, PETS 0.35-0.37;
#: Eidos-1000 RAMCO 1.12-1.15: the model and the reward network grow with the state, and the
#: planner steps them 50000 times per real step). ``paper``: AntX from ``paper_antx`` (3.8 s per
#: step in float64, ~3 in float32); Eidos-10 a guess, and 5 times the quick prior
#: for Eidos-100 and -1000 (the paper's planner scores 500 candidates over 10 steps, the
#: default 200 over 5). A group's finished quick runs raise the paper prior where slower.
_CURVE_PRIORS = {
    "antx": {"smoke": 0.05, "quick": 0.1, "paper": 3.0},
    "eidos": {"smoke": 0.05, "quick": 0.3, "paper": 0.5},
    "eidos100": {"smoke": 0.05, "quick": 0.2, "paper": 1.0},
    "eidos1000": {"smoke": 0.05, "quick": 1.2, "paper": 6.0},
}


def curve_prior(env: str, scale: str) -> float:
    """:data:`_CURVE_PRIORS` of ``env`` at ``scale``; an env without its own row has Eidos-10's.

    Examples:
        >>> curve_prior("eidos1000", "quick"), curve_prior("eidos_hazard", "paper")
        (1.2, 0.5)
    """
    return _CURVE_PRIORS.get(env, _CURVE_PRIORS["eidos"])[scale]


def curve_groups(env: str, scale: str) -> list[RunGroup]:
    """Figs 8, 10-12 (and 9): RAMCO with three warm-ups and the six baselines on ``env``."""
    seeds, total = SEEDS[scale], TOTAL[scale]
    ramco = [f"env={env}", *_ramco_budget(scale)]
    if scale == "paper":
        ramco = [f"experiment={PAPER_PRESET[env]}"]
    preset = {"smoke": "experiment=smoke", "quick": "experiment=quick", "paper": None}[scale]
    base = [f"env={env}", f"total_frames={total}"] + ([preset] if preset else [])
    # PPO's TorchRL batch (2048) is more than the quick budget: 500 there (RAMCO's warm-up PPO).
    ppo = ["algo.frames_per_batch=500"] if scale == "quick" else []
    prior = curve_prior(env, scale)
    return [
        RunGroup(f"{env}_ramco", "ramco", tuple(ramco), ("warmup=random,sac,ppo", f"seed={seeds}"),
                 seconds_per_step=prior, steps_per_run=total),
        RunGroup(f"{env}_model_based", "baselines", tuple(base),
                 (f"algo={MODEL_BASED}", f"seed={seeds}"), seconds_per_step=prior,
                 steps_per_run=total),
        RunGroup(f"{env}_off_policy", "baselines", tuple(base), ("algo=sac,ddpg", f"seed={seeds}"),
                 seconds_per_step=0.05, steps_per_run=total),
        RunGroup(f"{env}_ppo", "baselines", (*base, "algo=ppo", *ppo), (f"seed={seeds}",),
                 seconds_per_step=0.01, steps_per_run=total),
    ]  # fmt: skip


#: Envs of Figs 5-7: the paper's two and four gymnasium MuJoCo tasks (``-v5``, installed).
MODEL_ENVS = (
    ("antx", ("env=antx",)),
    ("eidos", ("env=eidos",)),
    ("halfcheetah", ("env=gym", "env.id=HalfCheetah-v5")),
    ("hopper", ("env=gym", "env.id=Hopper-v5")),
    ("walker2d", ("env=gym", "env.id=Walker2d-v5")),
    ("idp", ("env=gym", "env.id=InvertedDoublePendulum-v5")),
)


def model_groups(scale: str, warmups: str) -> list[RunGroup]:
    """Figs 5-7: the model study of each env (``recipes/model_study.py``) for ``warmups``."""
    preset = {"smoke": ("model_study_experiment=smoke",),
              "quick": ("model_study_experiment=quick",), "paper": ()}[scale]  # fmt: skip
    return [
        RunGroup(f"model_{name}", "model_study", (*env, *preset),
                 (f"warmup={warmups}", f"seed={SEEDS[scale]}"), seconds_per_step=0.02,
                 steps_per_run={"smoke": 200, "quick": 5000, "paper": 100000}[scale])
        for name, env in MODEL_ENVS
    ]  # fmt: skip


ALPHAS = "0.05,0.2,0.5,1.0"


def alpha_groups(scale: str) -> list[RunGroup]:
    """The alpha study: alpha x 5 seeds x >= 20 controlled episodes on AntX, Eidos-10, hazard.

    ``quick``: 1000 warm-up steps, 10 iterations of C = 2 (20 controlled episodes), a planner of
    100 candidates x 3 CMA-ES steps (200 x 5 by default), 20 random episodes per run for the
    5th percentile that defines a catastrophe.
    """
    if scale == "smoke":
        budget = ("experiment=smoke", "trainer.baseline_episodes=3")
    elif scale == "quick":
        budget = ("trainer.warmup_frames=1000", "trainer.num_iterations=10",
                  "trainer.baseline_episodes=20", "planner.num_candidates=100",
                  "planner.optim_steps=3")  # fmt: skip
    else:
        budget = ("trainer.num_iterations=10", "trainer.baseline_episodes=20")
    # Priors: quick as measured (hazard Eidos 0.07 s per step, AntX RAMCO 0.04 at the default
    # planner); paper: the learning curves' (the same presets).
    envs = (("antx", "env=antx", 0.05), ("eidos", "env=eidos", 0.1),
            ("eidos_hazard", "env=eidos_hazard", 0.1))  # fmt: skip
    out = []
    for name, env, prior in envs:
        if scale == "paper":
            prior = curve_prior(name, "paper")
        fixed = [env, *budget, "baselines=[random,zero]"]
        if scale == "paper":
            preset = PAPER_PRESET.get(env.split("=")[1], "paper_eidos10")
            fixed = [f"experiment={preset}", env, *budget, "baselines=[random,zero]"]
        out.append(RunGroup(f"alpha_{name}", "ramco", tuple(fixed),
                            (f"planner.alpha={ALPHAS}", f"seed={ALPHA_SEEDS[scale]}"),
                            seconds_per_step=prior, steps_per_run=3000))  # fmt: skip
    return out


def ablation_groups(scale: str) -> list[RunGroup]:
    """Ablations on Eidos-10 and AntX: what the model and what the objective contribute.

    Every run also measures the same planner on the untrained model (``untrained`` baseline,
    ablation a); ``planner.planning_horizon=1`` (b); the fitted model (c) as the grid
    {dropout, ensemble} x {mean, Gaussian CVaR}.
    """
    budget = {"smoke": ("experiment=smoke",), "quick": _ramco_budget("quick"), "paper": ()}[scale]
    out = []
    # Priors: quick as measured (grid: Eidos-10 0.17 s per step, AntX 0.13; H=1 about a
    # third); paper: the learning curves'.
    for name, baselines, prior in (("eidos", "[random,zero,greedy_h1,oracle,untrained]", 0.2),
                                   ("antx", "[random,zero,untrained]", 0.15)):  # fmt: skip
        if scale == "paper":
            prior = curve_prior(name, "paper")
        fixed = (f"env={name}", *budget, f"baselines={baselines}")
        if scale == "paper":
            fixed = (f"experiment={PAPER_PRESET[name]}", *fixed)
        out.append(RunGroup(f"ablation_{name}_grid", "ramco", fixed,
                            ("world_model=default,ensemble",
                             "planner/risk_measure=mean,gaussian_cvar", f"seed={SEEDS[scale]}"),
                            seconds_per_step=prior, steps_per_run=TOTAL[scale]))  # fmt: skip
        out.append(RunGroup(f"ablation_{name}_h1", "ramco", (*fixed, "planner.planning_horizon=1"),
                            (f"seed={SEEDS[scale]}",), seconds_per_step=prior / 3,
                            steps_per_run=TOTAL[scale]))  # fmt: skip
    return out


def plan(figure: str, scale: str) -> list[RunGroup]:
    """The run groups a figure needs at a scale."""
    if figure not in FIGURE_NAMES:
        raise UsageError(f"figure={figure!r}: valid choices are {', '.join(FIGURE_NAMES)}")
    if scale not in SCALES:
        raise UsageError(f"scale={scale!r}: valid choices are {', '.join(SCALES)}")
    if figure in CURVE_ENVS:
        return curve_groups(CURVE_ENVS[figure], scale)
    if figure == "5":
        return model_groups(scale, "random,sac,ppo")
    if figure in ("6", "7"):
        return model_groups(scale, "random")
    if figure == "alpha":
        return alpha_groups(scale)
    return ablation_groups(scale)

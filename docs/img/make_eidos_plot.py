"""Plots Eidos state statistics over time under uniform random actions.

Writes docs/img/eidos_state_stats.png (and prints the numbers behind it). Run from the repo root:
    OPENBLAS_NUM_THREADS=1 .venv/bin/python docs/img/make_eidos_plot.py
"""

import math
from pathlib import Path

import torch
from matplotlib.figure import Figure

from torchrl_ramco.envs.eidos import EidosEnv
from torchrl_ramco.plots import save_figure

BATCH, STEPS, HIDDEN, ACTION_DIM = 128, 100, 512, 10
OUT = Path(__file__).with_name("eidos_state_stats.png")


def linearised_std(d: int, a: int = ACTION_DIM, h: int = HIDDEN) -> float:
    """Fixed point of the linearised per-dim variance recursion (see tests/envs/test_eidos.py)."""
    c1, c1a, c3 = 2 * d / (d + a + h), (a / 3) * 2 / (d + a + h), 2 * h / (h + d)
    return math.sqrt(c3 * c1a / (1 - c1 * c3))


def run(d: int) -> dict[str, torch.Tensor]:
    """Per-step state std per dim, corr(s_t, s_0) per dim and rewards of BATCH episodes."""
    env = EidosEnv(state_dim=d, action_dim=ACTION_DIM, batch_size=(BATCH,), world_seed=0)
    env.set_seed(0)
    g = torch.Generator().manual_seed(0)
    td = env.reset()
    s0 = env.true_state
    stds, corrs, rewards = [s0.std(0)], [torch.ones(d)], []
    for _ in range(STEPS):
        action = torch.rand(BATCH, ACTION_DIM, generator=g) * 2 - 1
        td = env.step(td.set("action", action))["next"]
        s = env.true_state
        stds.append(s.std(0))
        # Per-dim correlation across episodes between s_t and s_0: memory of the initial state.
        zs, z0 = (s - s.mean(0)) / s.std(0), (s0 - s0.mean(0)) / s0.std(0)
        corrs.append((zs * z0).mean(0) * BATCH / (BATCH - 1))
        rewards.append(td["reward"].squeeze(-1))
        td = td.exclude("reward")
    return {"std": torch.stack(stds), "corr": torch.stack(corrs), "reward": torch.stack(rewards)}


def main() -> None:
    """Runs d = 10, 100, 1000 and saves the three-panel figure."""
    fig = Figure(figsize=(13, 3.6), layout="tight")
    axes = fig.subplots(1, 3)
    for d, color in zip((10, 100, 1000), ("C0", "C1", "C2")):
        stats = run(d)
        t = torch.arange(STEPS + 1)
        std = stats["std"]
        axes[0].plot(t, std.mean(1), color=color, label=f"d = {d}")
        lo, hi = std.quantile(0.05, dim=1), std.quantile(0.95, dim=1)
        axes[0].fill_between(t, lo, hi, color=color, alpha=0.2)
        axes[0].axhline(linearised_std(d), color=color, ls="--", lw=0.8)
        axes[1].plot(t, stats["corr"].mean(1), color=color, label=f"d = {d}")
        r = stats["reward"]
        axes[2].plot(t[1:], r.mean(1), color=color, label=f"d = {d}")
        axes[2].fill_between(
            t[1:], r.quantile(0.05, 1), r.quantile(0.95, 1), color=color, alpha=0.2
        )
        print(
            f"d={d:5d}  per-dim std at t=100: mean {std[-1].mean():.3f} "
            f"(5-95% of dims {lo[-1]:.3f}-{hi[-1]:.3f}), linearised {linearised_std(d):.3f}; "
            f"corr(s_t, s_0) at t=5: {stats['corr'][5].mean():+.3f}; "
            f"reward mean {r.mean():+.3f} std {r.std():.3f}"
        )
    axes[0].set(title="per-dim std over episodes (5-95% of dims)", xlabel="step", ylabel="std")
    axes[1].set(title="corr(s_t, s_0), mean over dims", xlabel="step", xlim=(0, 20))
    axes[2].set(title="reward (5-95% of episodes)", xlabel="step", ylabel="r")
    for ax in axes:
        ax.legend(fontsize=8)
    fig.suptitle(
        f"Eidos (world_seed=0, hidden {HIDDEN}, action_dim {ACTION_DIM}) under uniform random "
        f"actions, {BATCH} episodes; dashed: linearised fixed point"
    )
    save_figure(fig, OUT, dpi=110)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()

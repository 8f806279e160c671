"""How often AntX runs flip the ant, and whether the faster gaits flip more (docs/antx.md).

Reads the real transitions D of finished ``recipes/ramco.py env=antx`` runs (their
``checkpoint.pt``: every warm-up and controlled step, in order, 100-step episodes) and reports
per run, for the warm-up episodes and the controlled ones:

* the fraction of episodes that flip (the torso's up axis below horizontal at some step,
  :func:`torchrl_ramco.envs.antx.torso_up` < 0), flipped steps per episode and the first
  flip's step;
* forward metres per step while upright and while flipped;
* the controlled episodes' forward metres per step in the 10 upright steps before their first
  flip against their other upright steps before it (does speed come before a flip?).

Usage::

    .venv/bin/python benchmarks/antx_flips.py outputs/antx_learning/sac_seed0 [...]

Writes ``benchmarks/results/antx_flips.json`` (merged per run folder) and prints a table.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

import torch

from torchrl_ramco.envs.antx import torso_up
from torchrl_ramco.trainers.checkpoint import CHECKPOINT_NAME, load_checkpoint

OUT = Path(__file__).parent / "results" / "antx_flips.json"
EPISODE = 100  # AntX's episode length (every episode of a RAMCO run is full)


def flips_of(observation: torch.Tensor, next_observation: torch.Tensor) -> dict:
    """Statistics of ``(episodes, 100, 29)`` transitions."""
    up = torso_up(next_observation) < 0  # flipped after the step
    was = torso_up(observation) < 0
    dx = next_observation[..., 0] - observation[..., 0]
    any_flip = up.any(-1)
    first = [int(u.nonzero()[0]) if bool(u.any()) else None for u in up]
    pre, before = [], []
    for e, f in enumerate(first):
        for t in range(EPISODE if f is None else f + 1):
            if was[e, t]:
                break
            (pre if f is not None and f - 10 <= t <= f else before).append(float(dx[e, t]))
    return {
        "episodes": int(up.shape[0]),
        "flipped_fraction": float(any_flip.float().mean()),
        "flipped_steps_mean": float(up.sum(-1).float().mean()),
        "first_flip_median": statistics.median([f for f in first if f is not None])
        if any(f is not None for f in first) else None,
        "forward_m_per_step_upright": float(dx[~was].mean()) if bool((~was).any()) else None,
        "forward_m_per_step_flipped": float(dx[was].mean()) if bool(was.any()) else None,
        "forward_m_per_step_10_before_flip": statistics.fmean(pre) if pre else None,
        "forward_m_per_step_other_upright": statistics.fmean(before) if before else None,
        "steps_10_before_flip": len(pre),
        "steps_other_upright": len(before),
    }  # fmt: skip


def analyse(folder: Path) -> dict:
    state = load_checkpoint(folder / CHECKPOINT_NAME)
    data = state["dataset"]  # D: the warm-up's steps, then the controlled episodes'
    total = int(data.shape[0]) - int(data.shape[0]) % EPISODE
    phases = json.loads((folder / "results.json").read_text()).get("phases", [])
    warmup_episodes = total // EPISODE - sum(p == "control" for p in phases)
    obs = data["observation"][:total].reshape(-1, EPISODE, data["observation"].shape[-1])
    nxt = data["next", "observation"][:total].reshape(obs.shape)
    k = warmup_episodes
    return {"warmup": flips_of(obs[:k], nxt[:k]), "control": flips_of(obs[k:], nxt[k:])}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("folders", nargs="+", type=Path)
    args = p.parse_args()
    results = json.loads(OUT.read_text()) if OUT.exists() else {}
    print(
        "| run | phase | episodes | flipped | flipped steps | first flip (median) | m/step upright"
        " | m/step flipped | m/step in the 10 steps before a flip | m/step other upright |"
    )
    print("|---|---|--:|--:|--:|--:|--:|--:|--:|--:|")
    for folder in args.folders:
        row = analyse(folder)
        results[str(folder)] = row
        for phase, r in row.items():
            cells = [r["episodes"], f"{r['flipped_fraction']:.2f}",
                     f"{r['flipped_steps_mean']:.1f}", r["first_flip_median"]] + [
                "" if r[k] is None else f"{r[k]:.3f}"
                for k in ("forward_m_per_step_upright", "forward_m_per_step_flipped",
                          "forward_m_per_step_10_before_flip", "forward_m_per_step_other_upright")
            ]  # fmt: skip
            print(f"| {folder.name} | {phase} | " + " | ".join(map(str, cells)) + " |")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()

"""AntX levers (docs/antx.md): walking data from the true dynamics, then fit-once model variants.

Two steps, each appending JSON lines to ``benchmarks/results/antx_levers.jsonl``:

* ``oracle``: ``B`` parallel episodes of CVaRPlanner on the true dynamics (``AntXOracleEnv``,
  M = 1, alpha = 1), optionally with Gaussian action noise on every real step; saves the
  transitions (``--out``, a ``.pt`` tensordict) for ``fit --walking``.
* ``fit``: fits a DropoutWorldModel (raw or heading frame, any dropout and epochs) on 2e4
  random-action steps, optionally mixed with walking transitions (repeated ``--repeat`` times),
  and runs ``--episodes`` controlled episodes of CVaRPlanner (N = 200, G = 5, H = 5, M = 10) on
  it: return and forward metres per episode. ``--plans H:N:G ...`` runs several planner
  configs (horizon, candidates, CMA-ES generations) on the same model; ``--save`` / ``--load``
  keep a fitted model for later configs.

Usage::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/antx_levers.py oracle --noise 0.3 \\
        --out /tmp/walk_noise.pt
    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/antx_levers.py fit --frame heading \\
        --dropout 0.03 --walking /tmp/walk_noise.pt
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from antx_model_gap import collect, episodes  # noqa: E402

from torchrl_ramco.envs.antx import AntXEnv  # noqa: E402
from torchrl_ramco.envs.oracle import AntXOracleEnv  # noqa: E402
from torchrl_ramco.fitting.fit import fit_world_model  # noqa: E402
from torchrl_ramco.modules.ensemble import GaussianEnsembleWorldModel  # noqa: E402
from torchrl_ramco.modules.planners.cvar import CVaRPlanner  # noqa: E402
from torchrl_ramco.modules.world_model import DropoutWorldModel  # noqa: E402
from torchrl_ramco.objectives import GaussianCVaR  # noqa: E402

OUT = Path(__file__).parent / "results" / "antx_levers.jsonl"


def _write(row: dict) -> None:
    print(json.dumps(row), flush=True)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    with OUT.open("a") as f:
        f.write(json.dumps(row) + "\n")


def oracle(args: argparse.Namespace) -> None:
    env = AntXEnv(batch_size=(args.batch,), num_threads=1, dtype=torch.float64)
    env.set_seed(args.seed)
    model = AntXOracleEnv(AntXEnv(num_threads=1, dtype=torch.float64), num_threads=1)
    gen = torch.Generator().manual_seed(args.seed)
    planner = CVaRPlanner(
        model, planning_horizon=args.horizon, optim_steps=args.optim_steps,
        num_candidates=args.candidates, num_particles=1, risk_measure=GaussianCVaR(1.0),
        discount=1.0, generator=gen,
    )  # fmt: skip
    td = env.reset()
    x0 = td["observation"][:, 0].clone()
    steps: dict[str, list] = {"observation": [], "action": [], "next": [], "reward": []}
    t0 = time.perf_counter()
    for _ in range(args.steps):
        td = planner(td)
        if args.noise > 0:
            noise = args.noise * torch.randn(td["action"].shape, generator=gen, dtype=torch.float64)
            td["action"] = (td["action"] + noise).clamp(-1, 1)
        nxt = env.step(td)["next"]
        for key, value in (("observation", td["observation"]), ("action", td["action"]),
                           ("next", nxt["observation"]), ("reward", nxt["reward"])):  # fmt: skip
            steps[key].append(value)
        td = nxt.select("observation")
    data = TensorDict(
        {"observation": torch.stack(steps["observation"], 1),
         "action": torch.stack(steps["action"], 1),
         ("next", "observation"): torch.stack(steps["next"], 1),
         ("next", "reward"): torch.stack(steps["reward"], 1)},
        batch_size=(args.batch, args.steps),
    )  # fmt: skip
    torch.save(data, args.out)
    _write({
        "step": "oracle", "seed": args.seed, "noise": args.noise, "batch": args.batch,
        "candidates": args.candidates, "optim_steps": args.optim_steps, "horizon": args.horizon,
        "returns": data["next", "reward"].sum((1, 2)).tolist(),
        "forward_m": (td["observation"][:, 0] - x0).tolist(),
        "s_per_step": (time.perf_counter() - t0) / args.steps, "out": args.out,
    })  # fmt: skip


def _plans(specs: list[str]) -> list[tuple[int, int, int]]:
    """``H:N:G`` strings (horizon, candidates, CMA-ES generations) as integer triples."""
    out = []
    for spec in specs:
        parts = spec.split(":")
        if len(parts) != 3 or not all(p.isdigit() and int(p) > 0 for p in parts):
            raise SystemExit(f"--plans: {spec!r} is not H:N:G with three positive integers")
        out.append(tuple(int(p) for p in parts))
    return out


def multi_step_finetune(
    model: DropoutWorldModel, episodes: TensorDict, k: int, epochs: int, lr: float, seed: int
) -> float:
    """Fine-tune ``model`` on its own ``k``-step open-loop predictions of real episodes.

    Windows of ``k`` consecutive steps of ``episodes`` (``(B, T)``, one episode per row); each
    window rolls the model ``k`` steps from its first real state under one dropout mask per
    window (as the planner's particles), and the loss is the mean over the ``k`` steps of the
    squared state error scaled by the normaliser's delta std, summed over the state dims. The
    normaliser is kept. Returns the wall seconds.
    """
    gen = torch.Generator().manual_seed(seed)
    obs = episodes["observation"].to(torch.float32)
    act = episodes["action"].to(torch.float32)
    nxt = episodes["next", "observation"].to(torch.float32)
    b, t = obs.shape[:2]
    starts = torch.stack(torch.meshgrid(torch.arange(b), torch.arange(t - k + 1), indexing="ij"),
                         -1).reshape(-1, 2)  # fmt: skip
    scale = model.normalizer.delta_std.to(torch.float32)
    optimizer = torch.optim.Adam(model.parameters(), lr=lr)
    model.train()
    t0 = time.perf_counter()
    for epoch in range(epochs):
        order = starts[torch.randperm(starts.shape[0], generator=gen)]
        total = 0.0
        for chunk in order.split(256):
            rows, cols = chunk[:, 0], chunk[:, 1]
            state = obs[rows, cols]
            masks = model.sample_masks((chunk.shape[0],), generator=gen)
            loss = 0.0
            for j in range(k):
                state = model(state, act[rows, cols + j], mode="fixed", masks=masks,
                              check_finite=False)  # fmt: skip
                loss = loss + ((state - nxt[rows, cols + j]) / scale).pow(2).sum(-1).mean()
            loss = loss / k
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total += float(loss) * chunk.shape[0]
        print(f"multi-step epoch {epoch + 1}/{epochs}: loss {total / starts.shape[0]:.4f}",
              flush=True)  # fmt: skip
    return time.perf_counter() - t0


def fit(args: argparse.Namespace) -> None:
    plans = _plans(args.plans)
    frame = AntXEnv.heading_frame() if args.frame == "heading" else None
    dropout = tuple(args.dropout) if len(args.dropout) > 1 else args.dropout[0]
    if args.model == "ensemble":  # PETS' ensemble (conf/world_model/ensemble.yaml's network)
        model = GaussianEnsembleWorldModel(29, 8, ensemble_size=5, frame=frame)
        dropout = None
    else:
        model = DropoutWorldModel(
            29, 8, hidden_sizes=tuple(args.hidden), dropout=dropout, frame=frame
        )
    random = collect(args.random_steps, 0) if args.random_steps else None
    if args.load:
        model.load_state_dict(torch.load(args.load, weights_only=True))
        rows, fit_s = None, 0.0
    else:
        parts = [random.reshape(-1).to_tensordict()] if random is not None else []
        for path in args.walking:
            walk = torch.load(path, weights_only=False)
            walk = walk.select("observation", "action", ("next", "observation")).reshape(-1)
            parts += [walk] * args.repeat
        data = torch.cat(parts).to(torch.float32)
        rows = data.shape[0]
        torch.manual_seed(args.seed)
        t0 = time.perf_counter()
        fit_world_model(model, data, epochs=args.epochs, batch_size=256, progress=False,
                        generator=torch.Generator().manual_seed(args.seed))  # fmt: skip
        fit_s = time.perf_counter() - t0
        if args.save:
            torch.save(model.state_dict(), args.save)
    ms_s = 0.0
    if args.multi_step:
        if random is None or args.model != "dropout":
            raise SystemExit("--multi-step needs --random-steps and the dropout model")
        torch.manual_seed(args.seed)
        ms_s = multi_step_finetune(model, random, args.multi_step, args.ms_epochs, args.ms_lr,
                                   args.seed)  # fmt: skip
    for horizon, candidates, generations in plans:
        ep = episodes(model, args.alpha, args.particles, 1, args.episodes, args.seed + 100,
                      n=candidates, g_steps=generations, horizon=horizon)  # fmt: skip
        _write({
            "step": "fit", "seed": args.seed, "model": args.model, "frame": args.frame,
            "dropout": dropout, "hidden": args.hidden if args.model == "dropout" else None,
            "epochs": args.epochs, "random_steps": args.random_steps, "walking": args.walking,
            "repeat": args.repeat, "rows": rows, "alpha": args.alpha, "fit_s": fit_s,
            "loaded": args.load, "horizon": horizon, "candidates": candidates,
            "particles": args.particles, "multi_step": args.multi_step,
            "ms_epochs": args.ms_epochs if args.multi_step else None,
            "ms_lr": args.ms_lr if args.multi_step else None, "ms_s": ms_s,
            "optim_steps": generations, "return_mean": ep["return_mean"],
            "returns": ep["returns"], "forward_m": ep["forward_m"], "s_per_step": ep["s_per_step"],
        })  # fmt: skip


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="step", required=True)
    o = sub.add_parser("oracle", help="walking episodes of the planner on the true dynamics")
    o.add_argument("--batch", type=int, default=4)
    o.add_argument("--candidates", type=int, default=100)
    o.add_argument("--optim-steps", type=int, default=3)
    o.add_argument("--horizon", type=int, default=5)
    o.add_argument("--noise", type=float, default=0.0)
    o.add_argument("--steps", type=int, default=100)
    o.add_argument("--seed", type=int, default=1)
    o.add_argument("--out", required=True)
    f = sub.add_parser("fit", help="fit a model variant once, then controlled episodes")
    f.add_argument("--model", choices=["dropout", "ensemble"], default="dropout")
    f.add_argument("--frame", choices=["raw", "heading"], default="heading")
    f.add_argument("--dropout", type=float, nargs="+", default=[0.1])
    f.add_argument("--hidden", type=int, nargs="+", default=[200, 200], help="dropout model widths")
    f.add_argument("--epochs", type=int, default=50)
    f.add_argument("--random-steps", type=int, default=20000)
    f.add_argument("--walking", nargs="*", default=[])
    f.add_argument("--repeat", type=int, default=1)
    f.add_argument("--alpha", type=float, default=1.0)
    f.add_argument(
        "--particles", type=int, default=10, help="M: imagined trajectories per candidate"
    )
    f.add_argument("--episodes", type=int, default=4)
    f.add_argument("--seed", type=int, default=0)
    f.add_argument("--save", help="write the fitted model's state_dict here")
    f.add_argument(
        "--multi-step",
        type=int,
        default=0,
        help="then fine-tune on K-step open-loop predictions of the random episodes",
    )
    f.add_argument("--ms-epochs", type=int, default=10, help="epochs of the multi-step fine-tune")
    f.add_argument("--ms-lr", type=float, default=1e-4, help="Adam lr of the multi-step fine-tune")
    f.add_argument("--load", help="plan on this saved state_dict instead of fitting")
    f.add_argument(
        "--plans", nargs="+", default=["5:200:5"],
        help="planner configs H:N:G (horizon, candidates, generations), each run on the model",
    )  # fmt: skip
    args = p.parse_args()
    oracle(args) if args.step == "oracle" else fit(args)


if __name__ == "__main__":
    main()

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

from torchrl_ramco.envs.antx import NUM_SUBSTEPS, AntXEnv, torso_up  # noqa: E402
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


class SubstepModel(DropoutWorldModel):
    """A DropoutWorldModel of one ``DT / substeps`` step, applied ``substeps`` times per action.

    Fitted on :func:`collect_substeps` transitions; the planner sees one 0.2 s step (the same
    dropout mask at every substep of a particle).
    """

    def __init__(self, *args, substeps: int, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.substeps = substeps

    def _step(self, observation, action, mode, masks, generator, check_finite=None):
        for _ in range(self.substeps):
            observation, reward = super()._step(
                observation, action, mode, masks, generator, check_finite
            )
        return observation, reward

    def fixed_mask_network(self, masks, fused=None):
        net, k = super().fixed_mask_network(masks, fused), self.substeps

        def repeated(obs, act, rows):
            for _ in range(k):
                obs, reward = net(obs, act, rows)
            return obs, reward

        return repeated


def collect_substeps(num: int, seed: int, substeps: int) -> TensorDict:
    """Random-action AntX data at ``DT / substeps``: the action held, the state read between.

    The same i.i.d. uniform actions as :func:`antx_model_gap.collect`, one row per substep.
    """
    n = max(1, num // 100)
    env = AntXEnv(batch_size=(n,), num_threads=1, dtype=torch.float64)
    env.set_seed(seed)
    g = torch.Generator().manual_seed(seed)
    env.reset()
    obs, act, nxt = [], [], []
    for _ in range(100):
        a = torch.rand(n, 8, generator=g, dtype=torch.float64) * 2 - 1
        env._ctrl[:] = a.numpy()
        for _ in range(substeps):  # 4 x nstep=5 is bit-identical to one nstep=20
            obs.append(env._observe())
            env._batch.step(nstep=NUM_SUBSTEPS // substeps)
            nxt.append(env._observe())
            act.append(a)
        env._obs = env._observe()
    return TensorDict(
        {"observation": torch.cat(obs), "action": torch.cat(act),
         ("next", "observation"): torch.cat(nxt)},
        batch_size=(len(obs) * n,),
    )  # fmt: skip


def fit(args: argparse.Namespace) -> None:
    plans = _plans(args.plans)
    frame = AntXEnv.heading_frame() if args.frame == "heading" else None
    dropout = tuple(args.dropout) if len(args.dropout) > 1 else args.dropout[0]
    if args.model == "ensemble":  # PETS' ensemble (conf/world_model/ensemble.yaml's network)
        model = GaussianEnsembleWorldModel(29, 8, ensemble_size=5, frame=frame)
        dropout = None
    elif args.substeps > 1:
        model = SubstepModel(29, 8, hidden_sizes=tuple(args.hidden), dropout=dropout,
                             frame=frame, substeps=args.substeps)  # fmt: skip
    else:
        model = DropoutWorldModel(
            29, 8, hidden_sizes=tuple(args.hidden), dropout=dropout, frame=frame
        )
    random = None
    if args.substeps > 1 and not args.load:
        if args.walking or args.multi_step or args.noise_beta or args.min_scale < 1:
            raise SystemExit("--substeps takes plain random data only")
        random = collect_substeps(args.random_steps, 0, args.substeps).reshape(1, -1)
    elif args.random_steps and args.upright_only:
        # Random episodes cut at their first flip (the flipping step kept), until random_steps.
        many = collect(5 * args.random_steps, 0, args.noise_beta, args.min_scale, args.scale_switch)
        upright = torso_up(many["observation"]) >= 0
        keep = upright.long().cumprod(-1).bool()  # every state so far upright
        random = many[keep][: args.random_steps].unsqueeze(0)
        if random.shape[1] < args.random_steps:
            raise SystemExit(f"only {random.shape[1]} upright rows in 5x the random steps")
    elif args.random_steps:
        random = collect(args.random_steps, 0, args.noise_beta, args.min_scale, args.scale_switch)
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
                      n=candidates, g_steps=generations, horizon=horizon, sigma=args.sigma,
                      discount=args.discount, ctrl=args.ctrl,
                      solution=args.solution, flip_termination=args.flip_termination,
                      flip_threshold=args.flip_threshold)  # fmt: skip
        _write({
            "step": "fit", "seed": args.seed, "model": args.model, "frame": args.frame,
            "dropout": dropout, "hidden": args.hidden if args.model == "dropout" else None,
            "epochs": args.epochs, "random_steps": args.random_steps, "noise_beta": args.noise_beta,
            "min_scale": args.min_scale, "scale_switch": args.scale_switch,
            "substeps": args.substeps, "upright_only": args.upright_only,
            "walking": args.walking,
            "repeat": args.repeat, "rows": rows, "alpha": args.alpha, "fit_s": fit_s,
            "loaded": args.load, "horizon": horizon, "candidates": candidates,
            "particles": args.particles, "multi_step": args.multi_step,
            "ms_epochs": args.ms_epochs if args.multi_step else None,
            "ms_lr": args.ms_lr if args.multi_step else None, "ms_s": ms_s,
            "optim_steps": generations, "sigma": args.sigma, "discount": args.discount,
            "ctrl": args.ctrl, "solution": args.solution,
            "flip_termination": args.flip_termination, "flip_threshold": args.flip_threshold,
            "return_mean": ep["return_mean"],
            "returns": ep["returns"], "forward_m": ep["forward_m"],
            "flip_steps": ep["flip_steps"], "s_per_step": ep["s_per_step"],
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
    f.add_argument(
        "--min-scale",
        type=float,
        default=1.0,
        help="each random episode's actions scaled by U(min_scale, 1) (1: the plain box)",
    )
    f.add_argument(
        "--upright-only",
        action="store_true",
        help="random episodes cut at their first flip (5x the steps collected)",
    )
    f.add_argument(
        "--substeps",
        type=int,
        default=1,
        help="fit the model at DT / substeps and apply it substeps times per action",
    )
    f.add_argument(
        "--scale-switch",
        type=float,
        default=0.0,
        help="re-draw the action scale at each step with this probability (0: per episode)",
    )
    f.add_argument(
        "--noise-beta",
        type=float,
        default=0.0,
        help="colour of the random actions over time: 0 i.i.d. uniform, 1 pink, 2 red",
    )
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
    f.add_argument("--sigma", type=float, default=None, help="CMA-ES initial step size")
    f.add_argument("--discount", type=float, default=1.0, help="the planner's discount")
    f.add_argument(
        "--flip-termination",
        action="store_true",
        help="imagined particles end when the torso flips (no reward after it)",
    )
    f.add_argument(
        "--flip-threshold",
        type=float,
        default=0.0,
        help="with --flip-termination: end at torso_up below this (0: upside down)",
    )
    f.add_argument("--solution", choices=["mean", "best"], default="mean", help="CMA-ES output")
    f.add_argument(
        "--ctrl", type=float, default=0.5, help="control-cost weight of the planning reward"
    )
    f.add_argument("--load", help="plan on this saved state_dict instead of fitting")
    f.add_argument(
        "--plans", nargs="+", default=["5:200:5"],
        help="planner configs H:N:G (horizon, candidates, generations), each run on the model",
    )  # fmt: skip
    args = p.parse_args()
    oracle(args) if args.step == "oracle" else fit(args)


if __name__ == "__main__":
    main()

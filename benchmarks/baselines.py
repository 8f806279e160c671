"""SAC learner benchmark on AntX: our model-free loop vs the plain TorchRL loop, same run.

The package's SAC (:class:`~torchrl_ramco.warmup.sac.SACWarmup`) at the TorchRL SOTA values of
``conf/algo/sac.yaml`` (hidden [256, 256], batch 256, lr 3e-4, ``frames_per_batch`` 1000,
``utd_ratio`` 1), ``R`` uniformly random frames then ``N`` policy frames on a fresh
``AntXEnv()`` (100-step episodes) per run. Rows (interleaved, order alternating, median of
``--repeats``):

* ``ours``: :class:`~torchrl_ramco.trainers.model_free.ModelFreeTrainer` (the recipe's loop),
  which steps the agent's persistent TorchRL ``Collector`` one real step at a time
  (``WarmupAgent.stream``) and learns ``utd_ratio * frames_per_batch`` gradient steps after
  every ``frames_per_batch`` frames.
* ``collect``: ``SACWarmup.collect(R + N)``, the same agent fed full collector batches of
  ``frames_per_batch`` (RAMCO's warm-up path): the same learner without one-step streaming.
* ``plain``: the minimal loop a TorchRL user writes from ``sota-implementations/sac``: a
  ``torchrl.collectors.Collector(env, actor, frames_per_batch, total_frames=R + N,
  init_random_frames=R)``, a ``TensorDictReplayBuffer(LazyTensorStorage)``, the same networks
  (``ProbabilisticActor`` ``TanhNormal`` behind ``NormalParamExtractor("biased_softplus_1.0",
  scale_lb=0.1)``, twin ``ValueOperator`` critics in ``SACLoss(num_qvalue_nets=2,
  loss_function="l2", delay_qvalue=True)``), ``SoftUpdate(tau)``, one Adam; after every batch
  once ``R`` frames are in: ``int(utd_ratio * frames_per_batch)`` x (sample, loss, backward,
  step, target update).

All three learn from the batch in which the random frames end (TorchRL's ``collected_frames >=
init_random_frames``), so each takes ``utd_ratio * (R + N)`` gradient steps when ``R`` is a
multiple of ``frames_per_batch`` (4000 at the defaults R = 1000, N = 3000).

Per run: ``wall_s`` and ``cpu_s`` (the whole run, construction excluded; CPU: this process's
time on the cores), ``learn_s`` / ``learn_cpu_s`` (from the first burst of gradient steps,
i.e. frame R, to the end: N policy frames and every update), ``random_s`` (the R random
frames), ``update_s`` (inside the bursts only) and ``non_update_s`` (the rest: acting, storing,
bookkeeping). Rates: ``updates_per_s`` = updates / ``learn_s`` (the learner's throughput, the
env steps between bursts included), ``update_only_per_s`` = updates / ``update_s``,
``env_steps_per_s`` = frames / ``non_update_s``. The goal of the issue: ``ours`` costs at most
1.2x ``plain`` (``wall_s`` and ``learn_s`` ratios). The bursts are the same computation in all
three variants (networks, loss, batch size, steps; plain's buffer also holds the collector's
``loc``, ``scale`` and trajectory ids, which costs nothing measurable), so an ``update_s``
ratio away from 1 is machine noise; ``wall_s_common_updates``
is the wall ratio with that noise taken out (plain's wall time plus the variant's extra
``non_update_s``). Medians and the best (shortest) run of each variant are both reported.

The machine may be shared: absolute times are noisy, the interleaved ratios are what to read.
With more busy processes than cores, two torch threads can be several times slower than one
(threads wait on each other while descheduled): compare ``--threads 1``.

Usage::

    python benchmarks/baselines.py              # R=1000, N=3000, writes results/baselines.json
    python benchmarks/baselines.py --quick      # seconds: R=100, N=200, fpb 100, hidden [64, 64]
    python benchmarks/baselines.py --threads 1  # one torch thread
    python benchmarks/baselines.py --profile ours   # cProfile of one run (printed, no JSON)
"""

from __future__ import annotations

import argparse
import cProfile
import os
import platform
import pstats
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import mujoco  # noqa: E402
import tensordict  # noqa: E402
import torch  # noqa: E402
import torchrl  # noqa: E402
import yaml  # noqa: E402
from tensordict.nn import InteractionType, TensorDictModule  # noqa: E402
from tensordict.nn.distributions import NormalParamExtractor  # noqa: E402
from torch import nn  # noqa: E402
from torchrl.collectors import Collector  # noqa: E402
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer  # noqa: E402
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator  # noqa: E402
from torchrl.objectives import SACLoss, SoftUpdate  # noqa: E402

from torchrl_ramco._io import write_json  # noqa: E402
from torchrl_ramco.envs.antx import AntXEnv  # noqa: E402
from torchrl_ramco.trainers.context import RunContext  # noqa: E402
from torchrl_ramco.trainers.model_free import ModelFreeTrainer  # noqa: E402
from torchrl_ramco.trainers.settings import ModelFreeSettings  # noqa: E402
from torchrl_ramco.warmup.sac import SACWarmup  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RESULTS = Path(__file__).parent / "results" / "baselines.json"
SAC_CONF = ROOT / "conf" / "algo" / "sac.yaml"
VARIANTS = ("ours", "collect", "plain")


def sac_defaults() -> dict[str, Any]:
    """The ``algo`` section of ``conf/algo/sac.yaml`` (the recipe's SAC), buffer size aside."""
    algo = dict(yaml.safe_load(SAC_CONF.read_text())["algo"])
    algo.pop("buffer_size")  # "${total_frames}": set per run
    return algo


# ------------------------------------------------------------------------------ timing
class _Clock:
    """Wall and CPU (process) time of a run, split at its first burst of gradient steps.

    The first burst starts at frame R (every variant learns from the batch in which the random
    frames end), so its start splits a run into its random and its learning part; the bursts'
    own time is summed apart. CPU time is what this process got of the cores (less sensitive
    to other jobs than wall time, though threads spinning while descheduled inflate it).
    """

    def __init__(self) -> None:
        self.first: tuple[float, float] | None = None
        self.update_s = 0.0

    @staticmethod
    def now() -> tuple[float, float]:
        return time.perf_counter(), time.process_time()

    def start(self) -> None:
        self.t0 = self.now()

    def stop(self) -> None:
        self.t1 = self.now()

    def burst(self, fn: Callable[[], None]) -> None:
        """Run one burst of gradient steps ``fn()``, timed."""
        t = self.now()
        if self.first is None:
            self.first = t
        fn()
        self.update_s += time.perf_counter() - t[0]

    def wrap_agent(self, agent: SACWarmup) -> None:
        """Time the agent's bursts (``OffPolicyAgent._learn_pending``, called by its schedule)."""
        inner = agent._learn_pending
        # an instance attribute: the agent's own calls go through it
        agent._learn_pending = lambda: self.burst(inner)

    def row(self, frames: int, updates: int) -> dict[str, float]:
        (w0, c0), (w1, c1) = self.t0, self.t1
        fw, fc = self.first if self.first is not None else (w1, c1)
        wall, learn = w1 - w0, w1 - fw
        return {
            "wall_s": wall,
            "cpu_s": c1 - c0,
            "random_s": fw - w0,
            "learn_s": learn,
            "learn_cpu_s": c1 - fc,
            "update_s": self.update_s,
            "non_update_s": wall - self.update_s,
            "frames": frames,
            "updates": updates,
            "updates_per_s": updates / learn if learn else 0.0,
            "update_only_per_s": updates / self.update_s if self.update_s else 0.0,
            "env_steps_per_s": frames / (wall - self.update_s),
        }


# --------------------------------------------------------------------------- our learner
def _agent(env: AntXEnv, cfg: dict[str, Any], seed: int) -> SACWarmup:
    kwargs = {k: v for k, v in cfg.items() if k != "total"}
    return SACWarmup(env, **kwargs, buffer_size=cfg["total"], seed=seed)


def run_ours(cfg: dict[str, Any], seed: int) -> dict[str, float]:
    """``ModelFreeTrainer.train()``: SAC streamed one real step at a time."""
    env = AntXEnv()
    agent = _agent(env, cfg, seed)
    clock = _Clock()
    clock.wrap_agent(agent)
    trainer = ModelFreeTrainer(
        env, agent, ModelFreeSettings(total_frames=cfg["total"], checkpoint_every=None),
        RunContext(algorithm="sac", seed=seed, progress=False),
    )  # fmt: skip
    clock.start()
    summary = trainer.train()
    clock.stop()
    env.close()
    assert summary["real_steps"] == cfg["total"], summary["real_steps"]
    return clock.row(cfg["total"], agent.num_updates)


def run_collect(cfg: dict[str, Any], seed: int) -> dict[str, float]:
    """``SACWarmup.collect(R + N)``: the same agent fed full collector batches."""
    env = AntXEnv()
    agent = _agent(env, cfg, seed)
    clock = _Clock()
    clock.wrap_agent(agent)
    clock.start()
    data = agent.collect(cfg["total"], progress=False)
    clock.stop()
    env.close()
    assert data.numel() == cfg["total"], data.numel()
    return clock.row(cfg["total"], agent.num_updates)


# ------------------------------------------------------------------- the plain TorchRL loop
def run_plain(cfg: dict[str, Any], seed: int) -> dict[str, float]:
    """The minimal loop of ``sota-implementations/sac/sac.py`` on the same networks."""
    torch.manual_seed(seed)
    env = AntXEnv()
    env.set_seed(seed)
    spec = env.action_spec_unbatched
    obs_dim = env.observation_spec_unbatched["observation"].shape[-1]
    act_dim = spec.shape[-1]
    hidden = cfg["hidden_sizes"]
    actor_net = nn.Sequential(
        MLP(obs_dim, 2 * act_dim, num_cells=hidden, activation_class=nn.ReLU),
        NormalParamExtractor(scale_mapping="biased_softplus_1.0", scale_lb=0.1),
    )
    actor = ProbabilisticActor(
        TensorDictModule(actor_net, in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        spec=spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": spec.space.low, "high": spec.space.high, "tanh_loc": False},
        default_interaction_type=InteractionType.RANDOM,
        return_log_prob=False,
    )
    qvalue = ValueOperator(
        MLP(obs_dim + act_dim, 1, num_cells=hidden, activation_class=nn.ReLU),
        in_keys=["action", "observation"],
    )
    loss_module = SACLoss(
        actor, qvalue, num_qvalue_nets=2, loss_function="l2", alpha_init=cfg["alpha_init"],
        action_spec=spec, delay_actor=False, delay_qvalue=True,
    )  # fmt: skip
    loss_module.make_value_estimator(gamma=cfg["gamma"])
    target_updater = SoftUpdate(loss_module, tau=cfg["tau"])
    params = [
        *loss_module.actor_network_params.values(True, True),
        *loss_module.qvalue_network_params.values(True, True),
        loss_module.log_alpha,
    ]
    optimizer = torch.optim.Adam(params, lr=cfg["lr"])
    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(cfg["total"]), batch_size=cfg["batch_size"]
    )
    collector = Collector(
        env,
        actor,
        frames_per_batch=cfg["frames_per_batch"],
        total_frames=cfg["total"],
        init_random_frames=cfg["init_random_frames"],
        auto_register_policy_transforms=False,  # as the agents' collectors (no FutureWarning)
    )
    steps = int(cfg["utd_ratio"] * cfg["frames_per_batch"])

    def burst() -> None:
        for _ in range(steps):
            loss_td = loss_module(buffer.sample())
            loss = loss_td["loss_actor"] + loss_td["loss_qvalue"] + loss_td["loss_alpha"]
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            target_updater.step()

    clock = _Clock()
    updates = collected = 0
    clock.start()
    for data in collector:
        collected += data.numel()
        buffer.extend(data.reshape(-1))
        if collected >= cfg["init_random_frames"]:
            clock.burst(burst)
            updates += steps
    clock.stop()
    collector.shutdown()
    assert collected == cfg["total"], collected
    return clock.row(collected, updates)


RUNNERS: dict[str, Callable[[dict[str, Any], int], dict[str, float]]] = {
    "ours": run_ours,
    "collect": run_collect,
    "plain": run_plain,
}


# -------------------------------------------------------------------------------- report
_COLUMNS = (
    ("wall_s", "wall s", ".1f"),
    ("cpu_s", "CPU s", ".1f"),
    ("random_s", "random s", ".2f"),
    ("learn_s", "learn s", ".1f"),
    ("update_s", "in updates s", ".1f"),
    ("non_update_s", "acting s", ".1f"),
    ("updates", "updates", "d"),
    ("updates_per_s", "updates/s", ".1f"),
    ("update_only_per_s", "updates/s (bursts)", ".1f"),
    ("env_steps_per_s", "env steps/s (acting)", ".0f"),
)


def _table(median: dict[str, dict[str, float]]) -> str:
    head = "| variant | " + " | ".join(title for _, title, _ in _COLUMNS) + " |"
    rows = [head, "|" + "---|" * (len(_COLUMNS) + 1)]
    for name, row in median.items():
        cells = [format(int(row[k]) if f == "d" else row[k], f) for k, _, f in _COLUMNS]
        rows.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def _ratios(median: dict[str, dict[str, float]], name: str) -> dict[str, float]:
    keys = ("wall_s", "cpu_s", "learn_s", "learn_cpu_s", "update_s", "non_update_s",
            "updates_per_s", "env_steps_per_s")  # fmt: skip
    mine, plain = median[name], median["plain"]
    out = {k: mine[k] / plain[k] for k in keys}
    # The bursts are the same computation in every variant (same networks, loss, batch and
    # steps), so their time differs only by machine noise; plain's wall time plus the extra
    # time spent outside them is the variant's cost with that noise taken out.
    extra = mine["non_update_s"] - plain["non_update_s"]
    out["wall_s_common_updates"] = (plain["wall_s"] + extra) / plain["wall_s"]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=2, help="torch threads")
    parser.add_argument("--quick", action="store_true", help="seconds-long setting")
    parser.add_argument("--random-frames", type=int, default=None, help="R (default 1000)")
    parser.add_argument("--learn-frames", type=int, default=None, help="N (default 3000)")
    parser.add_argument("--repeats", type=int, default=None, help="runs of each variant")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--variants", nargs="+", choices=VARIANTS, default=list(VARIANTS))
    parser.add_argument(
        "--profile", choices=VARIANTS, default=None, help="cProfile one run of it; no JSON"
    )
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    cfg = sac_defaults()
    if args.quick:
        cfg.update(frames_per_batch=100, hidden_sizes=[64, 64])
    r = args.random_frames if args.random_frames is not None else (100 if args.quick else 1000)
    n = args.learn_frames if args.learn_frames is not None else (200 if args.quick else 3000)
    cfg.update(init_random_frames=r, total=r + n)
    repeats = args.repeats or (1 if args.quick else 2)
    sac_kwargs = {k: v for k, v in cfg.items() if k != "total"}
    print(f"SAC on AntX: R={r} random + N={n} learning frames, {args.threads} threads")
    print(f"SACWarmup kwargs: {sac_kwargs}")

    if args.profile:
        profiler = cProfile.Profile()
        profiler.enable()
        row = RUNNERS[args.profile](cfg, args.seed)
        profiler.disable()
        print(row)
        pstats.Stats(profiler).sort_stats("cumulative").print_stats(40)
        return

    load_before = os.getloadavg()[0]
    runs: dict[str, list[dict[str, float]]] = {v: [] for v in args.variants}
    t_all = time.perf_counter()
    for rep in range(repeats):
        order = args.variants if rep % 2 == 0 else args.variants[::-1]
        for name in order:  # interleaved: machine load hits all variants alike
            row = RUNNERS[name](cfg, args.seed + rep)
            runs[name].append(row)
            print(
                f"  repeat {rep} {name:8s} wall {row['wall_s']:6.1f} s, learn "
                f"{row['learn_s']:6.1f} s, {row['updates']} updates, load "
                f"{os.getloadavg()[0]:.2f}",
                flush=True,
            )
    total_s = time.perf_counter() - t_all
    median = {
        name: {k: statistics.median(r[k] for r in rows) for k in rows[0]}
        for name, rows in runs.items()
    }
    # the least disturbed run of each variant (the shortest), as benchmarks/envs.py keeps the best
    best = {name: min(rows, key=lambda r: r["wall_s"]) for name, rows in runs.items()}
    ratios: dict[str, dict[str, dict[str, float]]] = {"median": {}, "best": {}}
    for label, summary in (("median", median), ("best", best)):
        print(f"\n{label} of {repeats} runs")
        print(_table(summary))
        if "plain" not in summary:
            continue
        for name in summary:
            if name != "plain":
                q = ratios[label][f"{name}_over_plain"] = _ratios(summary, name)
                print(
                    f"{name}/plain: wall {q['wall_s']:.2f}x (CPU {q['cpu_s']:.2f}x), learn "
                    f"{q['learn_s']:.2f}x (CPU {q['learn_cpu_s']:.2f}x), "
                    f"in updates {q['update_s']:.2f}x, updates/s {q['updates_per_s']:.2f}x, "
                    f"env steps/s {q['env_steps_per_s']:.2f}x; wall with plain's update time "
                    f"{q['wall_s_common_updates']:.2f}x"
                )
    load_after = os.getloadavg()[0]
    print(f"load average (1 min) {load_before:.2f} -> {load_after:.2f}; total {total_s:.0f} s")

    record = {
        "config": {
            "env": "AntXEnv() (100-step episodes)",
            "R_random_frames": r,
            "N_learning_frames": n,
            "sac": sac_kwargs,
            "buffer_size": cfg["total"],
            "seed": args.seed,
            "quick": args.quick,
        },
        "threads": args.threads,
        "repeats": repeats,
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "cpus": len(os.sched_getaffinity(0)),
            "loadavg_before_after": [load_before, load_after],
        },
        "versions": {
            "torch": torch.__version__,
            "torchrl": torchrl.__version__,
            "tensordict": tensordict.__version__,
            "mujoco": mujoco.__version__,
        },
        "total_s": total_s,
        "median": median,
        "best": best,
        "ratios": ratios,
        "goal": "ours learn_s / plain learn_s <= 1.2",
        "runs": runs,
    }
    write_json(args.out, record)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

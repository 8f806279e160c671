"""One command per figure of the paper: launch its runs, skip the finished ones, draw it.

    python recipes/reproduce.py figure=10 scale=quick          # Eidos-10 learning curves, 2 cores
    python recipes/reproduce.py figure=alpha scale=quick       # the risk study (beyond the paper)
    python recipes/reproduce.py figure=8 scale=paper launcher=slurm hydra.launcher.partition=gpu
    python recipes/reproduce.py figure=10 scale=quick dry_run=true   # the plan and the commands

``figure`` is one of :data:`FIGURE_NAMES` (the paper's Figs 5-12, ``alpha``, ``ablation``),
``scale`` one of :data:`SCALES`: ``smoke`` (seconds; the fast tests run it), ``quick`` (each figure
within 2 hours on 2 CPU cores, the Eidos-10 ones within 1 hour) and ``paper`` (the paper's budgets;
the compute estimate is printed first). Every run is a job of a Hydra multirun of
``recipes/ramco.py``, ``recipes/baselines.py`` or ``recipes/model_study.py`` (the joblib launcher
here, ``launcher=slurm`` for the submitit SLURM launcher, ``launcher=submitit_local`` for the same
code path on this machine, ``launcher=basic`` for Hydra's own: the jobs one after the other in the
multirun's process, no worker to start), in ``<root>/<scale>/<group>/<overrides>``. A job whose
folder holds a ``results.json`` is finished and is not launched again; every other job is launched
with ``resume=true``, so an interrupted one continues from its last checkpoint. Then the figure is
drawn from the run folders (``torchrl_ramco.figures.FIGURES``, which reads only ``results.json`` and
``episodes.csv``; ``recipes/figures.py`` draws the same from any folders) into
``<root>/<scale>/figures/``: ``fig<figure>.png``, ``.csv`` and ``.md``.

Arguments (``key=value``): ``figure``, ``scale``, ``root`` (default ``reproduce``), ``launcher``
(``local``, ``basic``, ``submitit_local``, ``slurm``), ``jobs`` (parallel local jobs, default 2),
``dry_run`` (print the plan and the commands only), ``draw`` (``false``: runs only), ``only``
(comma-separated group names: launch only those, e.g. ``only=alpha_eidos_hazard``; while other
groups of the figure are unfinished, their part is drawn as ``fig<figure>_<groups>``); any other
``hydra.*`` or config override is passed to every job (e.g. ``world_model.dtype=float64``, which
then also names a separate set of run folders).
"""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from omegaconf import OmegaConf

from torchrl_ramco_recipes.reproduce_plans import (  # noqa: F401 (re-exported)
    FIGURE_NAMES,
    SCALES,
    RunGroup,
    UsageError,
    _split_values,
    plan,
)

REPO = Path(__file__).resolve().parent.parent
#: Overrides that never name a run folder (Hydra's ``exclude_keys`` in conf/common.yaml).
_UNNAMED = ("resume", "overwrite", "progress")


# ------------------------------------------------------------------------------ run folders
def named(overrides: Iterable[str]) -> frozenset[str]:
    """The overrides that name a job's folder (those of :data:`_UNNAMED` and ``hydra.*`` do not)."""
    out = set()
    for item in overrides:
        key = str(item).split("=", 1)[0].lstrip("+~")
        if key not in _UNNAMED and not key.startswith("hydra"):
            out.add(str(item))
    return frozenset(out)


def scan(sweep_dir: Path) -> dict[frozenset[str], tuple[Path, bool]]:
    """The job folders under a group's sweep folder: ``{named overrides: (folder, finished)}``.

    A job is finished when its folder holds ``results.json`` (written only at a run's end).
    """
    out: dict[frozenset[str], tuple[Path, bool]] = {}
    if not sweep_dir.is_dir():
        return out
    for path in sorted(sweep_dir.glob("*/.hydra/overrides.yaml")):
        folder = path.parent.parent
        key = named(OmegaConf.to_container(OmegaConf.load(path)))
        finished = (folder / "results.json").is_file()
        if key not in out or finished:
            out[key] = (folder, finished)
    return out


@dataclass
class GroupState:
    """Where a group stands: its finished run folders and its pending jobs."""

    group: RunGroup
    sweep_dir: Path
    finished: list[Path]
    pending: list[tuple[str, ...]]
    started: list[Path]  # pending jobs with a folder (interrupted): resumed
    finished_jobs: list[tuple[str, ...]] = field(default_factory=list)  # of ``finished``


def group_state(group: RunGroup, root: Path, scale: str, extra: Sequence[str]) -> GroupState:
    """Finished and pending jobs of ``group`` (``extra``: user overrides every job gets)."""
    sweep_dir = root / scale / group.name
    found = scan(sweep_dir)
    finished, pending, started, finished_jobs = [], [], [], []
    for job in group.jobs():
        key = named((*job, *extra))
        folder, done = found.get(key, (None, False))
        if done:
            finished.append(folder)
            finished_jobs.append(job)
        else:
            pending.append(job)
            if folder is not None:
                started.append(folder)
    return GroupState(group, sweep_dir, finished, pending, started, finished_jobs)


def configuration(job: Sequence[str]) -> tuple[str, ...]:
    """A job's overrides but its seed: what its seeds share (one multirun, one wall time)."""
    return tuple(o for o in job if not o.startswith("seed="))


def launch_commands(
    state: GroupState, launcher: str, jobs: int, extra: Sequence[str]
) -> list[list[str]]:
    """The multirun command lines of a group's pending jobs (none when all are finished).

    All jobs pending: the group's own sweep, one multirun. Some finished: one multirun per
    combination of the non-seed values that still has pending seeds, over those seeds.
    """
    group = state.group
    if not state.pending:
        return []
    script = str(REPO / "recipes" / f"{group.recipe}.py")
    common = [
        f"hydra.sweep.dir={state.sweep_dir}",
        f"hydra/launcher={launcher}",
        "resume=true",
        "progress=false",
    ]
    if launcher == "local":
        common.append(f"hydra.launcher.n_jobs={jobs}")
    if len(state.pending) == len(group.jobs()):
        return [[sys.executable, script, "-m", *group.fixed, *group.sweep, *common, *extra]]
    by_rest: dict[tuple[str, ...], list[str]] = {}
    for job in state.pending:
        rest = configuration(job)
        seed = [o.split("=", 1)[1] for o in job if o.startswith("seed=")]
        by_rest.setdefault(rest, []).extend(seed)
    commands = []
    for rest, seeds in by_rest.items():
        sweep = [f"seed={','.join(seeds)}"] if seeds else []
        commands.append([sys.executable, script, "-m", *rest, *sweep, *common, *extra])
    return commands


# ------------------------------------------------------------------------------- estimates
def measured_seconds_per_step(folders: Iterable[Path]) -> float | None:
    """Wall seconds per real step over finished runs (``results.json``), or ``None``."""
    wall, steps = 0.0, 0
    for folder in folders:
        result = json.loads((folder / "results.json").read_text())
        wall += float(result["wall_s"])
        steps += int(result["real_steps"])
    return wall / steps if steps else None


def estimate(
    states: Sequence[GroupState],
    scale: str,
    root: Path,
    quick: Sequence[RunGroup] = (),
) -> list[dict]:
    """CPU-hour estimate of every group's pending jobs.

    Seconds per real step: measured on this group's finished runs; else, at ``paper`` scale, the
    larger of the group's prior and the same group's finished ``quick`` runs (``quick``: that
    figure's quick groups; a lower bound, since the paper's nets and planners are bigger: AntX
    plans at 0.09 s per step at ``quick`` and 3.8 s in ``paper_antx``); else the prior. Real
    steps per job: the group's ``steps_per_run``. A measured group counts each pending job at the
    mean wall time of its own configuration's finished seeds where there are some (PETS runs 5
    times slower than MBMF in the same group; a PPO warm-up adds its update steps), else at the
    group's rate.
    """
    quick_by_name = {g.name: g for g in quick}
    rows = []
    for state in states:
        group = state.group
        rate = measured_seconds_per_step(state.finished)
        source = "measured"
        if rate is None and scale == "paper" and group.name in quick_by_name:
            done = group_state(quick_by_name[group.name], root, "quick", ()).finished
            lower = measured_seconds_per_step(done)
            if lower is not None and lower > group.seconds_per_step:
                rate, source = lower, "quick runs (lower bound)"
            elif lower is not None:
                rate, source = group.seconds_per_step, f"prior (quick runs: {lower:.3g})"
        if rate is None:
            rate, source = group.seconds_per_step, "prior"
        per_run = group.steps_per_run * rate
        seconds = [per_run] * len(state.pending)
        if source == "measured" and state.pending:
            walls = _configuration_seconds(state)
            seconds = [walls.get(configuration(job), per_run) for job in state.pending]
            rate = sum(seconds) / (len(seconds) * group.steps_per_run)
        hours = sum(seconds) / 3600
        rows.append({"group": group.name, "jobs": len(group.jobs()),
                     "finished": len(state.finished), "pending": len(state.pending),
                     "s_per_step": rate, "source": source, "cpu_hours": hours})  # fmt: skip
    return rows


def _configuration_seconds(state: GroupState) -> dict[tuple[str, ...], float]:
    """Mean wall seconds of the finished seeds of each configuration with some."""
    walls: dict[tuple[str, ...], list[float]] = {}
    for folder, job in zip(state.finished, state.finished_jobs):
        result = json.loads((folder / "results.json").read_text())
        walls.setdefault(configuration(job), []).append(float(result["wall_s"]))
    return {config: sum(w) / len(w) for config, w in walls.items()}


def format_estimate(rows: Sequence[dict], jobs: int) -> str:
    """The estimate as a table, with the wall time at ``jobs`` parallel jobs."""
    lines = ["| group | jobs | finished | pending | s / real step | from | CPU hours |",
             "|---|--:|--:|--:|--:|---|--:|"]  # fmt: skip
    for r in rows:
        lines.append(f"| {r['group']} | {r['jobs']} | {r['finished']} | {r['pending']} | "
                     f"{r['s_per_step']:.3g} | {r['source']} | {r['cpu_hours']:.2f} |")  # fmt: skip
    total = sum(r["cpu_hours"] for r in rows)
    lines.append(f"\ntotal: {total:.2f} CPU hours, about {total / max(jobs, 1):.2f} h of wall "
                 f"time at {jobs} parallel jobs")  # fmt: skip
    return "\n".join(lines)


# -------------------------------------------------------------------------------------- main
def parse(argv: Sequence[str]) -> tuple[dict[str, str], list[str]]:
    """``key=value`` arguments: this command's own, and the overrides passed to every job."""
    own = {"figure": None, "scale": "quick", "root": "reproduce", "launcher": "local",
           "jobs": "2", "dry_run": "false", "draw": "true", "only": ""}  # fmt: skip
    extra = []
    for arg in argv:
        if "=" not in arg:
            raise UsageError(f"{arg!r}: arguments are key=value (figure=10 scale=quick)")
        key, value = arg.split("=", 1)
        if key in own:
            own[key] = value
        else:
            extra.append(arg)
    if own["figure"] is None:
        raise UsageError(f"figure=... is required: one of {', '.join(FIGURE_NAMES)}")
    if own["launcher"] not in ("local", "basic", "submitit_local", "slurm"):
        raise UsageError(f"launcher={own['launcher']!r}: local, basic, submitit_local or slurm")
    if not own["jobs"].isdigit() or int(own["jobs"]) < 1:
        raise UsageError(f"jobs={own['jobs']!r}: a positive integer")
    for key in ("dry_run", "draw"):
        if own[key] not in ("true", "false"):
            raise UsageError(f"{key}={own[key]!r}: true or false")
    return own, extra


def run(argv: Sequence[str]) -> int:
    """The command; returns the exit status."""
    try:
        own, extra = parse(argv)
        groups = every_group = plan(own["figure"], own["scale"])
        if own["only"]:
            names = own["only"].split(",")
            unknown = sorted(set(names) - {g.name for g in groups})
            if unknown:
                raise UsageError(
                    f"only={own['only']}: {unknown} not among this figure's groups "
                    f"{[g.name for g in groups]}"
                )
            groups = [g for g in groups if g.name in names]
    except UsageError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    figure, scale, root = own["figure"], own["scale"], Path(own["root"]).resolve()
    jobs, dry = int(own["jobs"]), own["dry_run"] == "true"
    states = [group_state(g, root, scale, extra) for g in groups]
    print(f"figure {figure} at scale {scale}: {sum(len(g.jobs()) for g in groups)} runs in "
          f"{root / scale}")  # fmt: skip
    quick = plan(figure, "quick") if scale == "paper" else ()
    print(format_estimate(estimate(states, scale, root, quick), jobs))
    env = {**os.environ, "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS", "1")}
    failed = []
    for state in states:
        commands = launch_commands(state, own["launcher"], jobs, extra)
        if not commands:
            print(f"{state.group.name}: all {len(state.finished)} runs finished, none launched")
            continue
        resumed = f", {len(state.started)} resumed" if state.started else ""
        print(f"{state.group.name}: {len(state.pending)} runs to launch{resumed}")
        for command in commands:
            print("  " + shlex.join(command[1:]))
            if dry:
                continue
            t0 = time.perf_counter()
            code = subprocess.call(command, cwd=REPO, env=env)
            print(f"  -> exit {code} after {time.perf_counter() - t0:.0f} s")
            if code != 0:
                failed.append(state.group.name)
    if dry:
        return 0
    if failed:
        print(f"error: runs of {sorted(set(failed))} failed; rerun the same command to resume "
              "them (finished runs are kept)", file=sys.stderr)  # fmt: skip
        return 1
    if own["draw"] == "false":
        return 0
    states = [group_state(g, root, scale, extra) for g in every_group]
    return draw(figure, scale, root, states, [g.name for g in groups] if own["only"] else None)


def drawing_plan(
    figure: str, states: Sequence[GroupState], only: Sequence[str] | None = None
) -> tuple[list[Path], str]:
    """The run folders to draw and the file stem: the whole figure, or ``only``'s part of it.

    The figure (stem ``fig<F>``) is drawn when every group of it is finished. With ``only``
    and other groups still pending, the named groups' runs are drawn under their own stem
    (``fig<F>_<group>+<group>``), so a partial launch never overwrites the whole figure.

    Raises:
        UsageError: some runs of the groups to draw are not finished.
    """
    if only is not None and any(s.pending for s in states if s.group.name not in only):
        chosen = [s for s in states if s.group.name in only]
        stem = f"fig{figure}_" + "+".join(s.group.name for s in chosen)
    else:
        chosen, stem = list(states), f"fig{figure}"
    missing = sum(len(s.pending) for s in chosen)
    if missing:
        raise UsageError(f"{missing} runs are not finished; not drawing")
    return [f for s in chosen for f in s.finished], stem


def draw(
    figure: str,
    scale: str,
    root: Path,
    states: Sequence[GroupState],
    only: Sequence[str] | None = None,
) -> int:
    """Draws the figure from the finished runs into ``<root>/<scale>/figures`` (see
    :func:`drawing_plan` for what ``only`` draws)."""
    import logging

    from torchrl_ramco.figures import FIGURES, figure_function

    logging.getLogger("matplotlib.font_manager").setLevel(logging.ERROR)  # missing-font noise

    try:
        folders, stem = drawing_plan(figure, states, only)
    except UsageError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    if stem != f"fig{figure}":
        rest = sorted({s.group.name for s in states} - set(only or ()))
        print(f"drawing only {', '.join(only or ())} as {stem} (the whole figure also needs "
              f"{', '.join(rest)})")  # fmt: skip
    out_dir = root / scale / "figures"
    title = {"8": "AntX", "9": "AntX", "10": "Eidos-10", "11": "Eidos-100",
             "12": "Eidos-1000"}.get(figure)  # fmt: skip
    options = {"stem": stem}
    if title:
        options["title"] = f"Fig. {figure}: {title}, {scale} scale"
    paths = figure_function(FIGURES[figure])(folders, out_dir, **options)
    md = Path(paths["md"]).read_text()
    print(md)
    for kind, path in paths.items():
        print(f"{kind}: {path}")
    return 0


def main() -> None:
    """Entry point: ``python recipes/reproduce.py figure=F scale=S [key=value ...]``."""
    sys.exit(run(sys.argv[1:]))


if __name__ == "__main__":
    main()

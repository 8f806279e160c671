"""Run folders in: what every figure of the package reads, and how it names and groups runs.

A run folder is any folder holding a ``results.json`` (``docs/architecture.md``, "Results
format"); the figure code reads nothing else of it but its ``episodes.csv``.
:func:`find_run_dirs` finds them under any folders (a Hydra multirun, a ``reproduce/`` tree,
copies gathered by hand), :func:`load_run` reads one into a :class:`Run`, which names what a
figure groups by: its display :attr:`Run.label` (``"RAMCO (ppo)"``, ``"PETS"``), its
:attr:`Run.env_label` (``"Eidos-100"``) and its seed. :func:`label_color` gives a label the
same colour in every figure. What a figure writes (its PNG, CSV and markdown table) is in
:mod:`torchrl_ramco.figures.output`.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

from torchrl_ramco.results.rows import TRAINING_PHASES, read_episodes_csv

__all__ = [
    "LABEL_ORDER",
    "Run",
    "count_text",
    "env_label",
    "find_run_dirs",
    "group_runs",
    "hazard_of",
    "label_color",
    "label_key",
    "load_run",
    "load_runs",
    "per_seed",
    "run_label",
    "seed_key",
    "seeds_text",
    "warmup_end",
]

#: Display order of the paper's algorithms (Figs 8-12); other labels follow, sorted.
LABEL_ORDER = (
    "RAMCO (random)",
    "RAMCO (sac)",
    "RAMCO (ppo)",
    "RAMCO",
    "PETS",
    "MBMF",
    "MBPO",
    "PPO",
    "DDPG",
    "SAC",
)


def run_label(results: Mapping[str, Any]) -> str:
    """The display label of a run: ``"RAMCO (<warm-up>)"`` for RAMCO, else the algorithm.

    Examples:
        >>> run_label({"algorithm": "ramco", "details": {"warmup": "ppo"}})
        'RAMCO (ppo)'
        >>> run_label({"algorithm": "pets", "details": {"warmup": "random"}})
        'PETS'
    """
    algorithm = str(results["algorithm"])
    warmup = results.get("details", {}).get("warmup")
    if algorithm == "ramco" and warmup:
        return f"RAMCO ({warmup})"
    return algorithm.upper()


def env_label(results: Mapping[str, Any]) -> str:
    """The env a run is shown under: ``details["env_label"]``, else ``results["env"]``.

    (``results["env"]`` is the env's registry name, the same ``"eidos"`` for Eidos-10, -100
    and -1000; the recipe writes the label that tells them apart.)

    Examples:
        >>> env_label({"env": "eidos", "details": {"env_label": "Eidos-100"}})
        'Eidos-100'
        >>> env_label({"env": "antx", "details": {}}), env_label({"env": None, "details": {}})
        ('antx', 'unknown env')
    """
    label = results.get("details", {}).get("env_label") or results.get("env")
    return str(label) if label else "unknown env"


def label_key(label: str) -> tuple[int, str]:
    """Sort key: :data:`LABEL_ORDER` first, then the rest alphabetically."""
    order = LABEL_ORDER.index(label) if label in LABEL_ORDER else len(LABEL_ORDER)
    return order, label


# tab10 without its grey (the baseline controllers are drawn in greys and black), then tab20b.
_PALETTE = (
    "#1f77b4",
    "#ff7f0e",
    "#2ca02c",
    "#d62728",
    "#9467bd",
    "#8c564b",
    "#e377c2",
    "#bcbd22",
    "#17becf",
    "#393b79",
    "#637939",
    "#8c6d31",
    "#843c39",
    "#7b4173",
)


def label_color(label: str, others: Sequence[str] = ()) -> str:
    """The colour of a display label: fixed for :data:`LABEL_ORDER`, so figures agree.

    Args:
        label: the label.
        others: every label of the figure outside :data:`LABEL_ORDER`, in order (they take the
            palette's colours after the paper's algorithms).

    Examples:
        >>> label_color("RAMCO (random)"), label_color("X", others=["X"])
        ('#1f77b4', '#637939')
    """
    if label in LABEL_ORDER:
        return _PALETTE[LABEL_ORDER.index(label) % len(_PALETTE)]
    k = list(others).index(label) if label in others else 0
    return _PALETTE[(len(LABEL_ORDER) + k) % len(_PALETTE)]


def warmup_end(rows: Iterable[Mapping[str, Any]]) -> int | None:
    """Real steps at the end of the last ``warmup`` episode; ``None`` when there is none.

    Examples:
        >>> warmup_end([{"phase": "warmup", "real_steps_end": 100},
        ...             {"phase": "control", "real_steps_end": 200}])
        100
    """
    ends = [int(r["real_steps_end"]) for r in rows if r["phase"] == "warmup"]
    return max(ends) if ends else None


@dataclass(frozen=True, eq=False)
class Run:
    """One run folder, read: its ``results.json`` and its ``episodes.csv`` rows.

    Attributes:
        path: the run folder.
        results: ``results.json``.
        rows: ``episodes.csv`` as :func:`~torchrl_ramco.results.rows.read_episodes_csv`
            reads it (every phase, in order; ``hazard_steps`` where the file has it).
    """

    path: Path
    results: Mapping[str, Any]
    rows: list[dict[str, Any]] = field(repr=False)

    @property
    def algorithm(self) -> str:
        """``results["algorithm"]``."""
        return str(self.results["algorithm"])

    @property
    def details(self) -> Mapping[str, Any]:
        """``results["details"]`` (an empty mapping where absent)."""
        return self.results.get("details") or {}

    @property
    def label(self) -> str:
        """:func:`run_label`."""
        return run_label(self.results)

    @property
    def env_label(self) -> str:
        """:func:`env_label`."""
        return env_label(self.results)

    @property
    def seed(self) -> int | None:
        """``results["seed"]``."""
        seed = self.results.get("seed")
        return None if seed is None else int(seed)

    @property
    def is_ramco(self) -> bool:
        """Whether the run is RAMCO's (``algorithm == "ramco"``)."""
        return self.algorithm == "ramco"

    @cached_property
    def training(self) -> list[dict[str, Any]]:
        """The training rows (phases ``warmup``, ``control``, ``update``, ``train``)."""
        return [r for r in self.rows if r["phase"] in TRAINING_PHASES]

    @cached_property
    def warmup_end(self) -> int | None:
        """:func:`warmup_end` of the rows."""
        return warmup_end(self.rows)

    def phase_rows(self, phase: str) -> list[dict[str, Any]]:
        """The rows of one phase, in order."""
        return [r for r in self.rows if r["phase"] == phase]

    def eval_returns(self) -> dict[str, list[float]]:
        """``{controller: returns}`` of the ``eval`` rows, by ``algorithm``, first-seen order.

        The run's own deterministic evaluations (``algorithm`` = the run's) are left out: only
        the baseline controllers (``random``, ``zero``, ``greedy_h1``, ``oracle``,
        ``untrained``) remain.
        """
        out: dict[str, list[float]] = {}
        for row in self.rows:
            if row["phase"] == "eval" and row["algorithm"] != self.algorithm:
                out.setdefault(row["algorithm"], []).append(float(row["return"]))
        return out


def hazard_of(row: Mapping[str, Any]) -> float:
    """A row's catastrophe steps: its ``hazard_steps`` plus its ``flip_steps``.

    Each counts where the env records it (a hazard Eidos: steps in the hazard region; AntX:
    steps flipped); NaN where neither is recorded (no such column, or the env has neither).

    Examples:
        >>> hazard_of({"hazard_steps": 2.0, "flip_steps": float("nan")})
        2.0
        >>> hazard_of({"hazard_steps": float("nan"), "flip_steps": 3.0})
        3.0
        >>> math.isnan(hazard_of({"hazard_steps": float("nan")}))
        True
    """
    known = [float(v) for k in ("hazard_steps", "flip_steps") if (v := row.get(k)) is not None]
    known = [v for v in known if not math.isnan(v)]
    return sum(known) if known else math.nan


def find_run_dirs(folders: Sequence[str | os.PathLike]) -> list[Path]:
    """Every folder holding a ``results.json`` under (or equal to) the given folders.

    Args:
        folders: folders to search recursively.

    Returns:
        The run folders, sorted, each once.

    Raises:
        FileNotFoundError: if a folder does not exist.
    """
    found: set[Path] = set()
    for folder in folders:
        folder = Path(folder)
        if not folder.is_dir():
            raise FileNotFoundError(f"{folder}: no such folder")
        found.update(p.parent.resolve() for p in folder.rglob("results.json") if p.is_file())
    return sorted(found)


def load_run(run_dir: str | os.PathLike) -> Run:
    """Read one run folder.

    Raises:
        FileNotFoundError: naming the missing ``results.json`` or ``episodes.csv``.
        ValueError: if ``episodes.csv`` is malformed (see ``read_episodes_csv``).
    """
    run_dir = Path(run_dir)
    for name in ("results.json", "episodes.csv"):
        if not (run_dir / name).is_file():
            raise FileNotFoundError(f"{run_dir}: no {name} (a run folder holds both)")
    results = json.loads((run_dir / "results.json").read_text())
    return Run(run_dir, results, read_episodes_csv(run_dir / "episodes.csv"))


def load_runs(run_dirs: Sequence[str | os.PathLike]) -> list[Run]:
    """:func:`load_run` of each folder, sorted by env label, display label, seed and path.

    Raises:
        ValueError: if ``run_dirs`` is empty.
    """
    if not run_dirs:
        raise ValueError("no run folders given")
    runs = [load_run(d) for d in run_dirs]
    return sorted(
        runs,
        key=lambda r: (
            r.env_label,
            label_key(r.label),
            -1 if r.seed is None else r.seed,
            str(r.path),
        ),
    )


def group_runs(runs: Iterable[Run], key: Any) -> dict[Any, list[Run]]:
    """``{key(run): runs}`` in first-seen order (``key`` a callable of a :class:`Run`)."""
    out: dict[Any, list[Run]] = {}
    for run in runs:
        out.setdefault(key(run), []).append(run)
    return out


def seed_key(run: Run, k: int) -> Any:
    """What groups run ``k`` of a list with the runs of its seed: the seed, else ``"run k"``."""
    return run.seed if run.seed is not None else f"run {k}"


def per_seed(runs: Sequence[Run], values_of: Callable[[Run], Iterable[float]]) -> list[list[float]]:
    """``values_of(run)`` gathered per seed (runs of one seed together), empty seeds dropped.

    Examples:
        >>> runs = [Run(Path(str(k)), {"algorithm": "pets", "seed": s}, [])
        ...         for k, s in enumerate((0, 1, 0))]
        >>> per_seed(runs, lambda r: [float(r.path.name)])
        [[0.0, 2.0], [1.0]]
    """
    groups: dict[Any, list[float]] = {}
    for k, run in enumerate(runs):
        groups.setdefault(seed_key(run, k), []).extend(values_of(run))
    return [g for g in groups.values() if g]


def count_text(n: int, noun: str) -> str:
    """``"1 seed"``, ``"3 seeds"``.

    Examples:
        >>> count_text(1, "seed"), count_text(3, "episode")
        ('1 seed', '3 episodes')
    """
    return f"{n} {noun}{'' if n == 1 else 's'}"


def seeds_text(runs: Sequence[Run]) -> str:
    """``"3 seeds"``, or ``"4 runs (3 seeds)"`` where two runs share a seed.

    Examples:
        >>> seeds_text([Run(Path(str(s)), {"algorithm": "pets", "seed": s}, []) for s in (0, 1)])
        '2 seeds'
    """
    seeds = {seed_key(r, k) for k, r in enumerate(runs)}
    noun = "seed" if len(seeds) == 1 else "seeds"
    if len(seeds) == len(runs):
        return f"{len(runs)} {noun}"
    return f"{len(runs)} runs ({len(seeds)} {noun})"

"""One results format for every algorithm: ``episodes.csv`` rows (``results.json``: ``summary``).

Every loop of the package (RAMCO, PETS and MBMF through
:class:`~torchrl_ramco.trainers.ramco.RAMCOTrainer`, MBPO, model-free baselines) records one
row per real episode, built by :func:`episode_row`, and a run folder holds them as
``episodes.csv`` (:func:`write_episodes_csv`, :func:`read_episodes_csv`) beside
``results.json`` (:func:`results_summary`), whose top-level keys are the same for every
algorithm, so that figure code can put any two runs side by side at equal real steps.
``docs/architecture.md`` ("Results format") is the definition; in short:

*Columns* (:data:`EPISODE_COLUMNS`, in this order):

=================  ========================================================================
``algorithm``      the run's algorithm (``ramco``, ``pets``, ...); for ``eval`` rows of a
                   baseline controller the controller's name (``random``, ``zero``, ...)
``env``            the env's name (empty when the loop was not told)
``seed``           the run's seed (empty when the loop was not told)
``episode``        0, 1, ... over the run's rows, in the order they were recorded
``phase``          one of :data:`PHASES` (below)
``real_steps_end`` real training steps when the episode ended (``eval`` rows: the count then)
``return``         undiscounted real return
``length``         steps of the episode (-1 where unknown: a batched agent's interleaved data)
``wall_s``         the run's wall seconds when it ended (continues across resumes)
``iteration``      the loop's iteration (-1 where none: eval, warm-up)
``forward_m``      forward displacement in metres (empty / NaN where the env has no position)
``hazard_steps``   steps of the episode whose next state lies in the env's hazard region
                   (float count; empty / NaN where the env has no hazard region, e.g. a
                   plain Eidos)
``flip_steps``     steps of the episode whose next state has the robot flipped (AntX: the
                   torso's up axis below horizontal; float count; empty / NaN where the env
                   has no such state, e.g. Eidos)
=================  ========================================================================

Files written before ``hazard_steps`` or ``flip_steps`` existed (the same columns without the
last one or two) are read with NaN there, and rows of those formats (e.g. in an older
checkpoint) are completed the same way (:func:`complete_rows`).

*Phases* (:data:`PHASES`): ``warmup`` (the warm-up agent's episodes), ``control`` (MPC
episodes: the planner of RAMCO / PETS / MBMF chooses every action), ``update`` (episodes an
on-policy agent collects for its own update, e.g. PPO), ``train`` (model-free / MBPO training
episodes), ``eval`` (episodes that are not real training steps: baseline controllers and
deterministic evaluations). All but ``eval`` are *training* episodes
(:data:`TRAINING_PHASES`).
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from torchrl_ramco._checks import check_choice, check_float, check_int, check_optional_int
from torchrl_ramco._io import atomic_write

__all__ = [
    "EPISODE_COLUMNS",
    "PHASES",
    "TRAINING_PHASES",
    "complete_rows",
    "episode_row",
    "check_rows",
    "read_episodes_csv",
    "write_episodes_csv",
]

#: Columns of ``episodes.csv``, in this order (the keys of an :func:`episode_row`).
EPISODE_COLUMNS: tuple[str, ...] = (
    "algorithm",
    "env",
    "seed",
    "episode",
    "phase",
    "real_steps_end",
    "return",
    "length",
    "wall_s",
    "iteration",
    "forward_m",
    "hazard_steps",
    "flip_steps",
)
#: The columns added last, in order: files and rows of an older format (the columns before one
#: of them) are completed with NaN there (:func:`read_episodes_csv`, :func:`complete_rows`).
_ADDED_COLUMNS: tuple[str, ...] = ("hazard_steps", "flip_steps")
_LEGACY_HEADERS: tuple[tuple[str, ...], ...] = tuple(
    EPISODE_COLUMNS[: len(EPISODE_COLUMNS) - k] for k in range(1, len(_ADDED_COLUMNS) + 1)
)
#: Float columns written empty where NaN (no such quantity for the env).
_OPTIONAL_FLOATS = ("forward_m", "hazard_steps", "flip_steps")
#: Values of the ``phase`` column.
PHASES: tuple[str, ...] = ("warmup", "control", "update", "train", "eval")
#: Phases whose episodes are real training steps (every phase but ``eval``).
TRAINING_PHASES: tuple[str, ...] = ("warmup", "control", "update", "train")


def _check_label(name: str, value: Any) -> str | None:
    if value is not None and (not isinstance(value, str) or not value):
        raise ValueError(f"{name} must be None or a non-empty string, got {value!r}")
    return value


def _check_real(name: str, value: Any) -> float:
    # Any real number, NaN and inf included (a diverging run still gets its row).
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name} must be a real number, got {value!r}")
    return float(value)


def episode_row(
    *,
    algorithm: str,
    phase: str,
    episode: int,
    real_steps_end: int,
    episode_return: float,
    wall_s: float,
    length: int = -1,
    env: str | None = None,
    seed: int | None = None,
    iteration: int = -1,
    forward_m: float | None = None,
    hazard_steps: float | None = None,
    flip_steps: float | None = None,
) -> dict[str, Any]:
    """One row of ``episodes.csv``: a plain dict with the keys :data:`EPISODE_COLUMNS`.

    Args:
        algorithm: the run's algorithm, or a baseline controller's name (``eval`` rows).
        phase: one of :data:`PHASES`.
        episode: index of the row in the run, ``>= 0``.
        real_steps_end: real training steps when the episode ended, ``>= 0``.
        episode_return: undiscounted real return (the ``return`` column).
        wall_s: run wall seconds when it ended, ``>= 0``.
        length: steps of the episode, ``>= 1``, or -1 where unknown.
        env: the env's name, or ``None``.
        seed: the run's seed, or ``None``.
        iteration: the loop's iteration, ``>= -1`` (-1: none).
        forward_m: forward displacement in metres; ``None`` or NaN: none.
        hazard_steps: steps whose next state lies in the env's hazard region, ``>= 0``;
            ``None`` or NaN: the env has no hazard.
        flip_steps: steps whose next state has the robot flipped, ``>= 0``; ``None`` or NaN:
            the env has no such state.

    Raises:
        ValueError: naming the argument (``phase`` not in :data:`PHASES`, ...).

    Examples:
        >>> row = episode_row(algorithm="ramco", phase="control", episode=4,
        ...                   real_steps_end=2100, episode_return=61.5, wall_s=12.0,
        ...                   length=100, env="eidos", seed=0, iteration=0)
        >>> list(row) == list(EPISODE_COLUMNS), row["return"], math.isnan(row["forward_m"])
        (True, 61.5, True)
        >>> math.isnan(row["hazard_steps"]), math.isnan(row["flip_steps"])
        (True, True)
    """
    if not isinstance(algorithm, str) or not algorithm:
        raise ValueError(f"algorithm must be a non-empty string, got {algorithm!r}")
    if length != -1:
        length = check_int("length", length, minimum=1)
    return {
        "algorithm": algorithm,
        "env": _check_label("env", env),
        "seed": check_optional_int("seed", seed),
        "episode": check_int("episode", episode, minimum=0),
        "phase": check_choice("phase", phase, PHASES),
        "real_steps_end": check_int("real_steps_end", real_steps_end, minimum=0),
        "return": _check_real("episode_return", episode_return),
        "length": length,
        "wall_s": check_float("wall_s", wall_s, low=0.0),
        "iteration": check_int("iteration", iteration, minimum=-1),
        "forward_m": math.nan if forward_m is None else _check_real("forward_m", forward_m),
        "hazard_steps": _check_count("hazard_steps", hazard_steps),
        "flip_steps": _check_count("flip_steps", flip_steps),
    }


def _check_count(name: str, value: Any) -> float:
    # A count as a float (NaN: none); a tensor element or an int is fine.
    if value is None:
        return math.nan
    value = _check_real(name, float(value) if hasattr(value, "item") else value)
    if math.isnan(value):
        return math.nan  # the one NaN object, so that equal rows compare equal
    if value < 0:
        raise ValueError(f"{name} must be None, NaN or >= 0, got {value!r}")
    return value


def complete_rows(rows: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Copies of ``rows``, those of a format before ``hazard_steps`` / ``flip_steps`` completed.

    Rows with every column are copied as they are; rows of an older format get NaN in the
    columns they lack; rows of another format are left for :func:`write_episodes_csv` /
    :func:`results_summary` to reject. A NaN ``forward_m``, ``hazard_steps`` or
    ``flip_steps`` (e.g. unpickled from a checkpoint) becomes ``math.nan`` itself, as
    :func:`episode_row` and :func:`read_episodes_csv` write it, so that rows restored from a
    checkpoint compare equal (``==``) to the rows saved.

    Examples:
        >>> old = episode_row(algorithm="pets", phase="control", episode=0, real_steps_end=200,
        ...                   episode_return=1.0, wall_s=3.5)
        >>> del old["hazard_steps"], old["flip_steps"]
        >>> new = complete_rows([old])[0]
        >>> tuple(new) == EPISODE_COLUMNS, math.isnan(new["hazard_steps"])
        (True, True)
    """
    out = []
    for row in rows:
        row = dict(row)
        if tuple(row) in _LEGACY_HEADERS:
            for column in EPISODE_COLUMNS[len(row) :]:
                row[column] = math.nan
        for column in _OPTIONAL_FLOATS:
            value = row.get(column)
            if isinstance(value, float) and math.isnan(value):
                row[column] = math.nan
        out.append(row)
    return out


def check_rows(rows: Iterable[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    """``rows`` completed (:func:`complete_rows`), each checked to hold :data:`EPISODE_COLUMNS`."""
    rows = complete_rows(rows)
    for k, row in enumerate(rows):
        if tuple(row) != EPISODE_COLUMNS:
            raise ValueError(
                f"rows[{k}] must have the keys {list(EPISODE_COLUMNS)} in this order "
                f"(build it with episode_row), got {list(row)}"
            )
        if row["phase"] not in PHASES:
            raise ValueError(f"rows[{k}]: phase must be one of {PHASES}, got {row['phase']!r}")
    return rows


def _cell(column: str, value: Any) -> str:
    if value is None or (column in _OPTIONAL_FLOATS and math.isnan(value)):
        return ""
    if isinstance(value, float):
        return repr(value)  # shortest exact form: a float reads back bit for bit
    return str(value)


def write_episodes_csv(rows: Iterable[Mapping[str, Any]], path: str | os.PathLike) -> Path:
    """Write :func:`episode_row` rows to ``path`` atomically (header :data:`EPISODE_COLUMNS`).

    Floats are written exactly (``repr``); ``None`` (env, seed) and a NaN ``forward_m``,
    ``hazard_steps`` or ``flip_steps`` as empty cells. Rows of an older format (without
    ``flip_steps``, or without both) get empty ones.

    Raises:
        ValueError: if a row lacks a column (the added ones aside), has another, or has an
            unknown phase (nothing is written then).

    Returns:
        The written path.
    """
    rows = check_rows(rows)
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(EPISODE_COLUMNS)
    for row in rows:
        writer.writerow([_cell(c, row[c]) for c in EPISODE_COLUMNS])
    path = Path(path)
    with atomic_write(path, "w") as handle:
        handle.write(buffer.getvalue())
    return path


_READERS = {
    "algorithm": str,
    "env": lambda s: s or None,
    "seed": lambda s: int(s) if s else None,
    "episode": int,
    "phase": str,
    "real_steps_end": int,
    "return": float,
    "length": int,
    "wall_s": float,
    "iteration": int,
    "forward_m": lambda s: float(s) if s else math.nan,
    "hazard_steps": lambda s: float(s) if s else math.nan,
    "flip_steps": lambda s: float(s) if s else math.nan,
}


def read_episodes_csv(path: str | os.PathLike) -> list[dict[str, Any]]:
    """The rows of an ``episodes.csv``, typed as :func:`episode_row` builds them.

    A file of a format before ``hazard_steps`` or ``flip_steps`` (the same header without the
    last one or two) reads with NaN there in every row.

    Raises:
        ValueError: if the header is neither :data:`EPISODE_COLUMNS` nor an older header, or a
            phase is unknown.

    Examples:
        >>> import tempfile
        >>> row = episode_row(algorithm="pets", phase="control", episode=0, real_steps_end=200,
        ...                   episode_return=-150.25, wall_s=3.5, length=200, seed=1)
        >>> path = write_episodes_csv([row], f"{tempfile.mkdtemp()}/episodes.csv")
        >>> back = read_episodes_csv(path)[0]
        >>> back["return"], back["seed"], back["env"], math.isnan(back["forward_m"])
        (-150.25, 1, None, True)
    """
    with open(path, newline="", encoding="utf-8") as handle:
        reader = csv.reader(handle)
        header = tuple(next(reader, ()))
        if header != EPISODE_COLUMNS and header not in _LEGACY_HEADERS:
            raise ValueError(f"{path}: header must be {list(EPISODE_COLUMNS)}, got {list(header)}")
        rows = [
            {c: _READERS[c](cell) for c, cell in zip(header, cells, strict=True)}
            for cells in reader
        ]
    return [dict(r) for r in check_rows(rows)]

"""Run folders of the RAMCO recipe: their names, which one a command line gets, and cleanup.

A single run's folder is named by its command-line overrides (``outputs/default``,
``outputs/env=antx,warmup=sac``); running the same command line again starts a new run in the
next numbered folder (``outputs/default,run=2``, ``...,run=3``) instead of refusing, so the
README's command works every time. ``resume=true`` continues the *latest* folder of the command
line, ``resume=<folder>`` that folder. Hydra creates the folder (its ``.hydra/`` and the
``ramco.log`` of its job logging) before the recipe's ``main`` runs; a run that stops on a
configuration error removes it again when it holds nothing else (:func:`remove_stub`).

The resolvers ``run_name`` and ``run_folder`` of ``conf/config.yaml`` are registered on import.
"""

from __future__ import annotations

import glob
import hashlib
import re
import shutil
from pathlib import Path

from omegaconf import OmegaConf

#: What Hydra writes into a run folder before ``main`` runs (``.hydra/`` and the job log, named
#: after the recipe: recipes/ramco.py, recipes/baselines.py).
HYDRA_FILES = (".hydra", "ramco.log", "baselines.log")
#: Where single runs live, relative to the working directory.
OUTPUTS = Path("outputs")
_NUMBERED = re.compile(r",run=(\d+)$")


def run_name(overrides: str) -> str:
    """Folder name of a run from its overrides: "default" if none, hashed if too long."""
    name = overrides.replace("/", "_") or "default"
    if len(name) > 120:
        name = f"{name[:100]}-{hashlib.sha1(name.encode()).hexdigest()[:8]}"
    return name


def is_stub(folder: str | Path) -> bool:
    """Whether ``folder`` is missing or holds only what Hydra writes (:data:`HYDRA_FILES`)."""
    folder = Path(folder)
    return not folder.exists() or all(p.name in HYDRA_FILES for p in folder.iterdir())


def runs_of(name: str, root: Path = OUTPUTS) -> list[Path]:
    """The existing folders of the command line ``name``, oldest first: ``name``, ``name,run=2``."""
    found = {1: root / name} if (root / name).is_dir() else {}
    for path in root.glob(glob.escape(name) + ",run=*"):
        match = _NUMBERED.search(path.name)
        if match and path.is_dir() and path.name == f"{name},run={match.group(1)}":
            found[int(match.group(1))] = path
    return [found[k] for k in sorted(found)]


def run_folder(overrides: str, resume: bool | str | None, overwrite: bool | str = False) -> str:
    """Hydra's run folder for a command line (``hydra.run.dir``).

    * ``resume=<folder>``: that folder.
    * ``resume=true`` or ``overwrite=true``: the latest folder of this command line (to
      continue or to start over; ``outputs/<name>`` if there is none yet).
    * otherwise a new run: ``outputs/<name>`` the first time, then the next number. A latest
      folder that holds only Hydra's files (a run that never started) is used again, so
      resolving twice gives the same folder.
    """
    if isinstance(resume, str) and resume.lower() not in ("true", "false"):
        return resume
    name = run_name(overrides)
    runs = runs_of(name)
    if not runs:
        return str(OUTPUTS / name)
    latest = runs[-1]
    if _true(resume) or _true(overwrite) or is_stub(latest):
        return str(latest)
    return str(OUTPUTS / f"{name},run={_number(name, latest) + 1}")


def remove_stub(folder: str | Path, root: str | Path = ".") -> bool:
    """Remove ``folder`` if it holds only Hydra's files, and the empty folders above it.

    Parents are removed only inside ``root`` (the working directory), never ``root`` itself.

    Returns:
        Whether ``folder`` was removed.
    """
    folder = Path(folder).absolute()
    if not folder.is_dir() or not is_stub(folder):
        return False
    shutil.rmtree(folder)
    root = Path(root).absolute()
    for parent in folder.parents:
        if parent == root or root not in parent.parents or any(parent.iterdir()):
            break
        parent.rmdir()
    return True


def _number(name: str, folder: Path) -> int:
    return 1 if folder.name == name else int(_NUMBERED.search(folder.name).group(1))


def _true(value: bool | str | None) -> bool:
    return value is True or (isinstance(value, str) and value.lower() == "true")


OmegaConf.register_new_resolver("run_name", run_name, replace=True)
OmegaConf.register_new_resolver("run_folder", run_folder, replace=True)

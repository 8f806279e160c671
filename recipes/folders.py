"""Run folders of the RAMCO recipe: their names, which one a command line gets, and cleanup.

A single run's folder is named by its command-line overrides (``outputs/default``,
``outputs/env=antx,warmup=sac``); running the same command line again starts a new run in the
next numbered folder (``outputs/default,run=2``, ``...,run=3``) instead of refusing, so the
README's command works every time. ``resume=true`` continues the *latest* folder of the command
line, ``resume=<folder>`` that folder. Hydra creates the folder (its ``.hydra/`` and the
``ramco.log`` of its job logging) before the recipe's ``main`` runs; a run that stops on a
configuration error removes it again when it holds nothing else (:func:`remove_stub`).

A new run *claims* its folder when the command line is resolved: the folder is created with
a ``.claimed`` file naming the process (``host:pid``), under an exclusive lock on the
``outputs/`` folder. Two identical command lines started at once therefore get two
folders; a folder that holds only Hydra's files and the claim of a process that is gone (a run
killed before it wrote anything) is claimed again.

The resolvers ``run_name`` and ``run_folder`` of ``conf/config.yaml`` are registered on import.
"""

from __future__ import annotations

import contextlib
import glob
import hashlib
import os
import re
import shutil
import socket
from collections.abc import Iterator
from pathlib import Path

from omegaconf import OmegaConf

#: The claim file of a run folder: ``host:pid`` of the process that resolved it.
CLAIM = ".claimed"
#: What a run folder holds before ``main`` runs: Hydra's ``.hydra/`` and job log (named after
#: the recipe: recipes/ramco.py, recipes/baselines.py, recipes/model_study.py), and the claim.
HYDRA_FILES = (".hydra", "ramco.log", "baselines.log", "model_study.log", CLAIM)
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
    * ``resume=true`` or ``overwrite=true``: the latest folder of this command line that holds
      more than Hydra's files (to continue or to start over; a new run as below if there is
      none yet).
    * otherwise a new run, claimed (module docstring): ``outputs/<name>`` the first time, then
      the next number. A latest folder that holds only Hydra's files and no live claim of
      another process (a run that never started) is used again, so resolving twice in one
      process gives the same folder.
    """
    if isinstance(resume, str) and resume.lower() not in ("true", "false"):
        return resume
    name = run_name(overrides)
    with _claims_lock():
        runs = runs_of(name)
        started = [run for run in runs if not is_stub(run)]
        if started and (_true(resume) or _true(overwrite)):
            return str(started[-1])
        number = 1
        if runs:
            latest = runs[-1]
            number = _number(name, latest) + (0 if _claimable(latest) else 1)
        while True:  # a folder past the latest can be claimed by a process that started later
            folder = OUTPUTS / (name if number == 1 else f"{name},run={number}")
            if _claimable(folder):
                folder.mkdir(parents=True, exist_ok=True)
                (folder / CLAIM).write_text(_me())
                return str(folder)
            number += 1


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


def _me() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def _claimable(folder: Path) -> bool:
    """Missing, or only Hydra's files and no claim of another live process on this host."""
    if not folder.exists():
        return True
    if not is_stub(folder):
        return False
    claim = folder / CLAIM
    if not claim.is_file():
        return True
    owner = claim.read_text().strip()
    host, _, pid = owner.rpartition(":")
    if owner == _me():
        return True
    if host != socket.gethostname() or not pid.isdigit():
        return False  # another machine's process (a shared file system): assume it is alive
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False
    return False


@contextlib.contextmanager
def _claims_lock() -> Iterator[None]:
    """An exclusive lock on the ``outputs/`` folder while a folder is chosen and claimed."""
    OUTPUTS.mkdir(parents=True, exist_ok=True)
    try:
        import fcntl
    except ImportError:  # Windows: no lock, claims only
        yield
        return
    fd = os.open(OUTPUTS, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


def _number(name: str, folder: Path) -> int:
    return 1 if folder.name == name else int(_NUMBERED.search(folder.name).group(1))


def _true(value: bool | str | None) -> bool:
    return value is True or (isinstance(value, str) and value.lower() == "true")


OmegaConf.register_new_resolver("run_name", run_name, replace=True)
OmegaConf.register_new_resolver("run_folder", run_folder, replace=True)

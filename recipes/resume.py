"""Which run a command continues, and how a run's checkpoint faults end it.

:func:`resolve_resume` picks the run folder and the checkpoint of a training command line
(``resume=false|true|<folder>``, ``overwrite``), removing the temporary files a killed
checkpoint write left there; :func:`study_state` decides the same for a run that is skipped
once finished (the model study: ``resume=true`` skips a finished run of the same config);
:func:`read_checkpoint` turns an unreadable checkpoint into a
:class:`~torchrl_ramco_recipes.utils.ConfigError` naming it (the recipes exit 2 on it);
:func:`train_or_exit` ends a run whose checkpoint cannot be written with status 1 and a message
saying the previous checkpoint is intact.
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from torchrl_ramco._io import remove_stale_temporaries
from torchrl_ramco.trainers.checkpoint import (
    CHECKPOINT_NAME,
    CheckpointError,
    find_checkpoint,
    load_checkpoint,
)
from torchrl_ramco_recipes.utils import ConfigError

__all__ = [
    "RUN_CONFIG",
    "config_difference",
    "exit_on_checkpoint_error",
    "read_checkpoint",
    "resolve_resume",
    "study_state",
    "train_or_exit",
]

RUN_CONFIG = "ramco_config.yaml"  # the config a run started with, for resume=<run folder>


def resolve_resume(
    cfg: DictConfig,
    output_dir: str,
    overrides: list[str] | tuple[str, ...] = (),
    run_config: str = RUN_CONFIG,
) -> tuple[DictConfig, Path, dict | None]:
    """Pick the run folder and the checkpoint to continue from.

    ``resume=false``: a new run in Hydra's output folder, refused if that folder holds a
    checkpoint unless ``overwrite=true``. ``resume=true``: the checkpoint of the
    output folder (the same command line names the same folder), or a new run if it has none.
    ``resume=<run folder>``: that folder's checkpoint and the config the run started with
    (``run_config``: ``ramco_config.yaml``, ``baselines_config.yaml``; Hydra's own
    ``.hydra/config.yaml`` is rewritten on every call).

    The run folder's stale temporary files (a checkpoint write killed midway) are removed.

    Returns:
        ``(config, run_dir, checkpoint state or None)``.

    Raises:
        ConfigError: a refused folder, or a checkpoint that cannot be read (naming the file;
            the file is left as it is).
    """
    resume = cfg.get("resume", False)
    run_dir, cfg, state = _resolve(cfg, output_dir, overrides, run_config, resume)
    remove_stale_temporaries(run_dir)
    return cfg, run_dir, state


def study_state(
    cfg: DictConfig,
    run_dir: Path,
    *,
    checkpoint: str,
    run_config: str,
    flags: tuple[str, ...],
    results: str = "results.json",
) -> tuple[str, dict | None]:
    """What to do in ``run_dir``: ``("skip", None)``, ``("new", None)`` or ``("resume", state)``.

    For a run whose folder is its config's (the model study): ``overwrite=true`` starts over;
    ``resume=false`` refuses a folder holding a run; ``resume=true`` skips a finished run
    (``results``) of the same config, continues an unfinished one (``checkpoint``) and starts
    one with neither; a run of another config (its saved ``run_config`` differs outside
    ``flags``) is refused.

    Raises:
        ConfigError: a refused folder, or an unreadable checkpoint.
    """
    finished = (run_dir / results).is_file()
    saved = run_dir / checkpoint
    if cfg.overwrite:
        return "new", None
    if not cfg.resume:
        if finished or saved.is_file():
            what = (
                f"a finished run ({results})" if finished else f"an unfinished run ({checkpoint})"
            )
            raise ConfigError(
                f"{run_dir} already holds {what}: pass resume=true to skip or continue it, "
                "overwrite=true to start it over, or hydra.run.dir=<new folder>"
            )
        return "new", None
    if not (finished or saved.is_file()):
        return "new", None
    differ = config_difference(cfg, run_dir / run_config, flags)
    if differ:
        raise ConfigError(
            f"resume=true: {run_dir} holds a run of another config (keys {differ} differ); "
            "pass overwrite=true to start it over"
        )
    if finished:
        return "skip", None
    return "resume", read_checkpoint(saved)


def config_difference(cfg: DictConfig, saved: Path, ignore: tuple[str, ...] = ()) -> list[str]:
    """Dotted keys whose values differ between ``cfg`` and the config saved at ``saved``."""
    if not saved.is_file():
        return ["<no saved config>"]

    def flat(node: Any, prefix: str = "") -> dict[str, Any]:
        if isinstance(node, dict):
            out = {}
            for k, v in node.items():
                out.update(flat(v, f"{prefix}{k}."))
            return out
        return {prefix[:-1]: node}

    a = flat(OmegaConf.to_container(cfg, resolve=True))
    b = flat(OmegaConf.to_container(OmegaConf.load(saved), resolve=True))
    keys = sorted((set(a) | set(b)) - set(ignore))
    return [k for k in keys if a.get(k) != b.get(k)]


def read_checkpoint(path: Path) -> dict:
    """:func:`load_checkpoint`, an unreadable file a :class:`ConfigError` naming it (exit 2)."""
    try:
        return load_checkpoint(path)
    except CheckpointError as err:
        raise ConfigError(str(err)) from err


def _resolve(
    cfg: DictConfig, output_dir: str, overrides: Any, run_config: str, resume: Any
) -> tuple[Path, DictConfig, dict | None]:
    if resume is False or resume is None:
        run_dir = Path(output_dir)
        if find_checkpoint(run_dir) is not None:
            if not cfg.get("overwrite", False):
                raise ConfigError(
                    f"{run_dir} already holds a run ({CHECKPOINT_NAME}): pass resume=true to "
                    "continue it, overwrite=true to start it over, or hydra.run.dir=<new folder>"
                )
            warnings.warn(f"overwrite=true: starting {run_dir} over", stacklevel=3)
        return run_dir, cfg, None
    if resume is True:
        run_dir = Path(output_dir)
        ckpt = find_checkpoint(run_dir)
        return run_dir, cfg, None if ckpt is None else read_checkpoint(ckpt)
    run_dir = Path(str(resume))
    ckpt = find_checkpoint(run_dir)
    if ckpt is None:
        raise ConfigError(f"resume: no {CHECKPOINT_NAME} in {run_dir}")
    ignored = [o for o in overrides if not o.startswith("resume=")]
    if ignored:
        warnings.warn(f"resume={run_dir} uses that run's config; ignoring {ignored}", stacklevel=3)
    saved = run_dir / run_config
    if saved.is_file():
        cfg = OmegaConf.merge(OmegaConf.load(saved), {"resume": str(run_dir)})
    return run_dir, cfg, read_checkpoint(ckpt)


@contextlib.contextmanager
def exit_on_checkpoint_error(log: Any) -> Iterator[None]:
    """A checkpoint that cannot be written inside the block exits with status 1.

    The message names the file and says that the previous checkpoint is intact, so the run
    continues from it with ``resume=true`` once the disk or permissions are fixed.
    """
    try:
        yield
    except CheckpointError as err:
        log.error("%s; free space or fix the folder's permissions, then resume=true", err)
        raise SystemExit(1) from err


def train_or_exit(trainer: Any, log: Any) -> None:
    """``trainer.train()`` inside :func:`exit_on_checkpoint_error`."""
    with exit_on_checkpoint_error(log):
        trainer.train()

"""Atomic checkpoints and RNG-state capture for resumable RAMCO runs (Algorithm 1).

A RAMCO run is a long sequence of stochastic stages (warm-up, model fitting, controlled
rollouts, policy updates). To resume one *exactly* after an interruption, a checkpoint holds
everything that the remaining stages read: model and optimiser state, the dataset D, the
warm-up agent, the planner, counters and every random number generator in play. This module
provides the two generic pieces: an atomic save (through the package's one atomic writer,
:func:`torchrl_ramco._io.atomic_write`: a half-written file never replaces a good one, even on
``SIGKILL``) and a capture/restore of RNG states.
"""

from __future__ import annotations

import os
import pickle
import random
import types
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from torchrl_ramco._io import atomic_write

__all__ = [
    "CHECKPOINT_NAME",
    "CheckpointError",
    "capture_object_rngs",
    "capture_rng_state",
    "find_checkpoint",
    "load_checkpoint",
    "restore_object_rngs",
    "restore_rng_state",
    "save_checkpoint",
]

#: File name of the checkpoint inside a run folder.
CHECKPOINT_NAME = "checkpoint.pt"


class CheckpointError(OSError):
    """A checkpoint that cannot be read back (corrupt, truncated) or written (disk, permissions).

    The message names the file and says what is left: a failed write never touches the
    previous checkpoint, a failed read never modifies the file.
    """


def save_checkpoint(path: str | os.PathLike, state: Mapping[str, Any]) -> Path:
    """Write ``state`` to ``path`` atomically.

    The state is serialised with :func:`torch.save` through
    :func:`~torchrl_ramco._io.atomic_write`: into a temporary file in the same folder, flushed
    and ``fsync``-ed, then moved over ``path`` with :func:`os.replace` (atomic on POSIX and
    Windows). A process killed at any moment leaves either the previous checkpoint or the
    new one, never a truncated file.

    Args:
        path: destination file (its folder is created if needed).
        state: a picklable mapping (tensors, tensordicts, state dicts, numbers).

    Returns:
        The destination path.

    Raises:
        CheckpointError: the write failed (disk full, read-only folder, ...); the previous
            checkpoint at ``path``, if any, is intact and no temporary file is left.

    Examples:
        >>> import tempfile, torch
        >>> folder = tempfile.mkdtemp()
        >>> p = save_checkpoint(f"{folder}/ckpt.pt", {"step": 3, "w": torch.ones(2)})
        >>> load_checkpoint(p)["step"]
        3
    """
    path = Path(path)
    try:
        with atomic_write(path) as handle:
            torch.save(dict(state), handle)
    except OSError as err:
        kept = f"the previous checkpoint {path} is intact" if path.is_file() else "none written"
        raise CheckpointError(f"could not write the checkpoint {path}: {err} ({kept})") from err
    return path


#: Modules whose classes older checkpoints pickled under another path (the package's rooms
#: were reorganised): old path -> new path, so that those checkpoints still load.
MOVED_MODULES = {
    "torchrl_ramco.trainers.world_model_validation": "torchrl_ramco.fitting.validation",
    "torchrl_ramco.trainers.world_model_fit": "torchrl_ramco.fitting.fit",
    "torchrl_ramco.trainers.results": "torchrl_ramco.results.rows",
    "torchrl_ramco.trainers.episodes": "torchrl_ramco.results.episode_log",
}


class _MovedUnpickler(pickle.Unpickler):
    """An unpickler that finds the classes of :data:`MOVED_MODULES` at their new paths."""

    def find_class(self, module: str, name: str) -> Any:
        return super().find_class(MOVED_MODULES.get(module, module), name)


#: What ``torch.load`` takes as its ``pickle_module``: :mod:`pickle` with that unpickler.
_moved_pickle = types.SimpleNamespace(**vars(pickle))
_moved_pickle.Unpickler = _MovedUnpickler


def load_checkpoint(
    path: str | os.PathLike, map_location: str | torch.device = "cpu"
) -> dict[str, Any]:
    """Load a checkpoint written by :func:`save_checkpoint`.

    Checkpoints hold tensordicts, optimiser states and NumPy RNG states, so they are loaded
    with ``weights_only=False``: only load files that you wrote yourself.

    Args:
        path: the checkpoint file.
        map_location: device to map tensors onto.

    Returns:
        The saved mapping.

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        CheckpointError: if the file is not a readable checkpoint (truncated, corrupt, not a
            mapping); the file is left as it is.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    try:
        state = torch.load(
            path, map_location=map_location, weights_only=False, pickle_module=_moved_pickle
        )
    except Exception as err:  # torch raises RuntimeError, EOFError, UnpicklingError, ...
        raise CheckpointError(
            f"the checkpoint {path} is corrupt or truncated and cannot be resumed "
            f"({type(err).__name__}: {err}); move it away to start the run over"
        ) from err
    if not isinstance(state, dict):
        raise CheckpointError(f"the checkpoint {path} holds a {type(state).__name__}, not the "
                              f"mapping save_checkpoint writes")  # fmt: skip
    return state


def find_checkpoint(run_dir: str | os.PathLike) -> Path | None:
    """Return the checkpoint of a run folder, or ``None`` if it has none yet.

    Args:
        run_dir: a run folder (the one that holds :data:`CHECKPOINT_NAME`), or the checkpoint
            file itself.

    Examples:
        >>> import tempfile
        >>> find_checkpoint(tempfile.mkdtemp()) is None
        True
    """
    run_dir = Path(run_dir)
    if run_dir.is_file():
        return run_dir
    candidate = run_dir / CHECKPOINT_NAME
    return candidate if candidate.is_file() else None


def capture_rng_state(
    generators: Mapping[str, torch.Generator] | None = None, *, include_global: bool = True
) -> dict[str, Any]:
    """Capture the state of every random number generator a run reads.

    Args:
        generators: named :class:`torch.Generator` objects owned by the run's components
            (planner, model fitting, warm-up agent, ...).
        include_global: also capture the process-global torch / NumPy / Python states. The
            trainer passes False (library code leaves the global RNGs to the application; the
            recipe checkpoints them itself).

    Returns:
        A mapping with ``"generators"``: one state tensor per named generator, and with
        ``include_global`` the torch global CPU (and CUDA, if initialised) state, NumPy's and
        Python's global states.

    Examples:
        >>> g = torch.Generator().manual_seed(0)
        >>> state = capture_rng_state({"planner": g})
        >>> a = torch.rand(2, generator=g)
        >>> restore_rng_state(state, {"planner": g})
        >>> torch.equal(torch.rand(2, generator=g), a)
        True
    """
    state: dict[str, Any] = {
        "generators": {name: gen.get_state() for name, gen in (generators or {}).items()},
    }
    if include_global:
        state.update(torch=torch.get_rng_state(), numpy=np.random.get_state())
        state["python"] = random.getstate()
        if torch.cuda.is_available() and torch.cuda.is_initialized():
            state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng_state(
    state: Mapping[str, Any], generators: Mapping[str, torch.Generator] | None = None
) -> None:
    """Restore RNG states captured by :func:`capture_rng_state`.

    The global states are restored only if they were captured (``include_global=True``).

    Args:
        state: the captured mapping.
        generators: the same named generators that were captured (new objects are fine; the
            state is written into them).

    Raises:
        KeyError: if a generator given here was not captured (a run built differently from the
            one that wrote the checkpoint).
    """
    if "torch" in state:
        torch.set_rng_state(state["torch"])
        np.random.set_state(state["numpy"])
        random.setstate(state["python"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
    saved = state.get("generators", {})
    for name, gen in (generators or {}).items():
        if name not in saved:
            raise KeyError(f"checkpoint has no state for generator {name!r}")
        gen.set_state(saved[name])


def capture_object_rngs(obj: object) -> dict[str, Any]:
    """Capture the generators an object keeps in its attributes (e.g. an env's episode RNG).

    Envs own the RNG of their initial states and noise (a :class:`torch.Generator` or a
    :class:`numpy.random.Generator`) as an attribute; this finds every such attribute of
    ``obj`` (not recursively) so that a resumed run continues the same episode sequence.

    Args:
        obj: any object.

    Returns:
        ``{attribute_name: state}``: a tensor for torch generators, a dict for NumPy ones.

    Examples:
        >>> import numpy as np
        >>> class Env:
        ...     def __init__(self):
        ...         self._rng = np.random.default_rng(0)
        >>> env = Env()
        >>> state = capture_object_rngs(env)
        >>> a = env._rng.random()
        >>> restore_object_rngs(env, state)
        >>> env._rng.random() == a
        True
    """
    out: dict[str, Any] = {}
    for name, value in vars(obj).items():
        if isinstance(value, torch.Generator):
            out[name] = value.get_state()
        elif isinstance(value, np.random.Generator):
            out[name] = value.bit_generator.state
    return out


def restore_object_rngs(obj: object, state: Mapping[str, Any]) -> None:
    """Restore generator attributes captured by :func:`capture_object_rngs`.

    Raises:
        KeyError: if ``obj`` lacks a captured generator attribute.
    """
    for name, value in state.items():
        gen = getattr(obj, name, None)
        if isinstance(gen, torch.Generator):
            gen.set_state(value)
        elif isinstance(gen, np.random.Generator):
            gen.bit_generator.state = value
        else:
            raise KeyError(f"{type(obj).__name__} has no generator attribute {name!r}")

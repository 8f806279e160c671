"""Atomic file writes shared by the package (one home): checkpoints, figures, JSON records.

A file written through :func:`atomic_write` is never seen half-written: the bytes go to a
temporary file in the destination folder, which is flushed, ``fsync``-ed and then moved over
the destination with :func:`os.replace` (atomic on POSIX and Windows). A process killed at any
moment leaves either the previous file or the new one, and no temporary file behind (unless
killed by ``SIGKILL`` mid-write, which leaves a hidden ``.<name>.*.tmp`` but never a truncated
``<name>``). That matters for checkpoints a resumed run loads, and for results and plots that
a sweep collector may read while other jobs are still writing.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import secrets
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any, Literal

__all__ = ["atomic_write", "remove_stale_temporaries", "write_json"]


#: The name :func:`atomic_write` gives its temporary file: ``.<name>.<8 hex digits>.tmp``.
_TEMPORARY = re.compile(r"^\..+\.[0-9a-f]{8}\.tmp$")


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: Literal["wb", "w"] = "wb") -> Iterator[IO]:
    """Open a temporary file that replaces ``path`` when the ``with`` block ends without error.

    The destination's folder is created if needed. On an exception (``KeyboardInterrupt``
    included) the temporary file is removed and ``path`` is left as it was. The temporary file
    is created with the default permissions (``0o666`` less the umask), so the result reads as
    any other file the process writes.

    Args:
        path: destination file.
        mode: ``"wb"`` (bytes) or ``"w"`` (UTF-8 text).

    Yields:
        The open handle of the temporary file.

    Examples:
        >>> import tempfile
        >>> path = Path(tempfile.mkdtemp()) / "sub" / "out.txt"
        >>> with atomic_write(path, "w") as handle:
        ...     _ = handle.write("done")
        >>> path.read_text(), [p.name for p in path.parent.iterdir()]
        ('done', ['out.txt'])
    """
    if mode not in ("wb", "w"):
        raise ValueError(f"mode must be 'wb' or 'w', got {mode!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o666)
    try:
        with os.fdopen(fd, mode, **({"encoding": "utf-8"} if mode == "w" else {})) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_json(path: str | os.PathLike, data: Any, *, indent: int | None = 2) -> Path:
    """Write ``data`` as JSON (and a final newline) to ``path`` atomically; returns the path.

    Args:
        path: destination file (its folder is created if needed).
        data: anything :func:`json.dumps` accepts.
        indent: passed to :func:`json.dumps`.

    Examples:
        >>> import tempfile
        >>> p = write_json(Path(tempfile.mkdtemp()) / "r.json", {"a": [1, 2]}, indent=None)
        >>> p.read_text().splitlines()
        ['{"a": [1, 2]}']
    """
    path = Path(path)
    # Serialise first: an object json cannot encode fails before any file is touched.
    text = json.dumps(data, indent=indent) + "\n"
    with atomic_write(path, "w") as handle:
        handle.write(text)
    return path


def remove_stale_temporaries(folder: str | os.PathLike) -> list[Path]:
    """Remove the temporary files :func:`atomic_write` leaves behind when killed mid-write.

    Only call it on a folder no other process is writing into (a run folder on the run's own
    start): a live writer's temporary file has the same name pattern.

    Args:
        folder: the folder to clean (missing: nothing to do).

    Returns:
        The files removed.

    Examples:
        >>> import tempfile
        >>> folder = Path(tempfile.mkdtemp())
        >>> _ = (folder / ".checkpoint.pt.0a1b2c3d.tmp").write_bytes(b"half")
        >>> _ = (folder / "checkpoint.pt").write_bytes(b"whole")
        >>> [p.name for p in remove_stale_temporaries(folder)], sorted(p.name for p in folder.iterdir())
        (['.checkpoint.pt.0a1b2c3d.tmp'], ['checkpoint.pt'])
    """  # noqa: E501
    folder = Path(folder)
    if not folder.is_dir():
        return []
    stale = [p for p in folder.iterdir() if p.is_file() and _TEMPORARY.match(p.name)]
    for path in stale:
        path.unlink(missing_ok=True)
    return stale

"""The versions of the libraries a run's numbers depend on, for its ``results.json``.

A result is only reproducible beside the versions that produced it: MuJoCo 4.0 changed RK4 for
free joints (AntX trajectories differ between 3.x and 4.x), and torch's kernels change the last
bits of a float32 rollout between releases. :func:`library_versions` reads them from the
installed distributions' metadata, without importing the libraries.
"""

from __future__ import annotations

import platform
from importlib import metadata

__all__ = ["LIBRARIES", "library_versions"]

#: Distributions whose versions every ``results.json`` records, in this order.
LIBRARIES: tuple[str, ...] = (
    "torchrl_ramco",
    "torch",
    "torchrl",
    "tensordict",
    "numpy",
    "mujoco",
    "gymnasium",
)


def library_versions() -> dict[str, str | None]:
    """``{"python": ..., <each of LIBRARIES>: its version, or None where not installed}``.

    Examples:
        >>> versions = library_versions()
        >>> list(versions) == ["python", *LIBRARIES]
        True
        >>> versions["torch"] is not None and versions["python"].count(".") == 2
        True
    """
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in LIBRARIES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out

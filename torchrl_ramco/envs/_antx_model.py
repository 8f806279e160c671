"""The AntX MuJoCo model: gymnasium's installed ``ant.xml`` with the AntX friction patch.

Nothing is downloaded: the model is read from the ``gymnasium`` package's assets. The only
change is the default geom friction, ``1 0.5 0.5`` -> ``1 1 0.5`` (paper sec. 5.1, the original
RAMCO code). Timestep 0.01 s, RK4 and gear 150 are gymnasium's own and are checked here, so that
a future gymnasium release that changes them fails loudly instead of silently changing AntX.
"""

from __future__ import annotations

import importlib.util
import os
import tempfile
from functools import lru_cache

import mujoco

_GYM_FRICTION = 'friction="1 0.5 0.5"'
_ANTX_FRICTION = 'friction="1 1 0.5"'
#: Physics timestep of the XML (s) and substeps per AntX step: dt = 0.01 * 20 = 0.2 s.
TIMESTEP = 0.01
NUM_SUBSTEPS = 20


def gymnasium_ant_xml_path() -> str:
    """Path of gymnasium's installed ``ant.xml``.

    Found without importing ``gymnasium.envs.mujoco`` (which needs ``imageio`` for rendering).
    """
    spec = importlib.util.find_spec("gymnasium")
    if spec is None or spec.origin is None:
        raise ImportError("AntX needs the gymnasium package for its ant.xml")
    path = os.path.join(os.path.dirname(spec.origin), "envs", "mujoco", "assets", "ant.xml")
    if not os.path.isfile(path):
        raise FileNotFoundError(f"gymnasium's ant model not found at {path}")
    return path


@lru_cache(maxsize=1)
def antx_xml() -> str:
    """The AntX MJCF: gymnasium's ant with default geom friction ``1 1 0.5``.

    Returns:
        The patched XML text.
    """
    with open(gymnasium_ant_xml_path()) as f:
        xml = f.read()
    if xml.count(_GYM_FRICTION) != 1:
        raise RuntimeError(
            f"gymnasium's ant.xml no longer holds exactly one {_GYM_FRICTION}; AntX's friction "
            "patch cannot be applied"
        )
    return xml.replace(_GYM_FRICTION, _ANTX_FRICTION)


def antx_model() -> mujoco.MjModel:
    """Compile the AntX model and check the properties AntX relies on.

    Returns:
        A fresh ``MjModel`` (nq=15, nv=14, nu=8, timestep 0.01, RK4, gear 150).

    Examples:
        >>> m = antx_model()
        >>> (m.nq, m.nv, m.nu), float(m.opt.timestep), float(m.geom_friction[1, 1])
        ((15, 14, 8), 0.01, 1.0)
    """
    model = mujoco.MjModel.from_xml_string(antx_xml())
    checks = {
        "nq, nv, nu": ((model.nq, model.nv, model.nu), (15, 14, 8)),
        "timestep": (float(model.opt.timestep), TIMESTEP),
        "integrator": (int(model.opt.integrator), int(mujoco.mjtIntegrator.mjINT_RK4)),
        "gear": (set(model.actuator_gear[:, 0].tolist()), {150.0}),
        "ctrlrange": (model.actuator_ctrlrange.tolist(), [[-1.0, 1.0]] * 8),
    }
    for name, (got, want) in checks.items():
        if got != want:
            raise RuntimeError(f"gymnasium's ant model changed: {name} is {got}, AntX needs {want}")
    return model


def write_antx_xml(directory: str | None = None) -> str:
    """Write the AntX MJCF to a file (gymnasium's ``xml_file`` wants a path) and return it.

    Args:
        directory: where to write ``antx.xml``; a new temporary directory if ``None``.
    """
    directory = tempfile.mkdtemp(prefix="antx_") if directory is None else directory
    path = os.path.join(directory, "antx.xml")
    with open(path, "w") as f:
        f.write(antx_xml())
    return path


def gymnasium_antx_kwargs(xml_file: str) -> dict:
    """Keyword arguments that make gymnasium's ``Ant-v5`` the AntX dynamics and reward terms.

    ``healthy_z_range`` is unbounded because AntX's alive bonus is a constant 1 (gymnasium pays
    it only while the torso is at 0.2 <= z <= 1, even with termination off). The forward term
    still differs: see :class:`~torchrl_ramco.envs.antx.AntXEnv`.
    """
    return {
        "xml_file": xml_file,
        "frame_skip": NUM_SUBSTEPS,
        "exclude_current_positions_from_observation": False,
        "include_cfrc_ext_in_observation": False,
        "contact_cost_weight": 0.0,
        "ctrl_cost_weight": 0.5,
        "healthy_reward": 1.0,
        "terminate_when_unhealthy": False,
        "healthy_z_range": (-float("inf"), float("inf")),
        "reset_noise_scale": 0.1,
    }

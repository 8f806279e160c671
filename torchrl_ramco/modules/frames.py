"""Coordinate frames of a dynamics model: what the network sees and what its delta means.

A world model ``s' = s + f(s, a)`` (paper Eq. 1) learns ``f`` on the raw observation. For a
robot that moves on a flat floor the physics does not depend on where the body stands nor
which way it faces, but a raw-frame model must learn the same step once for every position
and heading in its data. A frame maps a transition into coordinates where that symmetry holds
exactly, so every sample teaches the model about every heading:

* :meth:`StateFrame.features`: the network's view of ``s``,
* :meth:`StateFrame.delta`: the regression target of ``(s, s')``,
* :meth:`StateFrame.apply`: the inverse, ``s'`` from ``s`` and a predicted delta.

``apply(s, delta(s, s')) == s'`` for every pair (up to rounding): a frame changes what the
network regresses, never what the model predicts in the env's coordinates. The identity frame
(:class:`StateFrame`) is the paper's model.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from torchrl_ramco._checks import check_int

__all__ = ["FRAMES", "FramedModel", "HeadingFrame", "StateFrame", "make_frame"]


class StateFrame:
    """The identity frame: features ``s``, delta ``s' - s`` (paper Eq. 1).

    Subclasses override the three maps; each takes and returns ``(..., observation_dim)``.

    Examples:
        >>> frame = StateFrame()
        >>> s, s2 = torch.zeros(3), torch.ones(3)
        >>> frame.delta(s, s2)
        tensor([1., 1., 1.])
        >>> frame.apply(s, frame.delta(s, s2))
        tensor([1., 1., 1.])
    """

    name = "identity"

    def features(self, observation: Tensor) -> Tensor:
        """The network's input view of ``observation``."""
        return observation

    def delta(self, observation: Tensor, next_observation: Tensor) -> Tensor:
        """The regression target of the transition ``observation -> next_observation``."""
        return next_observation - observation

    def apply(self, observation: Tensor, delta: Tensor) -> Tensor:
        """The next observation from ``observation`` and a delta (inverse of :meth:`delta`)."""
        return observation + delta

    def apply_std(self, observation: Tensor, std: Tensor) -> Tensor:
        """The std of ``apply(s, d)`` for a delta of independent entries of std ``std``.

        ``apply`` is affine in the delta for a fixed ``s``, so this is exact.
        """
        return std

    def config(self) -> dict[str, Any]:
        """Constructor arguments (with ``name``), enough to rebuild the frame."""
        return {"name": self.name}

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v}" for k, v in self.config().items() if k != "name")
        return f"{type(self).__name__}({args})"


def _yaw(q: Tensor) -> Tensor:
    """Heading (ZYX yaw) of quaternions ``(..., 4)`` in ``w, x, y, z``, of any norm.

    The homogeneous form: MuJoCo normalises ``qpos`` quaternions only when it steps, so a
    reset state (gymnasium's ant adds noise to all of ``qpos``) can be off unit length.
    """
    w, x, y, z = q.unbind(-1)
    return torch.atan2(2 * (w * z + x * y), w * w + x * x - y * y - z * z)


def _yaw_multiply(cos_h: Tensor, sin_h: Tensor, q: Tensor) -> Tensor:
    """``(cos h, 0, 0, sin h) * q``: a rotation by ``2 h`` about world z applied to ``q``."""
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            cos_h * w - sin_h * z,
            cos_h * x - sin_h * y,
            cos_h * y + sin_h * x,
            cos_h * z + sin_h * w,
        ],
        dim=-1,
    )


def _rotate(xy: Tensor, cos_t: Tensor, sin_t: Tensor) -> Tensor:
    """Rotates planar vectors ``(..., 2)`` by the angle ``t`` given as its cosine and sine."""
    x, y = xy.unbind(-1)
    return torch.stack([cos_t * x - sin_t * y, sin_t * x + cos_t * y], dim=-1)


class HeadingFrame(StateFrame):
    """A floating base's own heading frame: translation- and yaw-invariant dynamics.

    For a body with a free joint (MuJoCo ``qpos = [x, y, z, qw, qx, qy, qz, ...]``,
    ``qvel = [vx, vy, vz, wx, wy, wz, ...]``, linear velocity in the world frame, angular in the
    body frame) on a flat, uniform floor under vertical gravity, the step does not depend on
    ``(x, y)`` nor on the heading ``psi`` (rotation about world z). The frame expresses each
    transition in the body's heading frame at ``s``:

    * features: ``x, y`` set to 0, the quaternion with ``psi`` removed, ``(vx, vy)`` rotated by
      ``-psi``; every other entry as it is;
    * delta: ``s'`` in the same coordinates (its ``(x, y)`` relative to ``s``, rotated by
      ``-psi(s)``; its quaternion and velocity with ``psi(s)`` removed) minus the features of
      ``s``;
    * apply: the inverse, so the model still predicts ``s'`` in world coordinates and a
      reward such as AntX's ``(x' - x) / dt`` reads it as before.

    This is the observation pre-processing of PETS-style model-based RL (Chua et al. 2018
    transform inputs and targets per environment) for a symmetry of the physics, not a change
    of the model class: the network, the loss (Eq. 5) and MC dropout are the paper's.

    Args:
        position_index: index of ``x`` (``y`` follows).
        quaternion_index: index of ``qw`` (``qx, qy, qz`` follow).
        velocity_index: index of ``vx`` (``vy`` follows).

    Examples:
        >>> frame = HeadingFrame(position_index=0, quaternion_index=3, velocity_index=7)
        >>> s = torch.tensor([1.0, 2.0, 0.5, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0])  # facing -x (psi = pi)
        >>> s2 = s.clone(); s2[0] -= 0.3                                      # moved 0.3 m forward
        >>> forward = torch.tensor([0.3, 0.0])                                # in its own frame
        >>> torch.allclose(frame.delta(s, s2)[:2], forward, atol=1e-6)
        True
        >>> torch.allclose(frame.apply(s, frame.delta(s, s2)), s2, atol=1e-6)
        True
    """

    name = "heading"

    def __init__(self, position_index: int, quaternion_index: int, velocity_index: int) -> None:
        self.position_index = check_int("position_index", position_index, minimum=0)
        self.quaternion_index = check_int("quaternion_index", quaternion_index, minimum=0)
        self.velocity_index = check_int("velocity_index", velocity_index, minimum=0)
        spans = {
            "position": range(position_index, position_index + 2),
            "quaternion": range(quaternion_index, quaternion_index + 4),
            "velocity": range(velocity_index, velocity_index + 2),
        }
        names = list(spans)
        for i, a in enumerate(names):
            for b in names[i + 1 :]:
                if set(spans[a]) & set(spans[b]):
                    raise ValueError(
                        f"the {a} entries {list(spans[a])} overlap the {b} entries {list(spans[b])}"
                    )
        self._width = max(r.stop for r in spans.values())

    def _check(self, observation: Tensor) -> None:
        if observation.shape[-1] < self._width:
            raise ValueError(
                f"{self!r} reads entries up to {self._width - 1}, the observation has "
                f"{observation.shape[-1]}"
            )

    def _slices(self) -> tuple[slice, slice, slice]:
        p, q, v = self.position_index, self.quaternion_index, self.velocity_index
        return slice(p, p + 2), slice(q, q + 4), slice(v, v + 2)

    def _heading(self, observation: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """``cos psi, sin psi`` and the half-angle pair of the yaw quaternion of each row.

        ``psi`` and ``psi + 2 pi`` give yaw quaternions of opposite sign; the half-angle pair
        carries the sign that makes the heading-free quaternion's ``w >= 0``, so equal states
        at any heading get equal features (and the sign of ``s`` is used for ``s'`` as well,
        which keeps the delta small).
        """
        quat = observation[..., self._slices()[1]]
        psi = _yaw(quat)
        cos_h, sin_h = (psi / 2).cos(), (psi / 2).sin()
        w_free = cos_h * quat[..., 0] + sin_h * quat[..., 3]
        sign = torch.where(w_free < 0, -1.0, 1.0).to(quat.dtype)
        return psi.cos(), psi.sin(), sign * cos_h, sign * sin_h

    def _canonical(self, observation: Tensor, heading, origin: Tensor | None) -> Tensor:
        """``observation`` in the heading frame ``heading`` of a reference state at ``origin``."""
        pos, quat, vel = self._slices()
        cos_p, sin_p, cos_h, sin_h = heading
        out = observation.clone()
        if origin is None:  # the reference state itself: it stands at the origin
            out[..., pos] = 0.0
        else:
            out[..., pos] = _rotate(observation[..., pos] - origin, cos_p, -sin_p)
        out[..., quat] = _yaw_multiply(cos_h, -sin_h, observation[..., quat])
        out[..., vel] = _rotate(observation[..., vel], cos_p, -sin_p)
        return out

    def features(self, observation: Tensor) -> Tensor:
        """``observation`` at the origin, facing +x (see the class docstring)."""
        self._check(observation)
        return self._canonical(observation, self._heading(observation), None)

    def delta(self, observation: Tensor, next_observation: Tensor) -> Tensor:
        """``next_observation`` in the heading frame of ``observation``, minus its features."""
        self._check(observation)
        heading = self._heading(observation)
        origin = observation[..., self._slices()[0]]
        nxt = self._canonical(next_observation, heading, origin)
        return nxt - self._canonical(observation, heading, None)

    def apply(self, observation: Tensor, delta: Tensor) -> Tensor:
        """The world-frame next observation from a heading-frame ``delta``."""
        self._check(observation)
        pos, quat, vel = self._slices()
        cos_p, sin_p, cos_h, sin_h = heading = self._heading(observation)
        local = self._canonical(observation, heading, None) + delta
        out = local.clone()
        out[..., pos] = observation[..., pos] + _rotate(local[..., pos], cos_p, sin_p)
        out[..., quat] = _yaw_multiply(cos_h, sin_h, local[..., quat])
        out[..., vel] = _rotate(local[..., vel], cos_p, sin_p)
        return out

    def apply_std(self, observation: Tensor, std: Tensor) -> Tensor:
        """The std of :meth:`apply` ``(s, d)`` for independent delta entries of std ``std``."""
        self._check(observation)
        pos, quat, vel = self._slices()
        cos_p, sin_p, cos_h, sin_h = self._heading(observation)
        out = std.clone()

        def mixed(a: Tensor, b: Tensor, c: Tensor, s_: Tensor) -> Tensor:
            return (c.square() * a.square() + s_.square() * b.square()).sqrt()

        for span in (pos, vel):
            x, y = std[..., span].unbind(-1)
            out[..., span] = torch.stack([mixed(x, y, cos_p, sin_p), mixed(y, x, cos_p, sin_p)], -1)
        w, x, y, z = std[..., quat].unbind(-1)
        out[..., quat] = torch.stack(
            [
                mixed(w, z, cos_h, sin_h),
                mixed(x, y, cos_h, sin_h),
                mixed(y, x, cos_h, sin_h),
                mixed(z, w, cos_h, sin_h),
            ],
            -1,
        )
        return out

    def config(self) -> dict[str, Any]:
        """Constructor arguments (with ``name``)."""
        return {
            "name": self.name,
            "position_index": self.position_index,
            "quaternion_index": self.quaternion_index,
            "velocity_index": self.velocity_index,
        }


class FramedModel:
    """Mixin of the world models: their normaliser and regression target in :attr:`frame`.

    The model sets ``frame`` (a :class:`StateFrame`) and ``normalizer`` (a
    :class:`~torchrl_ramco.modules.normalizer.Normalizer`); its network reads
    ``frame.features(s)`` and its step returns ``frame.apply(s, delta)``.
    """

    frame: StateFrame

    def fit_normalizer(
        self,
        observation: Tensor,
        action: Tensor,
        next_observation: Tensor,
        reward: Tensor | None = None,
    ) -> None:
        """Fits ``normalizer`` on transitions ``(..., dim)`` (see ``Normalizer.fit``).

        The statistics are those of the frame's features and deltas.
        """
        features = self.frame.features(observation)
        target = features + self.frame.delta(observation, next_observation)
        self.normalizer.fit(features, action, target, reward)

    def delta_target(self, observation: Tensor, next_observation: Tensor) -> Tensor:
        """The normalised regression target of ``(s, s')`` (Eq. 5), in the model's frame."""
        return self.normalizer.normalize("delta", self.frame.delta(observation, next_observation))


#: Frame classes by name, for :func:`make_frame`.
FRAMES: dict[str, type[StateFrame]] = {"identity": StateFrame, "heading": HeadingFrame}


def make_frame(config: dict[str, Any] | StateFrame | None) -> StateFrame:
    """A frame from its :meth:`~StateFrame.config` (``None``: the identity frame).

    Examples:
        >>> make_frame({"name": "heading", "position_index": 0, "quaternion_index": 3,
        ...             "velocity_index": 15})
        HeadingFrame(position_index=0, quaternion_index=3, velocity_index=15)
    """
    if config is None:
        return StateFrame()
    if isinstance(config, StateFrame):
        return config
    args = dict(config)
    name = args.pop("name", "identity")
    if name not in FRAMES:
        raise ValueError(f"unknown frame {name!r}; valid frames: {sorted(FRAMES)}")
    return FRAMES[name](**args)

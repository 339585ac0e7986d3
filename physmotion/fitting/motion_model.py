"""The motion model both fits optimise (paper Table 2; SPEC "Splines", "Rotations").

:class:`KinematicModel`: cubic Hermite splines with a knot every ``knot_every`` (8) frames
carry *offsets* from a fixed base motion (:class:`physmotion.fitting.inputs.InitialMotion`),
all zero at the start, tangents optimised:

* root position ``p_t = base_p_t + o_p(t)`` (m);
* heading ``psi_t = base_psi_t + o_psi(t)`` (rad, unwrapped);
* root tilt ``q_xy_t = base_xy_t exp(o_xy(t))`` (2 components, about the root's own x and
  y axes), root ``q_t = yaw(psi_t) q_xy_t`` (``splines.root_rotation``);
* joint rotations ``q_j,t = base_j,t exp(o_j(t))`` (axis-angle, 23 joints);
* the shape ``beta`` (``physmotion.body.shape``: ``bone_lengths = mean exp(beta @ basis)``), one
  per chunk, and the detector scale ``s`` (one per chunk).

Its forward pass is the :class:`Motion` at the current parameters; :func:`motion_arrays` and
:func:`fitted_motion_datasets` turn a fitted one into a stage's artifact datasets.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import torch

from physmotion.body import skeleton
from physmotion.body.kinematics import forward_kinematics, rest_offsets
from physmotion.body.rotations import Tensor, quat_make_continuous
from physmotion.body.shape import ShapeSpace
from physmotion.fitting.inputs import DTYPE, InitialMotion
from physmotion.fitting.splines import (
    KNOT_EVERY,
    HermiteSpline,
    compose_rotation_offsets,
    root_rotation,
)
from physmotion.io.artifacts import motion_datasets


@dataclass
class Motion:
    """The model's motion at its current parameters (tensors, differentiable)."""

    root_pos: Tensor
    root_quat: Tensor
    yaw: Tensor
    xy_quat: Tensor
    local_quat: Tensor
    bone_lengths: Tensor
    joints: Tensor
    global_quat: Tensor


class KinematicModel(torch.nn.Module):
    """Spline offsets from a base motion, plus ``beta`` and ``s`` (module docstring).

    Args:
        base: the base motion (its root already moved for the initial body).
        shape_space: the shape space (``bone_lengths(beta)``).
        beta0: (B,) initial shape. scale0: initial detector scale ``s``.
        knot_every: frames between spline knots.
    """

    def __init__(
        self,
        base: InitialMotion,
        shape_space: ShapeSpace,
        beta0: Tensor,
        scale0: float,
        knot_every: int = KNOT_EVERY,
    ):
        super().__init__()
        n = base.n_frames
        self.shape_space = shape_space
        self.register_buffer("base_root_pos", base.root_pos.detach().clone())
        self.register_buffer("base_yaw", base.yaw.detach().clone())
        self.register_buffer("base_xy_quat", base.xy_quat.detach().clone())
        self.register_buffer("base_local_quat", base.local_quat.detach().clone())
        self.root_offset = HermiteSpline.zeros(n, (3,), knot_every, dtype=DTYPE)
        self.yaw_offset = HermiteSpline.zeros(n, (), knot_every, dtype=DTYPE)
        self.xy_offset = HermiteSpline.zeros(n, (2,), knot_every, dtype=DTYPE)
        self.joint_offset = HermiteSpline.zeros(n, (skeleton.NUM_BONES, 3), knot_every, dtype=DTYPE)
        self.beta = torch.nn.Parameter(beta0.detach().clone().to(DTYPE))
        self.scale = torch.nn.Parameter(torch.tensor(float(scale0), dtype=DTYPE))

    @property
    def splines(self) -> dict[str, HermiteSpline]:
        """The offset splines by artifact name."""
        return {
            "root_pos": self.root_offset,
            "yaw": self.yaw_offset,
            "root_xy": self.xy_offset,
            "joints": self.joint_offset,
        }

    def forward(self) -> Motion:
        """The motion at the current parameters."""
        root_pos = self.base_root_pos + self.root_offset()
        yaw = self.base_yaw + self.yaw_offset()
        xy = compose_rotation_offsets(self.base_xy_quat, _tilt(self.xy_offset()))
        root_quat = root_rotation(yaw, xy)
        local = compose_rotation_offsets(self.base_local_quat, self.joint_offset())
        bones = self.shape_space.bone_lengths(self.beta)
        joints, glob = forward_kinematics(root_pos, root_quat, local, rest_offsets(bones))
        return Motion(root_pos, root_quat, yaw, xy, local, bones, joints, glob)

    def spline_arrays(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """``{name: (knot_values, tangents)}`` of the offset splines, as numpy copies."""
        return {
            name: (s.knot_values.detach().numpy().copy(), s.tangents.detach().numpy().copy())
            for name, s in self.splines.items()
        }


def motion_arrays(m: Motion) -> dict[str, np.ndarray]:
    """A model motion as numpy arrays for the artifact (quaternions sign-continuous)."""
    return {
        "root_pos": m.root_pos.detach().numpy(),
        "root_quat": quat_make_continuous(m.root_quat.detach(), dim=0).numpy(),
        "local_quat": quat_make_continuous(m.local_quat.detach(), dim=0).numpy(),
        "global_quat": quat_make_continuous(m.global_quat.detach(), dim=0).numpy(),
        "bone_lengths": m.bone_lengths.detach().numpy(),
        "joints": m.joints.detach().numpy(),
        "yaw": m.yaw.detach().numpy(),
        "xy_quat": quat_make_continuous(m.xy_quat.detach(), dim=0).numpy(),
    }


def _tilt(offset_xy: Tensor) -> Tensor:
    return torch.cat([offset_xy, torch.zeros_like(offset_xy[..., :1])], dim=-1)


FITTED_FLOAT64: tuple[str, ...] = ("root/yaw_delta", "shape/beta", "shape/personal_mean", "scale")
"""The datasets of :func:`fitted_motion_datasets` kept in float64."""


def fitted_motion_datasets(
    motion: Mapping[str, np.ndarray], beta: np.ndarray, scale: float
) -> dict[str, tuple[np.ndarray, str]]:
    """A fit's motion datasets: those of every motion stage, ``root/yaw_delta`` and
    ``root/xy_quat`` (as the smooth stage, so a later fit can start from it), ``shape/beta``
    and ``scale``."""
    yaw = motion["yaw"]
    return {
        **motion_datasets(motion),
        "root/yaw_delta": (np.concatenate([yaw[:1], np.diff(yaw)]), "rad"),
        "root/xy_quat": (motion["xy_quat"], "1"),
        "shape/beta": (beta, "1: shape-space coefficients (beta[0] log size)"),
        "scale": (np.asarray(scale), "1: detector 3D scale s"),
    }

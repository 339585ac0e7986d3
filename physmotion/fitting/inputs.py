"""A fit's inputs: the detections and camera, the start motion in the fit's root
parametrisation, and the checks both fits run before fitting (SPEC "Artifacts").

:func:`read_fit_inputs` reads them from a motion artifact (``smooth.h5`` or ``kinfit.h5``) and
``keypoints.h5``, with the shape space and the pose prior; every tensor is float64
(:data:`DTYPE`).
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass

import numpy as np
import torch

from physmotion.body.rotations import Tensor, quat_make_continuous, quat_normalize, split_yaw
from physmotion.body.shape import ShapeSpace, personal_shape_space
from physmotion.errors import InputError
from physmotion.fitting.losses import keypoint_weights
from physmotion.fitting.pose_prior import PosePrior
from physmotion.fitting.splines import unwrap_yaw
from physmotion.io.artifacts import CAMERA_KEYS, Artifact, artifact_fps

_LOG = logging.getLogger(__name__)

DTYPE = torch.float64
"""The fits run in float64 (SPEC: float32 stalls on this problem)."""


@dataclass
class Detections:
    """One chunk's detections and camera as float64 tensors (SPEC "Artifacts").

    Attributes:
        keypoints2d: (T, 24, 2) px. keypoints3d: (T, 24, 3) camera frame, pelvis-relative, up
            to scale. confidence: (T, 24). K, R: (3, 3); t: (3,). trajectory3d: (T, 24, 3)
            world-frame 3D detections in metres (backend ``trajectory``), or None. NaN entries
            are allowed (masked by the losses).
    """

    keypoints2d: Tensor
    keypoints3d: Tensor
    confidence: Tensor
    K: Tensor
    R: Tensor
    t: Tensor
    trajectory3d: Tensor | None = None

    @property
    def n_frames(self) -> int:
        return int(self.keypoints2d.shape[0])

    @classmethod
    def from_arrays(cls, **arrays: np.ndarray | None) -> Detections:
        """From numpy arrays named like the fields (``trajectory3d`` may be None)."""
        return cls(
            **{
                k: None if v is None else torch.as_tensor(np.asarray(v), dtype=DTYPE)
                for k, v in arrays.items()
            }
        )


@dataclass
class InitialMotion:
    """The smooth stage's motion in the fit's root parametrisation (float64 tensors).

    Attributes:
        root_pos: (T, 3) m. yaw: (T,) unwrapped heading (rad). xy_quat: (T, 4) root tilt.
        local_quat: (T, 23, 4). bone_lengths: (23,) m, the body the motion was built for.
    """

    root_pos: Tensor
    yaw: Tensor
    xy_quat: Tensor
    local_quat: Tensor
    bone_lengths: Tensor

    @property
    def n_frames(self) -> int:
        return int(self.root_pos.shape[0])

    @classmethod
    def from_arrays(
        cls,
        root_pos: np.ndarray,
        local_quat: np.ndarray,
        bone_lengths: np.ndarray,
        yaw_delta: np.ndarray | None = None,
        xy_quat: np.ndarray | None = None,
        root_quat: np.ndarray | None = None,
    ) -> InitialMotion:
        """From the smooth stage's arrays: ``root/yaw_delta`` + ``root/xy_quat``, or (if those
        are absent) the yaw split of ``root_quat``."""
        if yaw_delta is not None and xy_quat is not None:
            yaw = unwrap_yaw(torch.as_tensor(np.asarray(yaw_delta), dtype=DTYPE))
            xy = quat_normalize(torch.as_tensor(np.asarray(xy_quat), dtype=DTYPE))
        elif root_quat is not None:
            yaw_w, xy = split_yaw(torch.as_tensor(np.asarray(root_quat), dtype=DTYPE))
            yaw = torch.as_tensor(np.unwrap(yaw_w.numpy()), dtype=DTYPE)
        else:
            raise ValueError("fit inputs: need root/yaw_delta and root/xy_quat, or root_quat")
        local = quat_normalize(torch.as_tensor(np.asarray(local_quat), dtype=DTYPE))
        return cls(
            root_pos=torch.as_tensor(np.asarray(root_pos), dtype=DTYPE),
            yaw=yaw,
            xy_quat=quat_make_continuous(xy, dim=0),
            local_quat=quat_make_continuous(local, dim=0),
            bone_lengths=torch.as_tensor(np.asarray(bone_lengths), dtype=DTYPE),
        )


def check_fit_inputs(
    init: InitialMotion, det: Detections, min_confidence: float, desc: str, min_frames: int
) -> tuple[int, int]:
    """The counted keypoints (2D, 3D) of a chunk a fit can use.

    Raises:
        InputError: detection and motion frame counts differ, fewer than ``min_frames``
            frames, or no keypoint counts.
    """
    n = init.n_frames
    if det.n_frames != n:
        raise InputError(f"{desc}: {det.n_frames} detection frames for a {n}-frame motion")
    if n < min_frames:
        raise InputError(f"{desc}: need at least {min_frames} frames, got {n}")
    n2d, n3d = count_keypoints(det, min_confidence)
    if n2d == 0 and n3d == 0:
        raise InputError(
            f"{desc}: no keypoint has confidence >= {min_confidence} and finite coordinates; "
            "nothing to fit (lower kinfit.min_confidence or check the detections)"
        )
    return n2d, n3d


def count_keypoints(det: Detections, min_confidence: float) -> tuple[int, int]:
    """Counted keypoints (confidence >= ``min_confidence``, finite) in 2D and in 3D."""
    w2, _ = keypoint_weights(det.keypoints2d, det.confidence, min_confidence)
    w3, _ = keypoint_weights(det.keypoints3d, det.confidence, min_confidence)
    return int((w2 > 0).sum()), int((w3 > 0).sum())


@dataclass
class FitInputs:
    """What a fit stage reads: its start motion's artifact, the detections, the priors."""

    source: Artifact
    fps: float
    motion: InitialMotion
    det: Detections
    camera_source: Artifact
    shape_space: ShapeSpace
    pose_prior: PosePrior | None
    desc: str


def read_fit_inputs(
    motion_path: str | os.PathLike,
    keypoints_path: str | os.PathLike,
    shape_space_path: str | os.PathLike,
    pose_prior_path: str | os.PathLike | None,
    stage: str,
    fps: float | None = None,
    log: logging.Logger | None = None,
    body: str = "shape_space",
) -> FitInputs:
    """A fit's inputs: the motion (smooth.h5 or kinfit.h5, with ``root/yaw_delta`` and
    ``root/xy_quat`` where present), the detections with the camera (the motion artifact's,
    else the keypoints'), the shape space and pose prior; ``desc`` names the chunk.

    ``body: detected`` (``kinfit.body``): the shape space is replaced by the one-body space of
    the motion artifact's ``shape/personal_mean`` (a kinfit.h5 made so) or else its
    ``bone_lengths`` (:func:`physmotion.body.shape.personal_shape_space`).

    Raises:
        InputError: the two artifacts' frame rates differ.
    """
    src = Artifact(motion_path)
    kp = Artifact(keypoints_path)
    in_fps = artifact_fps(src, fps, log or _LOG)
    if abs(kp.fps - in_fps) > 1e-9:
        raise InputError(f"{keypoints_path}: fps {kp.fps} differs from {motion_path}'s {in_fps}")
    motion = InitialMotion.from_arrays(
        src.read("root_pos"),
        src.read("local_quat"),
        src.read("bone_lengths"),
        yaw_delta=src.read("root/yaw_delta") if "root/yaw_delta" in src else None,
        xy_quat=src.read("root/xy_quat") if "root/xy_quat" in src else None,
        root_quat=src.read("root_quat"),
    )
    camera_src = src if all(k in src for k in CAMERA_KEYS[:3]) else kp
    det = Detections.from_arrays(
        keypoints2d=kp.read("keypoints2d"),
        keypoints3d=kp.read("keypoints3d"),
        confidence=kp.read("confidence"),
        K=camera_src.read("camera/K"),
        R=camera_src.read("camera/R"),
        t=camera_src.read("camera/t").reshape(3),
        trajectory3d=kp.read("trajectory3d") if "trajectory3d" in kp else None,
    )
    chunk = "/".join(str(src.attrs[k]) for k in ("subject", "sequence", "chunk") if k in src.attrs)
    shape_space = ShapeSpace.load(shape_space_path)
    if body == "detected":
        name = "shape/personal_mean" if "shape/personal_mean" in src else "bone_lengths"
        shape_space = personal_shape_space(shape_space, src.read(name))
    return FitInputs(
        source=src,
        fps=in_fps,
        motion=motion,
        det=det,
        camera_source=camera_src,
        shape_space=shape_space,
        pose_prior=PosePrior.load(pose_prior_path) if pose_prior_path is not None else None,
        desc=f"{stage} {chunk}".strip(),
    )

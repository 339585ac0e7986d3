"""What a chunk's render draws (docs/report.md "Renders"): the ``Scene`` read from the
chunk's artifacts, and the video behind the camera panel of a video chunk.

``chunk_scene`` reads the skeletons (ground truth, kinematic and physics fit), the physics
fit's contact points, forces and contact variable, its body weight and camera, and the 2D
detections; physmotion.report.render draws it.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from physmotion.body import contacts, skeleton
from physmotion.cameras import camera as cam_mod
from physmotion.errors import InputError
from physmotion.evaluation.feet import fit_mass_and_gravity
from physmotion.io.artifacts import Artifact, ArtifactError, chunk_title


@dataclass
class VideoBackground:
    """The video behind the camera panel: ``frame_of[i]`` is the video frame shown at artifact
    frame ``i``; frames are undistorted with ``K`` and ``distortion`` so that the pinhole
    reprojection of the fit lines up with them."""

    path: str
    frame_of: np.ndarray
    K: np.ndarray
    distortion: np.ndarray


class VideoFrames:
    """Sequential reader of a ``VideoBackground``: undistorted, cropped to the panel's window
    and scaled so its height is at most ``max_height`` px (the panel is smaller than that)."""

    def __init__(
        self, bg: VideoBackground, window: tuple[float, float, float, float], max_height: int
    ):
        import cv2

        self._cv2 = cv2
        self.bg = bg
        self.cap = cv2.VideoCapture(bg.path)
        if not self.cap.isOpened():
            raise InputError(f"{bg.path}: render: cannot open the video behind the camera view")
        self.next_index = 0
        self.current: np.ndarray | None = None
        u0, u1, v0, v1 = window
        self.cols = (max(0, math.floor(u0 + 0.5)), math.ceil(u1 + 0.5))
        self.rows = (max(0, math.floor(v0 + 0.5)), math.ceil(v1 + 0.5))
        self.max_height = max_height

    def frame(self, index: int) -> np.ndarray | None:
        """RGB crop of video frame ``index`` (frames must be asked for in increasing order)."""
        cv2 = self._cv2
        while self.next_index <= index:
            ok, bgr = self.cap.read()
            if not ok:
                return self.current
            self.next_index += 1
            if self.next_index - 1 == index:
                img = cv2.undistort(bgr, self.bg.K, self.bg.distortion)
                img = img[self.rows[0] : self.rows[1], self.cols[0] : self.cols[1]]
                if img.shape[0] > self.max_height:
                    f = self.max_height / img.shape[0]
                    img = cv2.resize(img, None, fx=f, fy=f, interpolation=cv2.INTER_AREA)
                self.current = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        return self.current

    def extent(self) -> tuple[float, float, float, float]:
        """imshow extent (left, right, bottom, top) in pixel coordinates."""
        return (self.cols[0] - 0.5, self.cols[1] - 0.5, self.rows[1] - 0.5, self.rows[0] - 0.5)

    def close(self) -> None:
        self.cap.release()


@dataclass
class Scene:
    """Everything one render draws, per artifact frame (SI units, world frame).

    Attributes:
        joints: stage -> (T, 24, 3) joints (``gt`` optional; the physics fit required).
        points, forces, contact: the physics fit's (T, 8, 3) contact points, forces (N) and
            (T, 8) contact variable c.
        body_weight_N: m g of the fitted body (the force arrows' scale).
        K, R, t, image_size: the camera of the 2D panel.
        keypoints2d, confidence: (T, 24, 2) px detections and (T, 24) confidence.
        fps: the artifacts' frame rate; title: the chunk's name; ground_z: the ground height.
        video: the video behind the camera panel (video datasets), else None.
    """

    joints: dict[str, np.ndarray]
    points: np.ndarray
    forces: np.ndarray
    contact: np.ndarray
    body_weight_N: float
    camera: cam_mod.Camera
    keypoints2d: np.ndarray
    confidence: np.ndarray
    fps: float
    title: str = ""
    ground_z: float = 0.0
    video: VideoBackground | None = None

    @property
    def frames(self) -> int:
        return int(self.joints["physfit"].shape[0])

    def reference(self) -> np.ndarray:
        """(T, 24, 3) the joints the views follow and face: the ground truth if present."""
        return self.joints.get("gt", self.joints["physfit"])


def _read_motion(art: Artifact, frames: int) -> np.ndarray:
    j = art.read("joints")
    if j.shape != (frames, skeleton.NUM_JOINTS, 3):
        raise ArtifactError(
            f"{art.path}: joints {j.shape}, expected ({frames}, {skeleton.NUM_JOINTS}, 3)"
        )
    return np.asarray(j, dtype=np.float64)


def chunk_scene(
    ingest: str | os.PathLike | None,
    kinfit: str | os.PathLike | None,
    physfit: str | os.PathLike,
    keypoints: str | os.PathLike,
) -> Scene:
    """Read one chunk's artifacts into a ``Scene`` (``ingest``/``kinfit`` may be None: that
    skeleton is left out). A missing file or dataset is an ArtifactError naming both."""
    phys = Artifact(physfit)
    frames = int(phys.read("joints").shape[0])
    joints = {}
    for stage, path in (("gt", ingest), ("kinfit", kinfit)):
        if path is not None:
            art = Artifact(path)
            if art.fps != phys.fps:
                raise ArtifactError(f"{art.path}: fps {art.fps} differs from {phys.path}'s")
            joints[stage] = _read_motion(art, frames)
    joints["physfit"] = _read_motion(phys, frames)
    forces = np.asarray(phys.read("contact/forces"), dtype=np.float64)
    points = np.asarray(phys.read("contact/points"), dtype=np.float64)
    c = np.asarray(phys.read("contact/c"), dtype=np.float64)
    for name, arr, shape in (
        ("contact/forces", forces, (frames, contacts.NUM_CONTACTS, 3)),
        ("contact/points", points, (frames, contacts.NUM_CONTACTS, 3)),
        ("contact/c", c, (frames, contacts.NUM_CONTACTS)),
    ):
        if arr.shape != shape:
            raise ArtifactError(f"{phys.path}: {name} {arr.shape}, expected {shape}")
    mass, gravity = fit_mass_and_gravity(phys)
    weight = mass * gravity
    size = tuple(int(v) for v in phys.read("camera/image_size"))
    camera = cam_mod.Camera(
        K=np.asarray(phys.read("camera/K"), dtype=np.float64),
        R=np.asarray(phys.read("camera/R"), dtype=np.float64),
        t=np.asarray(phys.read("camera/t"), dtype=np.float64),
        image_size=(size[0], size[1]),
    )
    kp = Artifact(keypoints)
    k2d = np.asarray(kp.read("keypoints2d"), dtype=np.float64)
    conf = np.asarray(kp.read("confidence"), dtype=np.float64)
    if k2d.shape != (frames, skeleton.NUM_JOINTS, 2) or conf.shape != (frames, skeleton.NUM_JOINTS):
        raise ArtifactError(
            f"{kp.path}: keypoints2d {k2d.shape} / confidence {conf.shape} do not match the "
            f"{frames} frames of {phys.path}"
        )
    ground_z = 0.0
    if ingest is not None:
        ground_z = float(Artifact(ingest).config.get("ground_offset_m", 0.0) or 0.0)
    video = None
    if "video_path" in kp.attrs:  # a video chunk: its frames behind the camera view
        video_fps = float(kp.attrs["video_fps"])
        start = int(kp.attrs.get("chunk_start", 0))
        frame_of = np.round((start + np.arange(frames)) / float(phys.fps) * video_fps)
        video = VideoBackground(
            path=str(kp.attrs["video_path"]),
            frame_of=frame_of.astype(np.int64),
            K=camera.K,
            distortion=np.asarray(kp.read("camera/distortion"), dtype=np.float64),
        )
    return Scene(
        joints=joints,
        points=points,
        forces=forces,
        contact=c,
        body_weight_N=weight,
        camera=camera,
        keypoints2d=k2d,
        confidence=conf,
        fps=float(phys.fps),
        title=chunk_title(phys),
        ground_z=ground_z,
        video=video,
    )

"""Pose detectors on video frames: the common per-frame result and the BlazePose backend.

A detector is an object with ``layout`` (a :mod:`physmotion.keypoints.layouts` name),
``process(rgb)``
returning a :class:`FrameLandmarks` or ``None`` (no person in the frame), and ``close()``.
:func:`detect_video` runs one over a video and stacks the results; frames without a person get
NaN coordinates and confidence 0.

``blazepose``: MediaPipe's BlazePose *full* model (``model_complexity=1``, the one that ships
inside the mediapipe wheel and runs offline) through the legacy ``solutions.pose`` API in
video mode: after the first detection the landmark model tracks the person from the previous
frame's landmarks, and the person detector runs again only when tracking is lost, keeping its
best-scoring person. So the backend follows one person; which one, when several are visible,
is the detector's choice at (re)acquisition (the ``onnx`` backend chooses the largest, most
central box instead). Output: 33 landmarks in pixels, the model's metric world landmarks
(hip-centred, axes along the camera's), and the landmark visibility as the confidence.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from physmotion.errors import InputError
from physmotion.io.video import iter_frames, probe_video
from physmotion.keypoints.layouts import get_layout


@dataclass(frozen=True)
class FrameLandmarks:
    """One frame's detection: ``image`` (K, 2) pixels, ``world`` (K, 3) metres in camera-aligned
    axes relative to the hips (NaN if the model has no 3D), ``confidence`` (K,) in [0, 1]."""

    image: np.ndarray
    world: np.ndarray
    confidence: np.ndarray


class PoseDetector(Protocol):
    layout: str

    def process(self, rgb: np.ndarray) -> FrameLandmarks | None: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class VideoDetections:
    """Per-frame detections of a video segment, in the detector's layout.

    ``image`` (T, K, 2) px, ``world`` (T, K, 3) m, ``confidence`` (T, K), ``frames`` (T,) the
    video frame indices, ``fps`` the video's rate, ``image_size`` (width, height)."""

    layout: str
    image: np.ndarray
    world: np.ndarray
    confidence: np.ndarray
    frames: np.ndarray
    fps: float
    image_size: tuple[int, int]


class BlazePoseDetector:
    """MediaPipe BlazePose full (legacy ``solutions.pose``, video mode)."""

    layout = "blazepose33"

    def __init__(self, smooth_landmarks: bool = True, min_detection_confidence: float = 0.5):
        try:
            import mediapipe as mp
        except ImportError as exc:  # pragma: no cover - a broken install
            raise InputError(
                "keypoints backend blazepose needs mediapipe 0.10.14 (envs/requirements.txt)"
            ) from exc
        if not hasattr(mp, "solutions"):
            raise InputError(
                f"mediapipe {mp.__version__} has no `solutions.pose` (removed in 0.10.30): "
                "install mediapipe==0.10.14"
            )
        # Registers the heatmap-refinement options before the graph is built: without it the
        # Python API drops the graph's kernel 7 and the calculator runs its default 9, so the
        # landmarks (by up to 8 px) would depend on what was imported first (docs/pose-models.md)
        import mediapipe.calculators.util.refine_landmarks_from_heatmap_calculator_pb2

        self._pose = mp.solutions.pose.Pose(
            static_image_mode=False,
            model_complexity=1,
            smooth_landmarks=smooth_landmarks,
            enable_segmentation=False,
            min_detection_confidence=min_detection_confidence,
            min_tracking_confidence=0.5,
        )

    def process(self, rgb: np.ndarray) -> FrameLandmarks | None:
        result = self._pose.process(np.ascontiguousarray(rgb))
        if result.pose_landmarks is None:
            return None
        h, w = rgb.shape[:2]
        lm = result.pose_landmarks.landmark
        # normalised image coordinates -> OpenCV pixels (pixel centres at integers)
        image = np.array([[p.x * w - 0.5, p.y * h - 0.5] for p in lm])
        conf = np.array([p.visibility for p in lm])
        world = np.array([[p.x, p.y, p.z] for p in result.pose_world_landmarks.landmark])
        return FrameLandmarks(image=image, world=world, confidence=np.clip(conf, 0.0, 1.0))

    def close(self) -> None:
        self._pose.close()

    def __enter__(self) -> BlazePoseDetector:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def make_detector(backend: str, options: dict[str, Any] | None = None) -> PoseDetector:
    """The detector of keypoints backend ``backend`` (``blazepose`` or ``onnx``)."""
    options = dict(options or {})
    if backend == "blazepose":
        return BlazePoseDetector(**options)
    if backend == "onnx":
        from physmotion.keypoints.detectors.onnx import OnnxPoseDetector

        return OnnxPoseDetector(**options)
    raise InputError(f"keypoints.backend: '{backend}' is not a video backend (blazepose, onnx)")


def detect_video(
    detector: PoseDetector,
    path: str | os.PathLike,
    start: int = 0,
    stop: int | None = None,
    progress: Callable[[int], None] | None = None,
) -> VideoDetections:
    """Run ``detector`` on frames ``start <= i < stop`` of a video, in order.

    Frames with no person: NaN coordinates, confidence 0. ``progress(n)`` is called after each
    frame with the number done.
    """
    info = probe_video(path)
    stop = info.n_frames if stop is None else min(stop, info.n_frames)
    K = get_layout(detector.layout).num_keypoints
    n = stop - start
    image = np.full((n, K, 2), np.nan)
    world = np.full((n, K, 3), np.nan)
    conf = np.zeros((n, K))
    for i, (_, rgb) in enumerate(iter_frames(path, start, stop)):
        found = detector.process(rgb)
        if found is not None:
            image[i], world[i], conf[i] = found.image, found.world, found.confidence
        if progress is not None:
            progress(i + 1)
    return VideoDetections(
        layout=detector.layout,
        image=image,
        world=world,
        confidence=conf,
        frames=np.arange(start, stop),
        fps=info.fps,
        image_size=(info.width, info.height),
    )

"""The ``blazepose`` pose detector, a :class:`~physmotion.keypoints.detectors.base.PoseDetector`.

MediaPipe's BlazePose *full* model (``model_complexity=1``, the one that ships
inside the mediapipe wheel and runs offline) through the legacy ``solutions.pose`` API in
video mode: after the first detection the landmark model tracks the person from the previous
frame's landmarks, and the person detector runs again only when tracking is lost, keeping its
best-scoring person. So the backend follows one person; which one, when several are visible,
is the detector's choice at (re)acquisition (the ``onnx`` backend chooses the largest, most
central box instead). Output: 33 landmarks in pixels, the model's metric world landmarks
(hip-centred, axes along the camera's), and the landmark visibility as the confidence.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from physmotion.errors import InputError
from physmotion.keypoints.detectors.base import FrameLandmarks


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

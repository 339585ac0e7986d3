"""The video keypoints backends by name: ``blazepose`` (mediapipe) and ``onnx`` (onnxruntime)."""

from __future__ import annotations

from typing import Any

from physmotion.errors import InputError
from physmotion.keypoints.detectors.base import PoseDetector
from physmotion.keypoints.detectors.blazepose import BlazePoseDetector
from physmotion.keypoints.detectors.onnx import OnnxPoseDetector

VIDEO_BACKENDS: tuple[str, ...] = ("blazepose", "onnx")


def make_detector(backend: str, options: dict[str, Any] | None = None) -> PoseDetector:
    """The detector of keypoints backend ``backend`` (``blazepose`` or ``onnx``)."""
    options = dict(options or {})
    if backend == "blazepose":
        return BlazePoseDetector(**options)
    if backend == "onnx":
        return OnnxPoseDetector(**options)
    raise InputError(f"keypoints.backend: '{backend}' is not a video backend (blazepose, onnx)")

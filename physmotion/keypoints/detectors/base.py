"""What every pose detector shares: the per-frame result, the detector interface, and a run
over a video.

A detector is an object with ``layout`` (a :mod:`physmotion.keypoints.layouts` name),
``process(rgb)`` returning a :class:`FrameLandmarks` or ``None`` (no person in the frame), and
``close()``: the ``blazepose`` backend (:mod:`physmotion.keypoints.detectors.blazepose`) and the
``onnx`` backend (:mod:`physmotion.keypoints.detectors.onnx`). :func:`detect_video` runs one over
a video and stacks the results into :class:`VideoLandmarks`; frames without a person get NaN
coordinates and confidence 0.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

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
    """A pose detector: its keypoint ``layout``, one frame's landmarks (None: no person)."""

    layout: str

    def process(self, rgb: np.ndarray) -> FrameLandmarks | None: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class VideoLandmarks:
    """A detector's landmarks on every frame of a video segment (:class:`FrameLandmarks`
    stacked over frames), in the detector's layout.

    ``image`` (T, K, 2) px, ``world`` (T, K, 3) m, ``confidence`` (T, K), ``frames`` (T,) the
    video frame indices, ``fps`` the video's rate, ``image_size`` (width, height)."""

    layout: str
    image: np.ndarray
    world: np.ndarray
    confidence: np.ndarray
    frames: np.ndarray
    fps: float
    image_size: tuple[int, int]


def detect_video(
    detector: PoseDetector,
    path: str | os.PathLike,
    start: int = 0,
    stop: int | None = None,
    progress: Callable[[int], None] | None = None,
) -> VideoLandmarks:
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
    return VideoLandmarks(
        layout=detector.layout,
        image=image,
        world=world,
        confidence=conf,
        frames=np.arange(start, stop),
        fps=info.fps,
        image_size=(info.width, info.height),
    )

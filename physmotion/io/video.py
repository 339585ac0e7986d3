"""Video files in: probing, frame decoding with OpenCV, frame timing.

Frame ``i`` of a video is taken at ``i / fps`` seconds (constant frame rate: the container's
nominal rate, as OpenCV reports it). Decoding reads the frames in order; a file that OpenCV
cannot open, that reports no frames or no rate, or that ends before its header's frame count
is an ``InputError`` naming the file.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass

import cv2
import numpy as np

from physmotion.errors import InputError


@dataclass(frozen=True)
class VideoInfo:
    """What the container says about a video.

    Attributes:
        path: the file.
        fps: nominal frame rate (frames per second).
        n_frames: frame count from the header (OpenCV's estimate for some containers).
        width, height: frame size in pixels.
    """

    path: str
    fps: float
    n_frames: int
    width: int
    height: int

    @property
    def duration_s(self) -> float:
        return self.n_frames / self.fps

    def frame_times(self) -> np.ndarray:
        """(n_frames,) timestamp of every frame in seconds, ``i / fps``."""
        return np.arange(self.n_frames) / self.fps


def _open(path: str | os.PathLike) -> cv2.VideoCapture:
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise InputError(f"{path}: video file not found (check the sample sheet's `file` column)")
    cap = cv2.VideoCapture(path)
    if not cap.isOpened():
        cap.release()
        raise InputError(
            f"{path}: OpenCV cannot open this video (corrupt, truncated, or a codec its FFmpeg "
            "lacks): re-encode it, e.g. `ffmpeg -i in -c:v libx264 out.mp4`"
        )
    return cap


def probe_video(path: str | os.PathLike) -> VideoInfo:
    """Read a video's header; ``InputError`` naming the file if it is unusable."""
    cap = _open(path)
    try:
        fps = float(cap.get(cv2.CAP_PROP_FPS))
        n = round(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        ok, _ = cap.read()
    finally:
        cap.release()
    if not ok or n <= 0 or width <= 0 or height <= 0:
        raise InputError(
            f"{os.fspath(path)}: no decodable frame (header says {n} frames of {width}x{height}): "
            "the file is corrupt or not a video"
        )
    if not np.isfinite(fps) or fps <= 0:
        raise InputError(
            f"{os.fspath(path)}: the container gives no frame rate: set the sheet column `fps`"
        )
    return VideoInfo(os.fspath(path), fps, n, width, height)


def iter_frames(
    path: str | os.PathLike, start: int = 0, stop: int | None = None
) -> Iterator[tuple[int, np.ndarray]]:
    """Yield ``(index, rgb)`` for frames ``start <= index < stop`` (uint8, H x W x 3, RGB).

    Frames are decoded in order from the first (seeking is not frame-exact in every codec).
    A video that ends before ``stop`` (or, with ``stop=None``, before its header's frame count)
    is an ``InputError``: its last frames are missing.
    """
    info = probe_video(path)
    stop = info.n_frames if stop is None else stop
    cap = _open(path)
    try:
        index = 0
        while index < stop:
            ok, bgr = cap.read()
            if not ok:
                raise InputError(
                    f"{info.path}: decoding stopped at frame {index} of {stop} (truncated or "
                    "corrupt file): re-encode it, or cut the sheet row to the frames that decode"
                )
            if index >= start:
                yield index, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            index += 1
    finally:
        cap.release()

"""MediaPipe's landmark smoothing filters (util/filtering), as the ``onnx`` backend
(:mod:`physmotion.keypoints.detectors.onnx`) uses them for the tracking ROI and, with
``smooth_landmarks``, its output."""

from __future__ import annotations

import math

import numpy as np


class LowPassFilter:
    """MediaPipe's LowPassFilter, elementwise over an array: the first value passes, then
    ``alpha * value + (1 - alpha) * previous output``."""

    def __init__(self) -> None:
        self.raw: np.ndarray | None = None
        self.stored: np.ndarray | None = None

    def apply(self, value: np.ndarray, alpha: np.ndarray | float) -> np.ndarray:
        value = np.asarray(value, dtype=np.float64)
        out = value if self.stored is None else alpha * value + (1.0 - alpha) * self.stored
        self.raw, self.stored = value, out
        return out


class OneEuroFilter:
    """MediaPipe's OneEuroFilter (util/filtering), elementwise over an array of coordinates.

    The cutoff frequency grows with the filtered speed: ``min_cutoff + beta * |speed|``, the
    speed in ``value_scale`` units per second (MediaPipe: 1 / the person's size in pixels, so
    the filter is scale invariant). Timestamps in integer microseconds, as MediaPipe's packets;
    the rate starts at ``frequency`` and is then measured from consecutive timestamps.
    """

    def __init__(self, min_cutoff: float, beta: float, derivate_cutoff: float = 1.0):
        self.min_cutoff, self.beta, self.derivate_cutoff = min_cutoff, beta, derivate_cutoff
        self.reset()

    def reset(self) -> None:
        self.frequency = 30.0
        self.last_time_ns = 0
        self.x = LowPassFilter()
        self.dx = LowPassFilter()

    def _alpha(self, cutoff: np.ndarray | float) -> np.ndarray | float:
        te = 1.0 / self.frequency
        tau = 1.0 / (2 * math.pi * cutoff)
        return 1.0 / (1.0 + tau / te)

    def apply(self, time_us: int, value_scale: float, value: np.ndarray) -> np.ndarray:
        value = np.asarray(value, dtype=np.float64)
        time_ns = int(time_us) * 1000
        if self.last_time_ns >= time_ns:
            return value
        if self.last_time_ns != 0 and time_ns != 0:
            self.frequency = 1.0 / ((time_ns - self.last_time_ns) * 1e-9)
        self.last_time_ns = time_ns
        if self.x.raw is None:
            speed = np.zeros_like(value)
        else:
            speed = (value - self.x.raw) * value_scale * self.frequency
        smoothed_speed = self.dx.apply(speed, self._alpha(self.derivate_cutoff))
        cutoff = self.min_cutoff + self.beta * np.abs(smoothed_speed)
        return self.x.apply(value, self._alpha(cutoff))

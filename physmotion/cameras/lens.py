"""Lens models: how a real lens moves the ideal pinhole pixels of a :class:`Camera`.

Two models, each with the same three operations (:class:`Lens`):

* :class:`OpenCVLens`: OpenCV's ``k1 k2 p1 p2 [k3]`` (Pose2Sim calibrations, and the
  no-distortion lens of simulated and floor-estimated cameras: all coefficients 0);
* :class:`H36MLens`: Human3.6M's own model (its MATLAB code and VideoPose3D's
  ``project_to_2d``). With ``(x, y) = X_cam[:2] / X_cam[2]`` and ``r2 = x^2 + y^2``,

      d = (x, y) (1 + k1 r2 + k2 r2^2 + k3 r2^3 + p1 x + p2 y) + (p1, p2) r2,
      pixel = f * d + c.

  The tangential part is not OpenCV's (``2 p1 x y + p2 (r2 + 2 x^2)``, ...); no OpenCV
  coefficients reproduce it exactly, so OpenCV functions get :func:`opencv_approximation`.

Every keypoint the fits see is an ideal pinhole pixel of the camera's ``K`` (undistorted):
``distort`` gives the pixels of the real image, ``undistort`` takes them back.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np

UNDISTORT_ITERATIONS = 20
"""Fixed-point iterations inverting Human3.6M's model (sub-0.01 px within its images)."""


class Lens(Protocol):
    """A lens model: camera-frame points to real pixels and real pixels back to pinhole ones."""

    @property
    def opencv_coefficients(self) -> np.ndarray:
        """OpenCV ``k1 k2 p1 p2 [k3]`` (exact or closest) for OpenCV functions and artifacts."""
        ...

    def distort(self, points_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
        """(..., 3) camera-frame points -> (..., 2) pixels of the real (distorted) image."""
        ...

    def undistort(self, pixels: np.ndarray, K: np.ndarray) -> np.ndarray:
        """(..., 2) distorted pixels -> the ideal pinhole pixels of ``K``; NaN stays NaN."""
        ...


@dataclass(frozen=True)
class OpenCVLens:
    """OpenCV's lens model with ``coefficients`` k1, k2, p1, p2[, k3] (all 0: no distortion)."""

    coefficients: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(4))

    @property
    def opencv_coefficients(self) -> np.ndarray:
        return self.coefficients

    def distort(self, points_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
        pts = np.asarray(points_cam, dtype=np.float64)
        zero = np.zeros(3)
        uv, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), zero, zero, K, self.coefficients)
        return uv.reshape((*pts.shape[:-1], 2))

    def undistort(self, pixels: np.ndarray, K: np.ndarray) -> np.ndarray:
        pixels = np.asarray(pixels, dtype=np.float64)
        if not np.any(self.coefficients):
            return pixels.copy()
        flat = pixels.reshape(-1, 2)
        out = np.full_like(flat, np.nan)
        ok = np.isfinite(flat).all(axis=1)
        if ok.any():
            und = cv2.undistortPoints(flat[ok].reshape(-1, 1, 2), K, self.coefficients, P=K)
            out[ok] = und.reshape(-1, 2)
        return out.reshape(pixels.shape)


def _factor_and_r2(xy: np.ndarray, k: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``1 + k1 r2 + k2 r2^2 + k3 r2^3 + p1 x + p2 y`` and ``r2``, each (..., 1)."""
    r2 = np.sum(xy**2, axis=-1, keepdims=True)
    tangential = np.sum(p * xy, axis=-1, keepdims=True)
    return 1.0 + k[0] * r2 + k[1] * r2**2 + k[2] * r2**3 + tangential, r2


def distort_normalized(xy: np.ndarray, radial: np.ndarray, tangential: np.ndarray) -> np.ndarray:
    """(..., 2) ideal normalised image coordinates ``X/Z, Y/Z`` -> distorted ones (Human3.6M's
    model, module docstring)."""
    xy = np.asarray(xy, dtype=np.float64)
    p = np.asarray(tangential, dtype=np.float64)
    factor, r2 = _factor_and_r2(xy, np.asarray(radial, dtype=np.float64), p)
    return xy * factor + p * r2


def undistort_normalized(
    xy_distorted: np.ndarray, radial: np.ndarray, tangential: np.ndarray
) -> np.ndarray:
    """The inverse of :func:`distort_normalized` by fixed-point iteration (as OpenCV inverts
    its model); sub-0.01-px within the Human3.6M images."""
    xy_d = np.asarray(xy_distorted, dtype=np.float64)
    k = np.asarray(radial, dtype=np.float64)
    p = np.asarray(tangential, dtype=np.float64)
    xy = xy_d.copy()
    for _ in range(UNDISTORT_ITERATIONS):
        factor, r2 = _factor_and_r2(xy, k, p)
        xy = (xy_d - p * r2) / factor
    return xy


def opencv_approximation(radial: np.ndarray, tangential: np.ndarray) -> np.ndarray:
    """OpenCV ``k1 k2 p1 p2 k3`` closest to the Human3.6M model: the radial terms are the same;
    OpenCV's ``p1 = p2_h36m / 2``, ``p2 = p1_h36m / 2`` match every tangential term but a
    ``(p1, p2) r2 / 2`` (under 0.3 px in these images). For OpenCV functions only (the render's
    undistorted video background); keypoints use the exact model."""
    k = np.asarray(radial, dtype=np.float64)
    p = np.asarray(tangential, dtype=np.float64)
    return np.array([k[0], k[1], 0.5 * p[1], 0.5 * p[0], k[2]])


@dataclass(frozen=True)
class H36MLens:
    """Human3.6M's lens model: ``radial`` k1 k2 k3 and ``tangential`` p1 p2 (module docstring)."""

    radial: np.ndarray
    tangential: np.ndarray

    @property
    def opencv_coefficients(self) -> np.ndarray:
        return opencv_approximation(self.radial, self.tangential)

    def distort(self, points_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
        x_cam = np.asarray(points_cam, dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = x_cam[..., :2] / x_cam[..., 2:3]
        d = distort_normalized(xy, self.radial, self.tangential)
        return d * np.array([K[0, 0], K[1, 1]]) + K[:2, 2]

    def undistort(self, pixels: np.ndarray, K: np.ndarray) -> np.ndarray:
        f, c = np.array([K[0, 0], K[1, 1]]), K[:2, 2]
        xy = undistort_normalized(
            (np.asarray(pixels, dtype=np.float64) - c) / f, self.radial, self.tangential
        )
        return xy * f + c

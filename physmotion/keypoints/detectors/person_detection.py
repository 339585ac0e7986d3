"""The person detector's side of the ``onnx`` backend (step 1 of
:mod:`physmotion.keypoints.detectors.onnx`): MediaPipe's SSD anchors, the decoding of the
detector's outputs, weighted non-maximum suppression, the choice of one person and the rotated
square region of interest (ROI) the landmark model is run on.

The constants are those of MediaPipe's ``pose_detection_cpu`` and ``pose_landmark_cpu`` graphs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

#: MediaPipe's SsdAnchorsCalculator options of the pose detector (pose_detection_cpu graph).
SSD_ANCHOR_OPTIONS: dict[str, Any] = {
    "input_size": 224,
    "min_scale": 0.1484375,
    "max_scale": 0.75,
    "anchor_offset": 0.5,
    "strides": (8, 16, 32, 32, 32),
    "aspect_ratios": (1.0,),
    "interpolated_scale_aspect_ratio": 1.0,
}
#: TensorsToDetectionsCalculator options: scale of the box regressors, score clipping.
DETECTOR_COORD_SCALE = 224.0
DETECTOR_SCORE_CLIP = 100.0
DETECTOR_NUM_KEYPOINTS = 4
#: NonMaxSuppressionCalculator: weighted, IoU threshold.
NMS_IOU_THRESHOLD = 0.3
#: PoseDetectionToRoi / PoseLandmarksToRoi: keypoints of the ROI, target angle, scale.
ROI_TARGET_ANGLE = math.pi / 2
ROI_SCALE = 1.25


@dataclass(frozen=True)
class Roi:
    """A rotated square crop in MediaPipe's NormalizedRect convention: centre and size as
    fractions of the frame's width and height, rotation in radians (clockwise on screen)."""

    x_center: float
    y_center: float
    width: float
    height: float
    rotation: float


@dataclass(frozen=True)
class Detection:
    """One detected person: box (xmin, ymin, width, height) and keypoints (K, 2), normalised
    to the frame; the score is the sigmoid of the detector's logit."""

    box: tuple[float, float, float, float]
    keypoints: np.ndarray
    score: float


def sigmoid(x: np.ndarray) -> np.ndarray:
    """MediaPipe's ``1 / (1 + exp(-x))`` (exp overflowing to inf for very negative logits
    gives the right limit, 0)."""
    with np.errstate(over="ignore"):
        return 1.0 / (1.0 + np.exp(-x))


def normalize_radians(angle: float) -> float:
    return angle - 2 * math.pi * math.floor((angle + math.pi) / (2 * math.pi))


def ssd_anchor_centres(
    input_size: int = 224,
    min_scale: float = 0.1484375,
    max_scale: float = 0.75,
    anchor_offset: float = 0.5,
    strides: tuple[int, ...] = (8, 16, 32, 32, 32),
    aspect_ratios: tuple[float, ...] = (1.0,),
    interpolated_scale_aspect_ratio: float = 1.0,
) -> np.ndarray:
    """(A, 2) anchor centres (x, y), normalised, in MediaPipe's SsdAnchorsCalculator order.

    The BlazePose detector has fixed-size anchors (``fixed_anchor_size``: w = h = 1), so only
    their centres matter: layers of equal stride are merged, and each cell of a layer's feature
    map gets one anchor per aspect ratio (plus the interpolated-scale one) of every merged layer.
    ``min_scale``/``max_scale`` would only size the anchors, so they do not enter here.
    """
    del min_scale, max_scale  # sizes are fixed at 1 (fixed_anchor_size)
    centres = []
    layer = 0
    while layer < len(strides):
        per_cell = 0
        last = layer
        while last < len(strides) and strides[last] == strides[layer]:
            per_cell += len(aspect_ratios) + (1 if interpolated_scale_aspect_ratio > 0 else 0)
            last += 1
        fm = math.ceil(input_size / strides[layer])
        ys, xs = np.meshgrid(np.arange(fm), np.arange(fm), indexing="ij")
        cx = (xs.ravel() + anchor_offset) / fm
        cy = (ys.ravel() + anchor_offset) / fm
        centres.append(np.repeat(np.stack([cx, cy], axis=1), per_cell, axis=0))
        layer = last
    return np.concatenate(centres).astype(np.float32)


def decode_detections(
    regressors: np.ndarray, logits: np.ndarray, anchors: np.ndarray, min_score: float
) -> list[Detection]:
    """Boxes and keypoints of the anchors scoring ``>= min_score``, normalised to the detector
    input (MediaPipe's TensorsToDetectionsCalculator with ``reverse_output_order``: x before y).
    """
    raw = regressors.reshape(len(anchors), -1).astype(np.float32)
    scores = sigmoid(np.clip(logits.reshape(-1), -DETECTOR_SCORE_CLIP, DETECTOR_SCORE_CLIP))
    keep = np.nonzero(scores >= min_score)[0]
    out = []
    for i in keep:
        ax, ay = anchors[i]
        xc = raw[i, 0] / DETECTOR_COORD_SCALE + ax
        yc = raw[i, 1] / DETECTOR_COORD_SCALE + ay
        w = raw[i, 2] / DETECTOR_COORD_SCALE
        h = raw[i, 3] / DETECTOR_COORD_SCALE
        kp = raw[i, 4 : 4 + 2 * DETECTOR_NUM_KEYPOINTS].reshape(-1, 2) / DETECTOR_COORD_SCALE
        kp = kp + np.array([ax, ay], np.float32)
        out.append(
            Detection(
                box=(float(xc - w / 2), float(yc - h / 2), float(w), float(h)),
                keypoints=kp.astype(np.float64),
                score=float(scores[i]),
            )
        )
    return out


def _iou(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    ax0, ay0, aw, ah = a
    bx0, by0, bw, bh = b
    ix = max(0.0, min(ax0 + aw, bx0 + bw) - max(ax0, bx0))
    iy = max(0.0, min(ay0 + ah, by0 + bh) - max(ay0, by0))
    inter = ix * iy
    union = aw * ah + bw * bh - inter
    return inter / union if union > 0 else 0.0


def weighted_nms(
    detections: list[Detection], iou_threshold: float = NMS_IOU_THRESHOLD
) -> list[Detection]:
    """MediaPipe's weighted non-maximum suppression: take the best remaining detection, average
    it with every remaining one that overlaps it by IoU > threshold (weights: scores; the score
    stays the best one's), drop those, repeat. Output by decreasing score."""
    remaining = sorted(detections, key=lambda d: -d.score)
    out = []
    while remaining:
        best = remaining[0]
        group, rest = [], []
        for d in remaining:
            (group if _iou(d.box, best.box) > iou_threshold else rest).append(d)
        weights = np.array([d.score for d in group])
        total = weights.sum()
        corners = np.array(
            [[d.box[0], d.box[1], d.box[0] + d.box[2], d.box[1] + d.box[3]] for d in group]
        )
        x0, y0, x1, y1 = (weights @ corners) / total
        keypoints = np.tensordot(weights, np.stack([d.keypoints for d in group]), axes=1) / total
        out.append(Detection(box=(x0, y0, x1 - x0, y1 - y0), keypoints=keypoints, score=best.score))
        if len(rest) == len(remaining):
            break
        remaining = rest
    return out


def choose_person(detections: list[Detection]) -> Detection:
    """The largest, most central detection: maximal ``area * (1 - d)``, ``area`` the box's share
    of the frame, ``d`` its centre's distance to the frame centre over half the diagonal
    (normalised coordinates, so the diagonal of the unit square)."""

    def merit(d: Detection) -> float:
        xmin, ymin, w, h = d.box
        area = max(w, 0.0) * max(h, 0.0)
        dist = math.hypot(xmin + w / 2 - 0.5, ymin + h / 2 - 0.5) / math.hypot(0.5, 0.5)
        return area * max(1.0 - dist, 0.0)

    return max(detections, key=merit)


def roi_from_keypoints(
    centre: np.ndarray, scale_point: np.ndarray, image_size: tuple[int, int]
) -> Roi:
    """MediaPipe's AlignmentPointsRectsCalculator + RectTransformationCalculator (scale 1.25,
    square on the long side): normalised ``centre`` and ``scale_point`` -> rotated square ROI."""
    w, h = image_size
    x0, y0 = centre[0] * w, centre[1] * h
    x1, y1 = scale_point[0] * w, scale_point[1] * h
    side = 2.0 * math.hypot(x1 - x0, y1 - y0)
    rotation = normalize_radians(ROI_TARGET_ANGLE - math.atan2(-(y1 - y0), x1 - x0))
    return Roi(
        x_center=x0 / w,
        y_center=y0 / h,
        width=side / w * ROI_SCALE,
        height=side / h * ROI_SCALE,
        rotation=rotation,
    )

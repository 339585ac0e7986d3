"""Keypoints backend ``onnx``: a top-down pose landmark model (and optional person detector)
run through onnxruntime, following MediaPipe's BlazePose pipeline step by step.

Why: the ``blazepose`` backend runs MediaPipe's graph as a black box, tied to one mediapipe
release (0.10.14, the last with ``solutions.pose`` and numpy 2). This backend runs the same
BlazePose *full* weights, converted to ONNX by :mod:`physmotion.keypoints.detectors.tflite_to_onnx`
(``scripts/convert_blazepose_onnx.py``), or any model that meets the contract below, with the
pre- and post-processing written out here; in static image mode it reproduces MediaPipe's
landmarks to 0.01 px on average, 0.21 px at worst (docs/pose-models.md).

Contract of the ONNX models (checked when the detector is built; ``InputError`` otherwise):

*Landmark model* (required), applied to a square crop of the person:

- one float32 input ``(1, S, S, 3)``: an RGB crop, NHWC, values mapped linearly from
  ``0..255`` to ``landmark_input_range`` (BlazePose: ``[0, 1]``); ``S`` is read from the model.
- first output: the landmarks, ``(1, N * D)`` or ``(1, N, D)`` with ``D = landmark_dims``
  values per landmark: x, y in crop pixels (``0..S``), then (if ``D >= 3``) z in crop-pixel
  units, (``D >= 4``) a visibility logit, (``D >= 5``) a presence logit. ``N`` is at least the
  layout's keypoint count; the first ones are the layout's keypoints, in its order, and
  ``roi_keypoints`` name the two that define the tracking crop (BlazePose: 33 = hip centre,
  34 = a point on the circle that encloses the body).
- optional outputs, recognised by shape: the *presence* score ``(1, 1)``, a probability
  (BlazePose's pose flag, sigmoid inside the model); *world* landmarks ``(1, N * 3)`` in
  metres (hip-centred, axes along the crop's); a *heatmap* ``(1, H, W, N)`` of logits, used
  to refine x, y (``heatmap_kernel``). Other outputs (BlazePose's segmentation) are ignored.

*Person detector* (optional): the BlazePose SSD detector, one float32 input ``(1, 224, 224, 3)``
(the letterboxed frame, values in ``[-1, 1]``), outputs ``(1, A, 12)`` box regressors (centre,
size, 4 keypoints, in input pixels relative to the anchor) and ``(1, A, 1)`` score logits, with
``A = 2254`` anchors from MediaPipe's SSD anchor options
(:data:`physmotion.keypoints.detectors.person_detection.SSD_ANCHOR_OPTIONS`).

Pipeline, per frame (the constants are those of MediaPipe's ``pose_landmark_cpu`` graph, read
from the binary graph in the mediapipe wheel with ``ValidatedGraphConfig``; step 1's detector
side is :mod:`physmotion.keypoints.detectors.person_detection`, step 5's filters
:mod:`physmotion.keypoints.detectors.one_euro`):

1. Region of interest (ROI): in tracking mode, the previous frame's ROI from landmarks;
   otherwise (first frame, lost track, ``static_image_mode``) the detector's: frame letterboxed
   to 224 x 224 (zero border), SSD decoding, sigmoid scores (clipped at +-100) kept if
   ``>= min_detection_confidence``, weighted non-maximum suppression (IoU > 0.3 boxes averaged
   by score), letterbox removed. MediaPipe takes the highest-scoring detection; we take the
   *largest, most central* one, the one that maximises ``area * (1 - d)`` with ``area`` the
   box's share of the frame and ``d`` the distance of its centre to the frame's centre over
   half the frame diagonal (one person: the same choice). The detection's keypoint 0 (hip
   centre) is the ROI centre, twice its distance to keypoint 1 the side, and the direction
   0 -> 1 the rotation (upright: 1 straight above 0); the square is scaled by 1.25. Without a
   detector the ROI is the whole frame (a centred square on its long side).
2. Crop: the rotated ROI is warped onto ``S x S`` bilinearly from the uint8 frame (replicated
   border), with the fixed-point arithmetic of the OpenCV inside mediapipe
   (:func:`warp_perspective_bilinear`), as MediaPipe's ImageToTensorCalculator does on CPU,
   then scaled to ``landmark_input_range``.
3. Landmarks: x, y, z divided by ``S``; visibility and presence through a sigmoid. The presence
   score (if any) below ``min_presence`` means no person: ``None`` (and, tracking, a fresh
   detection on the same frame). Heatmap refinement (MediaPipe's
   RefineLandmarksFromHeatmapCalculator): in a ``k x k`` window around each landmark's heatmap
   cell, if the largest sigmoid value is at least 0.5, x, y become the sigmoid-weighted mean
   cell index over the heatmap size. ``k`` defaults to 9: the CPU graph asks for 7, but
   ``mediapipe.solutions.pose`` (hence the ``blazepose`` backend) loses that option when it
   copies the graph config through Python (the option's proto module is not imported), so the
   calculator runs with its default, 9; importing
   ``mediapipe.calculators.util.refine_landmarks_from_heatmap_calculator_pb2`` first gives 7.
4. Back to the frame: rotate by the ROI rotation about the crop centre, scale by the ROI size,
   shift to its centre; pixels ``u = x * width - 0.5`` (OpenCV convention, pixel centres at
   integers). World landmarks: rotated about z by the ROI rotation.
5. Tracking ROI (not in ``static_image_mode``): landmarks ``roi_keypoints`` through
   MediaPipe's one-euro filter of the auxiliary landmarks (:data:`AUX_FILTER`, speeds relative
   to the person's size, MediaPipe's Python clock of 33333 us per frame), then as from the
   detector's keypoints. ``smooth_landmarks`` filters the output as MediaPipe's video mode
   does (:data:`LANDMARK_FILTER`, :data:`WORLD_FILTER`, visibility low-pass 0.1).

Differences from MediaPipe's video mode: a lost track re-detects on the same frame rather than
on the next one (both restart the filters); the person choice above. Tracking feeds each
frame's result into the next crop, so the last digits that differ from MediaPipe's (its
TFLite kernels against onnxruntime's) can grow there, most on ambiguous keypoints such as a
hand seen edge-on (docs/pose-models.md).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from physmotion.errors import InputError
from physmotion.keypoints.detectors.base import FrameLandmarks
from physmotion.keypoints.detectors.one_euro import LowPassFilter, OneEuroFilter
from physmotion.keypoints.detectors.person_detection import (
    DETECTOR_NUM_KEYPOINTS,
    SSD_ANCHOR_OPTIONS,
    Detection,
    Roi,
    choose_person,
    decode_detections,
    roi_from_keypoints,
    sigmoid,
    ssd_anchor_centres,
    weighted_nms,
)
from physmotion.keypoints.layouts import get_layout

#: RefineLandmarksFromHeatmapCalculator defaults (min_confidence_to_refine).
HEATMAP_MIN_CONFIDENCE = 0.5
#: MediaPipe's pose graph filters (PoseLandmarkFiltering): the auxiliary landmarks that define
#: the tracking ROI (always), the landmarks and world landmarks (``smooth_landmarks``).
AUX_FILTER = {"min_cutoff": 0.01, "beta": 10.0, "derivate_cutoff": 1.0}
LANDMARK_FILTER = {"min_cutoff": 0.05, "beta": 80.0, "derivate_cutoff": 1.0}
WORLD_FILTER = {"min_cutoff": 0.1, "beta": 40.0, "derivate_cutoff": 1.0}
VISIBILITY_ALPHA = 0.1
#: MediaPipe's Python API stamps the n-th ``process()`` call at n * 33333 us, whatever the
#: video's rate; the filters see that clock.
FRAME_INTERVAL_US = 33333
MIN_OBJECT_SCALE = 1e-6


def _pad_roi(width: float, height: float, out_w: int, out_h: int) -> tuple[float, float, tuple]:
    """ImageToTensorCalculator ``keep_aspect_ratio``: widen the ROI (pixels) to the tensor's
    aspect; the letterbox padding (left, top, right, bottom) as fractions of the tensor."""
    tensor_aspect = out_h / out_w
    roi_aspect = height / width
    if tensor_aspect > roi_aspect:
        pad = (1.0 - roi_aspect / tensor_aspect) / 2.0
        return width, width * tensor_aspect, (0.0, pad, 0.0, pad)
    pad = (1.0 - tensor_aspect / roi_aspect) / 2.0
    return height / tensor_aspect, height, (pad, 0.0, pad, 0.0)


_INTER_BITS = 5  # OpenCV's bilinear warps: coordinates in 1/32 pixel
_INTER_TAB_SIZE = 1 << _INTER_BITS


def fixed_point_source_map(
    matrix: np.ndarray, out_size: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """Where each output pixel of a perspective warp samples the source, in OpenCV's classic
    fixed point: the integer pixel ``(out_h, out_w, 2)`` int16 and the 1/32-pixel fraction
    index ``fy * 32 + fx`` (uint16), from the inverse of ``matrix`` (source -> output) in
    double precision, rounded half to even, as ``cv::warpPerspective`` up to OpenCV 4.10."""
    out_w, out_h = out_size
    inverse = np.linalg.inv(matrix.astype(np.float64))
    ys, xs = np.mgrid[0:out_h, 0:out_w].astype(np.float64)
    w = inverse[2, 0] * xs + inverse[2, 1] * ys + inverse[2, 2]
    w = np.where(w != 0, _INTER_TAB_SIZE / np.where(w != 0, w, 1.0), 0.0)
    limit = (-(2.0**31), 2.0**31 - 1)
    fixed = [
        np.rint(
            np.clip((inverse[row, 0] * xs + inverse[row, 1] * ys + inverse[row, 2]) * w, *limit)
        ).astype(np.int64)
        for row in (0, 1)
    ]
    pixel = np.stack([np.clip(f >> _INTER_BITS, -32768, 32767) for f in fixed], axis=-1)
    mask = _INTER_TAB_SIZE - 1
    fraction = (fixed[1] & mask) * _INTER_TAB_SIZE + (fixed[0] & mask)
    return pixel.astype(np.int16), fraction.astype(np.uint16)


def warp_perspective_bilinear(
    src: np.ndarray, matrix: np.ndarray, out_size: tuple[int, int], replicate_border: bool
) -> np.ndarray:
    """``cv2.warpPerspective(src, matrix, out_size, INTER_LINEAR)`` on uint8 images as OpenCV
    computed it up to 4.10, the version built into mediapipe 0.10.14.

    Why not cv2.warpPerspective itself: OpenCV 4.11 rewrote its warps, and the OpenCV we pin
    (5.1) rounds differently, changing a grey level here and there, which moved MediaPipe's
    detection by ~0.3 px and its landmarks by up to 2.5 px. The classic algorithm: each output
    pixel maps through the inverse matrix to a source point rounded to 1/32 pixel
    (:func:`fixed_point_source_map`); ``cv2.remap`` with such fixed-point maps still blends the
    4 neighbours with the classic integer weights ``(32 - fx)(32 - fy) * 32``... (sum
    ``2**15``), rounded. Outside the frame: the edge pixel (replicated border) or 0.
    """
    pixel, fraction = fixed_point_source_map(matrix, out_size)
    border = cv2.BORDER_REPLICATE if replicate_border else cv2.BORDER_CONSTANT
    return cv2.remap(src, pixel, fraction, cv2.INTER_LINEAR, borderMode=border, borderValue=0)


def crop_to_tensor(
    rgb: np.ndarray,
    roi_px: tuple[float, float, float, float, float],
    out_size: tuple[int, int],
    value_range: tuple[float, float],
    replicate_border: bool,
) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """The rotated rectangle ``(cx, cy, width, height, rotation)`` (pixels, edges of the frame
    at 0 and its size, radians) letterboxed into a ``(1, out_h, out_w, 3)`` float32 tensor.

    The same arithmetic as MediaPipe's OpenCV ImageToTensor converter: the rectangle (float32,
    as its ``cv::RotatedRect``) gives ``cv2.boxPoints``, which map onto the tensor's corners;
    the uint8 frame is resampled bilinearly (:func:`warp_perspective_bilinear`) and scaled from
    ``0..255`` to ``value_range``.
    """
    out_w, out_h = out_size
    cx, cy, width, height, rotation = (np.float32(v) for v in roi_px)
    width, height, padding = _pad_roi(float(width), float(height), out_w, out_h)
    angle = float(np.float32(float(np.float32(rotation) * np.float32(180.0)) / math.pi))
    box = cv2.boxPoints(((float(cx), float(cy)), (width, height), angle))
    corners = np.array([[0.0, out_h], [0.0, 0.0], [out_w, 0.0], [out_w, out_h]], dtype=np.float32)
    matrix = cv2.getPerspectiveTransform(box.astype(np.float32), corners)
    warped = warp_perspective_bilinear(rgb, matrix, (out_w, out_h), replicate_border)
    lo, hi = value_range
    scale = np.float32((hi - lo) / 255.0)
    tensor = warped.astype(np.float32) * scale + np.float32(lo)
    return tensor[None], padding


def refine_from_heatmap(
    xy: np.ndarray, heatmap: np.ndarray, kernel: int, min_confidence: float = HEATMAP_MIN_CONFIDENCE
) -> np.ndarray:
    """MediaPipe's RefineLandmarksFromHeatmapCalculator: ``xy`` (N, 2) normalised to the crop,
    ``heatmap`` (H, W, N) logits. Around each landmark's cell (truncated toward zero, as C++
    does), a ``kernel x kernel`` window of sigmoid values; if its maximum reaches
    ``min_confidence``, the landmark moves to the weighted mean cell index over the size."""
    hm_h, hm_w, _ = heatmap.shape
    offset = (kernel - 1) // 2
    out = xy.copy()
    xy32 = xy.astype(np.float32)
    for i in range(len(xy)):
        col = int(xy32[i, 0] * np.float32(hm_w))
        row = int(xy32[i, 1] * np.float32(hm_h))
        # MediaPipe compares the column with the height, not the row (kept: same results)
        if col < 0 or col >= hm_w or row < 0 or col >= hm_h:
            continue
        r0, r1 = max(0, row - offset), min(hm_h, row + offset + 1)
        c0, c1 = max(0, col - offset), min(hm_w, col + offset + 1)
        conf = sigmoid(heatmap[r0:r1, c0:c1, i].astype(np.float64))
        total = conf.sum()
        if conf.max() >= min_confidence and total > 0:
            rows, cols = np.mgrid[r0:r1, c0:c1]
            out[i, 0] = (cols * conf).sum() / hm_w / total
            out[i, 1] = (rows * conf).sum() / hm_h / total
    return out


def _session(path: str | os.PathLike, num_threads: int, what: str) -> Any:
    try:
        import onnxruntime as ort
    except ImportError as exc:  # pragma: no cover - a broken install
        raise InputError(
            "keypoints backend onnx needs onnxruntime (envs/requirements.txt)"
        ) from exc
    path = Path(path)
    if not path.is_file():
        raise InputError(
            f"{path}: {what} ONNX model not found: make it with "
            "`python scripts/convert_blazepose_onnx.py --out-dir DIR` (rule blazepose_onnx) or "
            "set keypoints.options to an existing file"
        )
    options = ort.SessionOptions()
    options.intra_op_num_threads = num_threads
    options.inter_op_num_threads = 1
    try:
        return ort.InferenceSession(os.fspath(path), options, providers=["CPUExecutionProvider"])
    except Exception as exc:
        raise InputError(f"{path}: onnxruntime cannot load this {what} model: {exc}") from exc


@dataclass(frozen=True)
class _LandmarkOutputs:
    landmarks: str
    presence: str | None
    world: str | None
    heatmap: str | None


class OnnxPoseDetector:
    """BlazePose-style top-down pose estimation with ONNX models (see the module docstring).

    Args:
        landmark_model: the landmark model (``pose_landmark_full.onnx``).
        detector_model: the person detector (``pose_detection.onnx``); ``None``: the first crop
            (and the crop after a lost track) is the whole frame.
        layout: keypoint layout of the landmark model's first ``K`` landmarks.
        static_image_mode: detect in every frame (MediaPipe's static image mode); otherwise
            track from the previous frame's landmarks.
        smooth_landmarks: filter the output over time as MediaPipe's video mode does (the
            ``blazepose`` backend's default); ignored in static image mode.
        min_detection_confidence: detector score threshold.
        min_presence: presence score below which the landmarks are dropped (MediaPipe's
            ``min_tracking_confidence``, which its graph also applies in static image mode).
        landmark_dims: values per landmark in the first output.
        landmark_input_range: value range of the landmark model's input.
        roi_keypoints: the landmarks (centre, scale point) of the tracking ROI.
        heatmap_kernel: window of the heatmap refinement; 0 turns it off. 7: MediaPipe's
            graph, which the ``blazepose`` backend runs (module docstring, step 3).
        num_threads: onnxruntime intra-op threads (0: its default, all cores).
    """

    def __init__(
        self,
        landmark_model: str,
        detector_model: str | None = None,
        layout: str = "blazepose33",
        static_image_mode: bool = False,
        smooth_landmarks: bool = True,
        min_detection_confidence: float = 0.5,
        min_presence: float = 0.5,
        landmark_dims: int = 5,
        landmark_input_range: tuple[float, float] = (0.0, 1.0),
        roi_keypoints: tuple[int, int] = (33, 34),
        heatmap_kernel: int = 7,
        num_threads: int = 0,
    ):
        self.layout = layout
        self.num_keypoints = get_layout(layout).num_keypoints
        self.static_image_mode = bool(static_image_mode)
        self.smooth_landmarks = bool(smooth_landmarks) and not self.static_image_mode
        self.min_detection_confidence = float(min_detection_confidence)
        self.min_presence = float(min_presence)
        self.landmark_dims = int(landmark_dims)
        self.landmark_input_range = (float(landmark_input_range[0]), float(landmark_input_range[1]))
        self.roi_keypoints = (int(roi_keypoints[0]), int(roi_keypoints[1]))
        self.heatmap_kernel = int(heatmap_kernel)
        if not 2 <= self.landmark_dims <= 5:
            raise InputError(f"keypoints.options.landmark_dims: {landmark_dims} is not 2..5")
        self._landmarks = _session(landmark_model, num_threads, "landmark")
        self._crop_size, self._outputs, self._num_landmarks = self._check_landmark_model(
            landmark_model
        )
        self._detector = None
        self._anchors: np.ndarray | None = None
        if detector_model is not None:
            self._detector = _session(detector_model, num_threads, "person detector")
            self._detector_size = self._check_detector(detector_model)
        self._tracked_roi: Roi | None = None
        self._time_us = 0
        self._aux_filter = OneEuroFilter(**AUX_FILTER)
        self._landmark_filter = OneEuroFilter(**LANDMARK_FILTER)
        self._world_filter = OneEuroFilter(**WORLD_FILTER)
        self._visibility_filter = LowPassFilter()

    # -- model contracts
    def _check_landmark_model(self, path: str) -> tuple[int, _LandmarkOutputs, int]:
        inputs = self._landmarks.get_inputs()
        shape = list(inputs[0].shape) if len(inputs) == 1 else []
        if (
            len(inputs) != 1
            or inputs[0].type != "tensor(float)"
            or len(shape) != 4
            or shape[3] != 3
            or shape[1] != shape[2]
        ):
            raise InputError(
                f"{path}: a landmark model needs one float32 input of shape (1, S, S, 3) (an RGB "
                f"crop, NHWC); this one has {[(i.name, i.type, i.shape) for i in inputs]}"
            )
        if not isinstance(shape[1], int):
            raise InputError(f"{path}: the landmark model's crop size must be fixed, not {shape}")
        outputs = self._landmarks.get_outputs()
        first = outputs[0]
        size = int(np.prod([d for d in first.shape[1:] if isinstance(d, int)]))
        if size % self.landmark_dims:
            raise InputError(
                f"{path}: the first output {first.name} {first.shape} is not N x "
                f"{self.landmark_dims} landmark values (keypoints.options.landmark_dims)"
            )
        n = size // self.landmark_dims
        needed = max(self.num_keypoints, *(k + 1 for k in self.roi_keypoints))
        if n < needed:
            raise InputError(
                f"{path}: the landmark model gives {n} landmarks; layout {self.layout} and "
                f"roi_keypoints {self.roi_keypoints} need {needed}"
            )
        presence = world = heatmap = None
        for out in outputs[1:]:
            dims = list(out.shape)
            if len(dims) == 2 and dims[1] == 1:
                presence = out.name
            elif len(dims) == 2 and dims[1] == n * 3:
                world = out.name
            elif len(dims) == 4 and dims[3] == n:
                heatmap = out.name
        return int(shape[1]), _LandmarkOutputs(first.name, presence, world, heatmap), n

    def _check_detector(self, path: str) -> int:
        inputs = self._detector.get_inputs()
        outputs = self._detector.get_outputs()
        shape = list(inputs[0].shape) if len(inputs) == 1 else []
        size = SSD_ANCHOR_OPTIONS["input_size"]
        self._anchors = ssd_anchor_centres(**SSD_ANCHOR_OPTIONS)
        n_anchor = len(self._anchors)
        ok = (
            shape == [1, size, size, 3]
            and len(outputs) == 2
            and {tuple(o.shape) for o in outputs}
            == {(1, n_anchor, 4 + 2 * DETECTOR_NUM_KEYPOINTS), (1, n_anchor, 1)}
        )
        if not ok:
            raise InputError(
                f"{path}: not a BlazePose-style person detector: expected input (1, {size}, "
                f"{size}, 3) and outputs (1, {n_anchor}, 12), (1, {n_anchor}, 1); got "
                f"{[(i.name, i.shape) for i in inputs]} -> {[(o.name, o.shape) for o in outputs]}"
            )
        self._detector_outputs = sorted(outputs, key=lambda o: -o.shape[2])
        return size

    # -- steps
    def detect_people(self, rgb: np.ndarray) -> list[Detection]:
        """All persons the detector finds, after NMS, normalised to the frame."""
        if self._detector is None:
            return []
        h, w = rgb.shape[:2]
        size = self._detector_size
        tensor, (left, top, right, bottom) = crop_to_tensor(
            rgb, (w / 2, h / 2, float(w), float(h), 0.0), (size, size), (-1.0, 1.0), False
        )
        names = [o.name for o in self._detector_outputs]
        regressors, logits = self._detector.run(
            names, {self._detector.get_inputs()[0].name: tensor}
        )
        found = weighted_nms(
            decode_detections(
                regressors[0], logits[0], self._anchors, self.min_detection_confidence
            )
        )
        sx, sy = 1.0 - left - right, 1.0 - top - bottom
        out = []
        for d in found:
            xmin, ymin, bw, bh = d.box
            keypoints = (d.keypoints - np.array([left, top])) / np.array([sx, sy])
            out.append(
                Detection(
                    ((xmin - left) / sx, (ymin - top) / sy, bw / sx, bh / sy), keypoints, d.score
                )
            )
        return out

    def _roi_from_detector(self, rgb: np.ndarray) -> Roi | None:
        h, w = rgb.shape[:2]
        if self._detector is None:
            side = max(w, h)
            return Roi(0.5, 0.5, side / w, side / h, 0.0)
        people = self.detect_people(rgb)
        if not people:
            return None
        person = choose_person(people)
        return roi_from_keypoints(person.keypoints[0], person.keypoints[1], (w, h))

    def landmarks_in_roi(self, rgb: np.ndarray, roi: Roi) -> dict[str, np.ndarray] | None:
        """Run the landmark model on ``roi``: normalised landmarks (N, 3), visibility (N,),
        world (N, 3) or NaN, presence; ``None`` if the presence score is below threshold."""
        h, w = rgb.shape[:2]
        s = self._crop_size
        roi_px = (roi.x_center * w, roi.y_center * h, roi.width * w, roi.height * h, roi.rotation)
        tensor, (left, top, right, bottom) = crop_to_tensor(
            rgb, roi_px, (s, s), self.landmark_input_range, True
        )
        names = [self._outputs.landmarks]
        for name in (self._outputs.presence, self._outputs.world, self._outputs.heatmap):
            if name is not None:
                names.append(name)
        results = dict(
            zip(
                names,
                self._landmarks.run(names, {self._landmarks.get_inputs()[0].name: tensor}),
                strict=True,
            )
        )
        presence = 1.0
        if self._outputs.presence is not None:
            presence = float(results[self._outputs.presence].reshape(-1)[0])
            if presence < self.min_presence:
                return None
        raw = results[self._outputs.landmarks].reshape(self._num_landmarks, self.landmark_dims)
        xyz = np.zeros((self._num_landmarks, 3))
        d = min(self.landmark_dims, 3)
        xyz[:, :d] = raw[:, :d].astype(np.float32) / np.float32(s)
        visibility = (
            sigmoid(raw[:, 3].astype(np.float64)) if self.landmark_dims >= 4 else np.ones(len(raw))
        )
        if self._outputs.heatmap is not None and self.heatmap_kernel > 0:
            heatmap = results[self._outputs.heatmap][0]
            xyz[:, :2] = refine_from_heatmap(xyz[:, :2], heatmap, self.heatmap_kernel)
        # letterbox removal, then the ROI's rotation, size and centre
        x = (xyz[:, 0] - left) / (1.0 - left - right)
        y = (xyz[:, 1] - top) / (1.0 - top - bottom)
        z = xyz[:, 2] / (1.0 - left - right)
        cos, sin = math.cos(roi.rotation), math.sin(roi.rotation)
        xs, ys = x - 0.5, y - 0.5
        image = np.stack(
            [
                (cos * xs - sin * ys) * roi.width + roi.x_center,
                (sin * xs + cos * ys) * roi.height + roi.y_center,
                z * roi.width,
            ],
            axis=1,
        )
        world = np.full((self._num_landmarks, 3), np.nan)
        if self._outputs.world is not None:
            wl = results[self._outputs.world].reshape(self._num_landmarks, 3).astype(np.float64)
            world = np.stack(
                [cos * wl[:, 0] - sin * wl[:, 1], sin * wl[:, 0] + cos * wl[:, 1], wl[:, 2]], axis=1
            )
        return {
            "image": image,
            "visibility": visibility,
            "world": world,
            "presence": np.array(presence),
        }

    def _reset_filters(self) -> None:
        for f in (self._aux_filter, self._landmark_filter, self._world_filter):
            f.reset()
        self._visibility_filter = LowPassFilter()

    def process(self, rgb: np.ndarray) -> FrameLandmarks | None:
        """Landmarks of one person in an RGB uint8 frame (H, W, 3), or ``None``."""
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(
                f"process() takes an RGB uint8 (H, W, 3) frame, not {rgb.dtype} {rgb.shape}"
            )
        rgb = np.ascontiguousarray(rgb)
        h, w = rgb.shape[:2]
        self._time_us += FRAME_INTERVAL_US
        found = None
        roi = None if self.static_image_mode else self._tracked_roi
        if roi is not None:
            found = self.landmarks_in_roi(rgb, roi)
        if found is None:  # a new track: MediaPipe's filters restart after a frame without one
            self._reset_filters()
            roi = self._roi_from_detector(rgb)
            if roi is not None:
                found = self.landmarks_in_roi(rgb, roi)
        if found is None:
            self._tracked_roi = None
            return None
        pixels = found["image"] * np.array([w, h, w])  # MediaPipe filters in pixels, z as x
        centre, scale_point = pixels[list(self.roi_keypoints), :]
        object_scale = 2.0 * math.hypot(*(scale_point[:2] - centre[:2]))  # the person's size
        value_scale = 1.0 / object_scale if object_scale >= MIN_OBJECT_SCALE else None
        k = self.num_keypoints
        image, world = pixels[:k], found["world"][:k]
        visibility = found["visibility"][:k]
        if self.static_image_mode:
            self._tracked_roi = None
        else:
            aux = pixels[list(self.roi_keypoints), :]
            if value_scale is not None:
                aux = self._aux_filter.apply(self._time_us, value_scale, aux)
            self._tracked_roi = roi_from_keypoints(aux[0, :2] / (w, h), aux[1, :2] / (w, h), (w, h))
        if self.smooth_landmarks:
            visibility = self._visibility_filter.apply(visibility, VISIBILITY_ALPHA)
            if value_scale is not None:
                image = self._landmark_filter.apply(self._time_us, value_scale, image)
            world = self._world_filter.apply(self._time_us, 1.0, world)
        return FrameLandmarks(
            image=image[:, :2] - 0.5,
            world=world,
            confidence=np.clip(visibility, 0.0, 1.0),
        )

    def reset(self) -> None:
        """Forget the tracked person (the next frame runs the detector)."""
        self._tracked_roi = None
        self._reset_filters()

    def close(self) -> None:
        self._landmarks = None
        self._detector = None

    def __enter__(self) -> OnnxPoseDetector:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

"""Build the independent multi-view reference of the video demo (reference.h5).

Runs BlazePose (physmotion.keypoints.detectors.blazepose) on the three synchronised Pose2Sim views,
undistorts the 2D with the scene calibration, triangulates with a per-view left/right label choice
(physmotion.cameras.triangulation), and writes, atomically (a temporary file renamed into place):

* ``keypoints3d_world`` (T, 33, 3) m: the BlazePose keypoints in the calibration's world frame
  (z up, floor at z ~ 0), at the video rate;
* ``flips`` (T, V) bool: per view, frames whose left/right labels were swapped;
* ``reprojection_error_px`` (T, V): per view and frame, the confidence-weighted mean pixel
  error of the reprojected keypoints (undistorted pixels);
* ``views_used`` (T, 33): views that saw each keypoint;
* ``joints`` (T, 24, 3) m: our canonical joints (physmotion.keypoints.layouts.to_canonical);
* ``stance`` (T, 2) bool, left and right foot: physmotion.evaluation.video_reference.stance_labels
on the
  BlazePose heel and toe-tip keypoints (a sole keypoint lower than 7 cm and slower than
  0.3 m/s after a 6 Hz low-pass; why these thresholds: its DEFAULT_STANCE_HEIGHT_M);
* ``fps`` (the video's), ``views`` (names), and per view ``detections/<view>/{image_px,
  world_m, confidence}`` (BlazePose's raw output, distorted pixels).

and a JSON summary beside it (``--summary``): per view the mean reprojection error, the flip
frames found, the precision/recall of the monocular flip detector (physmotion.keypoints.flips)
against
them, and the monocular ground-plane estimate (physmotion.cameras.ground_plane) against the
calibration (camera height, pitch, roll).

Usage: ``python scripts/video_reference.py --output results/video/reference.h5`` (defaults:
the Pose2Sim files bundled in ``resources/video/``). About 15 s on two CPU cores.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path
from typing import Any

import numpy as np

from physmotion.cameras.calibration import read_pose2sim_toml
from physmotion.cameras.camera import Camera
from physmotion.cameras.ground_plane import camera_tilt, estimate_camera_pose
from physmotion.cameras.triangulation import Triangulation, triangulate_with_flips
from physmotion.errors import InputError
from physmotion.evaluation.video_reference import (
    DEFAULT_STANCE_HEIGHT_M,
    DEFAULT_STANCE_LOWPASS_HZ,
    DEFAULT_STANCE_SPEED_MPS,
    flip_detection_scores,
    stance_labels,
)
from physmotion.io.artifacts import write_artifact
from physmotion.io.atomic import atomic_text
from physmotion.keypoints.detectors.base import VideoLandmarks, detect_video
from physmotion.keypoints.detectors.blazepose import BlazePoseDetector
from physmotion.keypoints.flips import detect_flips, repair_flips
from physmotion.keypoints.layouts import get_layout, to_canonical

LOG = logging.getLogger("video_reference")
REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "resources" / "video"
DEFAULT_VIEWS = ("cam01", "cam02", "cam03")
LAYOUT = get_layout("blazepose33")
SOLE_KEYPOINTS = (("left_heel", "left_foot_index"), ("right_heel", "right_foot_index"))


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--videos",
        nargs="+",
        type=Path,
        default=[DATA / f"pose2sim_demo_singleperson_{v}.mp4" for v in DEFAULT_VIEWS],
        help="the synchronised videos, one per view (default: the three Pose2Sim views)",
    )
    p.add_argument(
        "--calibration",
        type=Path,
        default=DATA / "pose2sim_demo_singleperson_Calib_scene.toml",
        help="Pose2Sim calibration TOML (world z up, floor at z = 0)",
    )
    p.add_argument(
        "--tables",
        nargs="+",
        default=[f"int_{v}_img" for v in DEFAULT_VIEWS],
        help="the calibration table of each video, in the same order",
    )
    p.add_argument(
        "--views",
        nargs="+",
        default=None,
        help="view names (default: the tables' names without int_ and _img: cam01, ...)",
    )
    p.add_argument("--output", type=Path, default=Path("reference.h5"), help="reference.h5 path")
    p.add_argument(
        "--summary",
        type=Path,
        default=None,
        help="JSON summary path (default: <output stem>_summary.json beside the output)",
    )
    p.add_argument("--stance-height-m", type=float, default=DEFAULT_STANCE_HEIGHT_M)
    p.add_argument("--stance-speed-mps", type=float, default=DEFAULT_STANCE_SPEED_MPS)
    p.add_argument("--stance-lowpass-hz", type=float, default=DEFAULT_STANCE_LOWPASS_HZ)
    p.add_argument(
        "--global-labels",
        choices=("majority", "first"),
        default="majority",
        help="which reading is the true left/right per frame (physmotion.cameras.triangulation)",
    )
    args = p.parse_args(argv)
    if len(args.tables) != len(args.videos):
        p.error(f"{len(args.videos)} videos but {len(args.tables)} calibration tables")
    if args.views is not None and len(args.views) != len(args.videos):
        p.error(f"{len(args.videos)} videos but {len(args.views)} view names")
    if len(args.videos) < 2:
        p.error("triangulation needs at least two views")
    return args


def load_cameras(path: Path, tables: list[str]) -> list[Camera]:
    cams = read_pose2sim_toml(path)
    missing = [t for t in tables if t not in cams]
    if missing:
        raise InputError(
            f"{path}: no camera table {', '.join(missing)} (has: {', '.join(sorted(cams))}); "
            "fix --tables"
        )
    return [cams[t] for t in tables]


def detect_all(videos: list[Path], cams: list[Camera]) -> list[VideoLandmarks]:
    """BlazePose on every video; the views must agree on rate and length."""
    dets = []
    for video, cam in zip(videos, cams, strict=True):
        with BlazePoseDetector() as detector:
            det = detect_video(detector, video)
        if tuple(det.image_size) != tuple(cam.image_size):
            LOG.warning(
                "%s is %dx%d px, its calibration %s says %dx%d: using the frames as they are "
                "(for the Pose2Sim views this fits best, ../shared/data/SOURCES.md)",
                video,
                *det.image_size,
                cam.name,
                *cam.image_size,
            )
        dets.append(det)
    fps = {d.fps for d in dets}
    frames = {d.image.shape[0] for d in dets}
    if len(fps) > 1 or len(frames) > 1:
        raise InputError(
            f"videos {', '.join(map(str, videos))} are not synchronised clips of one length and "
            f"rate (fps {sorted(fps)}, frames {sorted(frames)}): cut them to the same frames"
        )
    return dets


def ground_plane_check(det: VideoLandmarks, cam: Camera) -> dict[str, Any]:
    """The monocular ground-plane estimate of one view against its calibration."""
    flipped = detect_flips(det.image, det.world, LAYOUT)
    image, world, conf = repair_flips(det.image, det.world, det.confidence, flipped, LAYOUT)
    k2, c2 = to_canonical(cam.undistort(image), conf, LAYOUT)
    k3, _ = to_canonical(world, conf, LAYOUT)
    k3 = k3 - k3[:, :1]
    _, diag = estimate_camera_pose(k2, k3, c2, cam.K, det.image_size, fps=det.fps)
    pitch, roll = camera_tilt(cam.R[:, 2])
    height = float(cam.center[2])
    return {
        "estimate": {k: diag[k] for k in ("camera_height_m", "pitch_deg", "roll_deg")},
        "calibration": {"camera_height_m": height, "pitch_deg": pitch, "roll_deg": roll},
        "height_error_cm": 100.0 * (diag["camera_height_m"] - height),
        "pitch_error_deg": diag["pitch_deg"] - pitch,
        "roll_error_deg": diag["roll_deg"] - roll,
        "frames_used": diag["frames_used"],
        "diagnostics": diag,
    }


def _frames(mask: np.ndarray) -> list[int]:
    return [int(i) for i in np.flatnonzero(mask)]


def _summary(
    views: list[str],
    dets: list[VideoDetections],
    cams: list[CalibratedCamera],
    tri: Triangulation,
    stance: np.ndarray,
    fps: float,
) -> dict[str, Any]:
    """The JSON summary (module docstring): stance fractions, and per view the reprojection
    error, the flip frames, the monocular flip detector's scores and the ground-plane check."""
    summary: dict[str, Any] = {"fps": fps, "frames": int(tri.points.shape[0]), "views": {}}
    summary["stance_fraction"] = {
        "left": float(stance[:, 0].mean()),
        "right": float(stance[:, 1].mean()),
    }
    for v, (view, det, cam) in enumerate(zip(views, dets, cams, strict=True)):
        detected = detect_flips(det.image, det.world, LAYOUT)
        precision, recall = flip_detection_scores(detected, tri.flips[:, v])
        summary["views"][view] = {
            "reprojection_error_px_mean": float(np.nanmean(tri.reprojection_error_px[:, v])),
            "reprojection_error_px_median": float(np.nanmedian(tri.reprojection_error_px[:, v])),
            "flip_frames": _frames(tri.flips[:, v]),
            "detect_flips_frames": _frames(detected),
            "detect_flips_precision": precision,
            "detect_flips_recall": recall,
            "ground_plane": ground_plane_check(det, cam),
        }
    return summary


def _log_summary(summary: dict[str, Any]) -> None:
    """One log line per view of the summary's figures."""
    for view, s in summary["views"].items():
        g = s["ground_plane"]
        LOG.info(
            "%s: reprojection %.1f px (median %.1f); flips %s; detect_flips P %.2f R %.2f; "
            "ground plane: height %+.1f cm, pitch %+.1f deg, roll %+.1f deg",
            view,
            s["reprojection_error_px_mean"],
            s["reprojection_error_px_median"],
            s["flip_frames"] or "none",
            s["detect_flips_precision"],
            s["detect_flips_recall"],
            g["height_error_cm"],
            g["pitch_error_deg"],
            g["roll_error_deg"],
        )


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    args = parse_args(argv)
    cams = load_cameras(args.calibration, args.tables)
    views = args.views or [c.name.removeprefix("int_").removesuffix("_img") for c in cams]
    dets = detect_all(args.videos, cams)
    fps = dets[0].fps

    pixels = np.stack([c.undistort(d.image) for c, d in zip(cams, dets, strict=True)])
    weights = np.stack([d.confidence for d in dets])
    tri = triangulate_with_flips(pixels, weights, cams, LAYOUT.mirror, args.global_labels)
    seen = (tri.views_used >= 2).astype(np.float64)
    joints, _ = to_canonical(tri.points, seen, LAYOUT)
    sole = np.stack(
        [tri.points[:, [LAYOUT.index(k) for k in side]] for side in SOLE_KEYPOINTS], axis=1
    )
    stance = stance_labels(
        sole, fps, args.stance_height_m, args.stance_speed_mps, args.stance_lowpass_hz
    )

    datasets: dict[str, tuple[np.ndarray, str]] = {
        "joints": (joints, "m"),
        "keypoints3d_world": (tri.points, "m"),
        "flips": (tri.flips, "bool"),
        "reprojection_error_px": (tri.reprojection_error_px, "px"),
        "views_used": (tri.views_used, "count"),
        "stance": (stance, "bool"),
        "fps": (np.asarray(fps, dtype=np.float64), "Hz"),
        "views": (np.array(views, dtype="S"), "name"),
    }
    for view, det in zip(views, dets, strict=True):
        datasets[f"detections/{view}/image_px"] = (det.image, "px")
        datasets[f"detections/{view}/world_m"] = (det.world, "m")
        datasets[f"detections/{view}/confidence"] = (det.confidence, "1")
    config = {
        "backend": "blazepose",
        "tables": list(args.tables),
        "global_labels": args.global_labels,
        "stance_rule": (
            f"a foot is in stance where its heel or toe-tip keypoint is below "
            f"{args.stance_height_m} m and slower than {args.stance_speed_mps} m/s "
            f"(speeds after a {args.stance_lowpass_hz} Hz zero-phase low-pass)"
        ),
    }
    inputs = [str(p) for p in [*args.videos, args.calibration]]
    write_artifact(
        args.output,
        "video_reference",
        fps,
        datasets,
        config=config,
        inputs=inputs,
        attrs={"keypoint_names": json.dumps(list(LAYOUT.names)), "layout": LAYOUT.name},
        float64=["fps"],
    )

    summary = _summary(views, dets, cams, tri, stance, fps)
    summary_path = args.summary or args.output.with_name(f"{args.output.stem}_summary.json")
    with atomic_text(summary_path) as fh:
        json.dump(summary, fh, indent=2, allow_nan=True)
        fh.write("\n")
    _log_summary(summary)
    LOG.info("wrote %s and %s", args.output, summary_path)
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)

"""Per-chunk MP4 renders of the fits (docs/report.md "Renders").

One video per chunk, three panels side by side:

* **front** and **side**: orthographic views of the world (z up) from the subject's front and
  from its right, looking down ``elevation_deg`` so the ground grid (0.5 m squares) shows; the
  ground truth, the kinematic fit and the physics fit as skeletons (24 joints,
  physmotion.body.skeleton.PARENTS) in the colours of physmotion.report.style; the physics fit's
  contact
  forces as arrows at its contact points (``contact/forces``, a force of one body weight m g is
  ``force_scale_m`` long) and its contact points with ``contact/c >= 0.5`` as dots. The views
  follow the ground-truth pelvis (a 1 s moving average of its ground position), so the grid
  moves under a walking subject;
* **camera**: the physics fit's joints reprojected with the artifact's camera (``camera/K``,
  ``R``, ``t``, ``image_size``; physmotion.cameras.camera.project) over a blank frame, with the 2D
  detections (``keypoints2d``; below ``min_confidence`` as crosses).

Frames are drawn with matplotlib's Agg canvas (no pyplot state): the static parts once, the
moving artists per frame on a copy of that background (blitting), and piped as raw RGB into the
ffmpeg binary that the ``imageio-ffmpeg`` package ships, encoding **H.264** (libx264,
``yuv420p``, ``+faststart``), which browsers play; OpenCV's wheels only write MPEG-4 part 2
(``mp4v``), which they do not. Snakemake's report shows MP4 files only as downloads, so
``player_html`` wraps the video into a small HTML page (the MP4 embedded as a data URI) that the
report shows inline.
"""

from __future__ import annotations

import base64
import html
import math
import os
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Rectangle

from physmotion.body import skeleton
from physmotion.cameras import camera as cam_mod
from physmotion.errors import InputError, reject_unknown_keys
from physmotion.evaluation import plausibility as pl
from physmotion.evaluation.feet import fit_mass_and_gravity
from physmotion.io.artifacts import Artifact, ArtifactError, chunk_title
from physmotion.io.atomic import atomic_path
from physmotion.report.style import STAGE_COLORS, STAGE_LABELS

RENDER_STAGES: tuple[str, ...] = ("gt", "kinfit", "physfit")
"""Skeletons drawn in the 3D views, back to front (the physics fit on top)."""
BONES = np.array([(skeleton.PARENTS[j], j) for j in range(1, skeleton.NUM_JOINTS)])
"""(23, 2) parent -> child joint index of every bone."""
GRID_STEP_M = 0.5
FORCE_COLOR = "tab:green"
DETECTION_COLOR = "0.45"
MIN_CONFIDENCE = 0.3
"""Detections below this confidence are drawn as crosses (kinfit.min_confidence's default)."""


@dataclass(frozen=True)
class RenderOptions:
    """The ``render:`` config section (config.yaml; schema in workflow/schemas)."""

    enabled: bool = True
    fps: float = 25.0
    """Video frame rate: every ``round(artifact fps / fps)``-th frame is drawn, and the video
    runs at ``artifact fps / step`` (25 fps from 50 fps artifacts)."""
    width_px: int = 1280
    height_px: int = 480
    dpi: float = 100.0
    """Text size: the figure is ``width_px / dpi`` inches wide; fonts are in points."""
    max_seconds: float = 20.0
    """Only the first ``max_seconds`` of a longer chunk are rendered (0 or less: all)."""
    crf: int = 23
    """x264 constant rate factor: lower is better and bigger (18 looks lossless)."""
    force_scale_m: float = 0.5
    """Arrow length (m) of a contact force of one body weight m g."""
    force_arrows: str = "feet"
    """``points``: one arrow per contact point (8); ``feet``: one per foot, the sum of its 4
    forces drawn at its centre of pressure."""
    view_width_m: float = 2.6
    """Width (and height) of the world window of the front and side views (m)."""
    elevation_deg: float = 15.0
    """The front and side views look down by this angle (0: the ground is a line)."""
    min_confidence: float = MIN_CONFIDENCE

    @classmethod
    def from_config(cls, config: Mapping[str, Any] | None) -> RenderOptions:
        given = dict(config or {})
        reject_unknown_keys(given, [f.name for f in fields(cls)], "render")
        opts = replace(cls(), **given)
        if opts.width_px % 2 or opts.height_px % 2 or opts.width_px < 64 or opts.height_px < 64:
            raise InputError(
                f"config render: width_px and height_px must be even and >= 64 (H.264 with "
                f"yuv420p), got {opts.width_px} x {opts.height_px}"
            )
        if opts.fps <= 0 or opts.dpi <= 0 or opts.view_width_m <= 0:
            raise InputError("config render: fps, dpi and view_width_m must be > 0")
        if opts.force_arrows not in ("points", "feet"):
            raise InputError(
                "config render.force_arrows: expected 'points' or 'feet', got "
                f"{opts.force_arrows!r}"
            )
        return opts


# --- geometry ---------------------------------------------------------------------------------


def frame_step(source_fps: float, fps: float) -> int:
    """Every how many artifact frames one video frame is drawn (>= 1)."""
    return max(1, round(float(source_fps) / float(fps)))


def frame_indices(frames: int, source_fps: float, fps: float, max_seconds: float) -> np.ndarray:
    """Artifact frames drawn: every ``frame_step``-th, within the first ``max_seconds``."""
    stop = frames
    if max_seconds and max_seconds > 0:
        stop = min(frames, math.floor(max_seconds * source_fps + 1e-9) or 1)
    return np.arange(0, stop, frame_step(source_fps, fps))


def view_basis(heading_yaw: float, view: str, elevation_deg: float) -> np.ndarray:
    """(2, 3) world directions of the screen's right and up axes of an orthographic view.

    ``front`` looks at the subject from the front (its left on the screen's right, as a
    camera in front of it sees it); ``side`` from its right side (walking forward moves right).
    The view direction is tilted down by ``elevation_deg``.
    """
    forward = cam_mod.forward_from_yaw(heading_yaw)
    left = np.array([-forward[1], forward[0], 0.0])  # forward rotated +90 deg about z
    if view == "front":
        look = -forward
    elif view == "side":
        look = left  # from the right side, looking towards the subject's left
    else:
        raise ValueError(f"view {view!r}: expected 'front' or 'side'")
    up = np.array([0.0, 0.0, 1.0])
    right = np.cross(look, up)
    e = math.radians(elevation_deg)
    screen_up = math.sin(e) * look + math.cos(e) * up
    return np.stack([right, screen_up])


def ortho(points: np.ndarray, basis: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """(..., 2) screen coordinates (m) of (..., 3) world points relative to ``centre`` (3,)."""
    return (np.asarray(points, dtype=np.float64) - centre) @ basis.T


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """(T, D) centred moving average over ``window`` frames, the ends padded by repetition."""
    x = np.asarray(x, dtype=np.float64)
    w = max(1, int(window))
    if w == 1 or x.shape[0] < 2:
        return x.copy()
    pad_lo, pad_hi = (w - 1) // 2, w // 2
    padded = np.concatenate([np.repeat(x[:1], pad_lo, 0), x, np.repeat(x[-1:], pad_hi, 0)])
    kernel = np.ones(w) / w
    return np.stack(
        [np.convolve(padded[:, d], kernel, mode="valid") for d in range(x.shape[1])], axis=1
    )


def grid_segments(centre: np.ndarray, half_m: float, ground_z: float) -> np.ndarray:
    """(N, 2, 3) world segments of the ground grid (lines at multiples of GRID_STEP_M) within
    ``half_m`` of ``centre`` in x and y."""
    lo, hi = centre[:2] - half_m, centre[:2] + half_m
    segs = []
    for x in np.arange(math.ceil(lo[0] / GRID_STEP_M), math.floor(hi[0] / GRID_STEP_M) + 1):
        segs.append([[x * GRID_STEP_M, lo[1], ground_z], [x * GRID_STEP_M, hi[1], ground_z]])
    for y in np.arange(math.ceil(lo[1] / GRID_STEP_M), math.floor(hi[1] / GRID_STEP_M) + 1):
        segs.append([[lo[0], y * GRID_STEP_M, ground_z], [hi[0], y * GRID_STEP_M, ground_z]])
    return np.array(segs, dtype=np.float64).reshape(-1, 2, 3)


def bone_segments(joints2d: np.ndarray) -> np.ndarray:
    """(23, 2, 2) bone segments from (24, 2) joint positions."""
    return np.asarray(joints2d)[BONES]


def foot_arrows(points: np.ndarray, forces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per foot, the sum of its 4 contact forces and where to draw it: (T, 2, 3) origins (the
    centre of pressure, the points' mean weighted by max(f_z, 0); their plain mean where the
    foot carries no normal force) and (T, 2, 3) forces (N)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2, 4, 3)
    f = np.asarray(forces, dtype=np.float64).reshape(-1, 2, 4, 3)
    fz = np.maximum(f[..., 2], 0.0)
    total = fz.sum(-1, keepdims=True)
    w = np.where(total > 1e-9, fz / np.maximum(total, 1e-12), 0.25)
    return (w[..., None] * p).sum(2), f.sum(2)


def crop_window(
    pixels: np.ndarray, image_size: tuple[int, int], margin: float = 0.12, min_frac: float = 0.3
) -> tuple[float, float, float, float]:
    """A square pixel window ``(u0, u1, v0, v1)`` around every finite pixel of ``pixels``
    (..., 2), with ``margin`` of its side added, at least ``min_frac`` of the image's larger
    side, no larger than it, and shifted inside the image where it fits; the whole image if
    nothing is finite."""
    w, h = image_size
    pts = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if not len(pts):
        return -0.5, w - 0.5, -0.5, h - 0.5
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    side = float(np.max(hi - lo)) * (1.0 + 2.0 * margin)
    side = min(max(side, min_frac * max(w, h)), float(max(w, h)))
    centre = (lo + hi) / 2
    out = []
    for c, extent in zip(centre, (w, h), strict=True):
        a = c - side / 2
        if side <= extent:  # keep the window inside the image where it fits
            a = min(max(a, -0.5), extent - 0.5 - side)
        out += [a, a + side]
    return out[0], out[1], out[2], out[3]


# --- the scene --------------------------------------------------------------------------------


@dataclass
class VideoBackground:
    """The video behind the camera panel: ``frame_of[i]`` is the video frame shown at artifact
    frame ``i``; frames are undistorted with ``K`` and ``distortion`` so that the pinhole
    reprojection of the fit lines up with them."""

    path: str
    frame_of: np.ndarray
    K: np.ndarray
    distortion: np.ndarray


class _VideoFrames:
    """Sequential reader of a ``VideoBackground``: undistorted, cropped to the panel's window
    and scaled so its height is at most ``max_height`` px (the panel is smaller than that)."""

    def __init__(
        self, bg: VideoBackground, window: tuple[float, float, float, float], max_height: int
    ):
        import cv2

        self._cv2 = cv2
        self.bg = bg
        self.cap = cv2.VideoCapture(bg.path)
        if not self.cap.isOpened():
            raise InputError(f"{bg.path}: render: cannot open the video behind the camera view")
        self.next_index = 0
        self.current: np.ndarray | None = None
        u0, u1, v0, v1 = window
        self.cols = (max(0, math.floor(u0 + 0.5)), math.ceil(u1 + 0.5))
        self.rows = (max(0, math.floor(v0 + 0.5)), math.ceil(v1 + 0.5))
        self.max_height = max_height

    def frame(self, index: int) -> np.ndarray | None:
        """RGB crop of video frame ``index`` (frames must be asked for in increasing order)."""
        cv2 = self._cv2
        while self.next_index <= index:
            ok, bgr = self.cap.read()
            if not ok:
                return self.current
            self.next_index += 1
            if self.next_index - 1 == index:
                img = cv2.undistort(bgr, self.bg.K, self.bg.distortion)
                img = img[self.rows[0] : self.rows[1], self.cols[0] : self.cols[1]]
                if img.shape[0] > self.max_height:
                    f = self.max_height / img.shape[0]
                    img = cv2.resize(img, None, fx=f, fy=f, interpolation=cv2.INTER_AREA)
                self.current = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        return self.current

    def extent(self) -> tuple[float, float, float, float]:
        """imshow extent (left, right, bottom, top) in pixel coordinates."""
        return (self.cols[0] - 0.5, self.cols[1] - 0.5, self.rows[1] - 0.5, self.rows[0] - 0.5)

    def close(self) -> None:
        self.cap.release()


@dataclass
class Scene:
    """Everything one render draws, per artifact frame (SI units, world frame).

    Attributes:
        joints: stage -> (T, 24, 3) joints (``gt`` optional; the physics fit required).
        points, forces, contact: the physics fit's (T, 8, 3) contact points, forces (N) and
            (T, 8) contact variable c.
        body_weight_N: m g of the fitted body (the force arrows' scale).
        K, R, t, image_size: the camera of the 2D panel.
        keypoints2d, confidence: (T, 24, 2) px detections and (T, 24) confidence.
        fps: the artifacts' frame rate; title: the chunk's name; ground_z: the ground height.
        video: the video behind the camera panel (video datasets), else None.
    """

    joints: dict[str, np.ndarray]
    points: np.ndarray
    forces: np.ndarray
    contact: np.ndarray
    body_weight_N: float
    camera: cam_mod.Camera
    keypoints2d: np.ndarray
    confidence: np.ndarray
    fps: float
    title: str = ""
    ground_z: float = 0.0
    video: VideoBackground | None = None

    @property
    def frames(self) -> int:
        return int(self.joints["physfit"].shape[0])

    def reference(self) -> np.ndarray:
        """(T, 24, 3) the joints the views follow and face: the ground truth if present."""
        return self.joints.get("gt", self.joints["physfit"])


def _legend_handles(o: RenderOptions, stages: Sequence[str] = RENDER_STAGES) -> list[Line2D]:
    h = [
        Line2D([], [], color=STAGE_COLORS[st], lw=2.2, label=STAGE_LABELS[st])
        for st in RENDER_STAGES
        if st in stages
    ]
    per = "per foot" if o.force_arrows == "feet" else "per point"
    h.append(
        Line2D(
            [],
            [],
            color=FORCE_COLOR,
            lw=2.0,
            marker=">",
            markersize=5,
            label=f"contact force {per} (m g = {o.force_scale_m:g} m)",
        )
    )
    h.append(
        Line2D(
            [], [], color=FORCE_COLOR, lw=0, marker="o", markersize=5, label="in contact (c ≥ 0.5)"
        )
    )
    h.append(
        Line2D(
            [],
            [],
            color="0.2",
            lw=0.8,
            marker="o",
            markersize=3,
            label="2D detections (x: low conf.)",
        )
    )
    return h


class Renderer:
    """Draws the frames of one ``Scene`` as (H, W, 3) uint8 RGB arrays."""

    def __init__(self, scene: Scene, options: RenderOptions):
        self.scene = scene
        self.opts = options
        ref = scene.reference()
        yaw = mean_heading_from_joints(ref)
        self.bases = {v: view_basis(yaw, v, options.elevation_deg) for v in ("front", "side")}
        ground = np.concatenate([ref[:, 0, :2], np.full((scene.frames, 1), scene.ground_z)], 1)
        self.centres = moving_average(ground, round(scene.fps))
        scale = options.force_scale_m / max(scene.body_weight_N, 1e-9)
        if options.force_arrows == "feet":
            origins, forces = foot_arrows(scene.points, scene.forces)
        else:
            origins, forces = scene.points, np.asarray(scene.forces, dtype=np.float64)
        self.arrow_origins, self.arrow_vectors = origins, forces * scale
        pix = cam_mod.project(scene.joints["physfit"], scene.camera)
        behind = cam_mod.world_to_camera(scene.joints["physfit"], scene.camera)[..., 2] <= 0
        pix[behind] = np.nan
        self.pixels = pix
        both = np.concatenate([pix, np.asarray(scene.keypoints2d, dtype=np.float64)], axis=1)
        self.window = crop_window(both, scene.camera.image_size)
        # the force arrows in the camera view: contact point -> point + scaled force, projected
        tips = cam_mod.project(self.arrow_origins + self.arrow_vectors, scene.camera)
        self.arrow_pixels = cam_mod.project(self.arrow_origins, scene.camera), tips
        self.video = (
            _VideoFrames(scene.video, self.window, options.height_px) if scene.video else None
        )
        self._build()

    # figure and artists
    def _build(self) -> None:
        o, s = self.opts, self.scene
        fig = Figure(figsize=(o.width_px / o.dpi, o.height_px / o.dpi), dpi=o.dpi)
        self.canvas = FigureCanvasAgg(fig)
        self.fig = fig
        pt = o.dpi / 72.0  # pixels per point
        top = 1.0 - 34.0 * pt / o.height_px
        bottom = 30.0 * pt / o.height_px
        gs = fig.add_gridspec(1, 3, left=0.01, right=0.99, top=top, bottom=bottom, wspace=0.05)
        half = o.view_width_m / 2
        self.animated: list[Any] = []
        self.views = {}
        n_arrows = self.arrow_origins.shape[1]
        for k, view in enumerate(("front", "side")):
            ax = fig.add_subplot(gs[0, k])
            ax.set_xlim(-half, half)
            ax.set_ylim(-0.18 * o.view_width_m, 0.82 * o.view_width_m)
            ax.set_aspect("equal", adjustable="box")
            ax.set_xticks([])
            ax.set_yticks([])
            what = "front view" if view == "front" else "side view (from the right)"
            ax.set_title(f"{what}, ground grid {GRID_STEP_M:g} m", fontsize=9)
            grid = LineCollection([], colors="0.8", linewidths=0.7)
            ax.add_collection(grid)
            skel = {}
            for stage in RENDER_STAGES:
                if stage not in s.joints:
                    continue
                lc = LineCollection(
                    [],
                    colors=STAGE_COLORS[stage],
                    linewidths=2.6 if stage == "physfit" else 2.0,
                    alpha=0.85,
                    capstyle="round",
                )
                ax.add_collection(lc)
                skel[stage] = lc
            dots = ax.scatter([], [], s=14, color=FORCE_COLOR, zorder=4)
            zeros = np.zeros(n_arrows)
            arrows = ax.quiver(
                zeros,
                zeros,
                zeros,
                zeros,
                angles="xy",
                scale_units="xy",
                scale=1.0,
                color=FORCE_COLOR,
                width=0.008 if o.force_arrows == "feet" else 0.006,
                headwidth=3.0,
                headlength=3.5,
                headaxislength=3.0,
                minlength=0.0,
                zorder=5,
            )
            self.views[view] = {"grid": grid, "skel": skel, "dots": dots, "arrows": arrows}
            self.animated += [grid, *skel.values(), dots, arrows]
        ax = fig.add_subplot(gs[0, 2])
        w, h = s.camera.image_size
        u0, u1, v0, v1 = self.window
        ax.set_xlim(u0, u1)
        ax.set_ylim(v1, v0)
        ax.set_aspect("equal", adjustable="box")
        ax.tick_params(labelsize=7, length=2, pad=1)
        ax.set_title(f"camera view (px, of {w} x {h}), physics fit reprojected", fontsize=9)
        ax.add_patch(
            Rectangle((-0.5, -0.5), w, h, fill=False, edgecolor="0.6", lw=1.0, ls="--", zorder=0)
        )
        self.cam = {}
        if self.video is not None:
            self.cam["video"] = ax.imshow(
                np.zeros((2, 2, 3), dtype=np.uint8), extent=self.video.extent(), zorder=0.5
            )
            ax.set_xlim(u0, u1)
            ax.set_ylim(v1, v0)
            ax.set_title("video (undistorted), physics fit reprojected", fontsize=9)
        phys2d = LineCollection([], colors=STAGE_COLORS["physfit"], linewidths=2.2, alpha=0.8)
        ax.add_collection(phys2d)
        det_lines = LineCollection([], colors=DETECTION_COLOR, linewidths=0.8)
        ax.add_collection(det_lines)
        det_ok = ax.scatter([], [], s=9, color="0.2", zorder=3)
        det_low = ax.scatter([], [], s=16, marker="x", color="0.2", linewidths=0.9, zorder=3)
        force2d = LineCollection([], colors=FORCE_COLOR, linewidths=2.0, zorder=5)
        ax.add_collection(force2d)
        self.cam |= {
            "phys": phys2d,
            "det_lines": det_lines,
            "det_ok": det_ok,
            "det_low": det_low,
            "forces": force2d,
        }
        self.animated += list(self.cam.values())
        y_text = 1.0 - 4.0 * pt / o.height_px
        fig.text(0.01, y_text, s.title, ha="left", va="top", fontsize=10, weight="bold")
        self.clock = fig.text(
            0.99, y_text, "", ha="right", va="top", fontsize=10, family="monospace"
        )
        self.animated.append(self.clock)
        fig.legend(
            handles=_legend_handles(o, tuple(s.joints)),
            loc="lower center",
            ncol=6,
            fontsize=8,
            frameon=False,
            bbox_to_anchor=(0.5, 0.0),
        )
        for a in self.animated:
            a.set_animated(True)
        self.canvas.draw()
        self.background = self.canvas.copy_from_bbox(fig.bbox)

    def _update(self, i: int) -> None:
        s = self.scene
        centre = self.centres[i]
        world_grid = grid_segments(centre, self.opts.view_width_m, s.ground_z)
        c_ok = np.asarray(s.contact[i]) >= 0.5
        for view, parts in self.views.items():
            basis = self.bases[view]
            parts["grid"].set_segments(ortho(world_grid, basis, centre))
            for stage, lc in parts["skel"].items():
                lc.set_segments(bone_segments(ortho(s.joints[stage][i], basis, centre)))
            vec = self.arrow_vectors[i] @ basis.T
            parts["arrows"].set_offsets(ortho(self.arrow_origins[i], basis, centre))
            parts["arrows"].set_UVC(vec[:, 0], vec[:, 1])
            pts = ortho(s.points[i][c_ok], basis, centre)
            parts["dots"].set_offsets(pts.reshape(-1, 2))
        kp = np.asarray(s.keypoints2d[i], dtype=np.float64)
        ok = np.asarray(s.confidence[i]) >= self.opts.min_confidence
        self.cam["phys"].set_segments(bone_segments(self.pixels[i]))
        self.cam["det_lines"].set_segments(bone_segments(kp))
        self.cam["det_ok"].set_offsets(kp[ok].reshape(-1, 2))
        self.cam["det_low"].set_offsets(kp[~ok].reshape(-1, 2))
        base, tip = self.arrow_pixels[0][i], self.arrow_pixels[1][i]
        self.cam["forces"].set_segments(np.stack([base, tip], axis=1))
        if self.video is not None and s.video is not None:
            img = self.video.frame(int(s.video.frame_of[i]))
            if img is not None:
                self.cam["video"].set_data(img)
        self.clock.set_text(f"frame {i:4d}  t = {i / s.fps:6.2f} s")

    def frame(self, i: int) -> np.ndarray:
        """(H, W, 3) uint8 RGB image of artifact frame ``i``."""
        self._update(i)
        self.canvas.restore_region(self.background)
        for a in self.animated:
            self.fig.draw_artist(a)
        rgba = np.asarray(self.canvas.buffer_rgba())
        if rgba.shape[:2] != (self.opts.height_px, self.opts.width_px):
            raise RuntimeError(
                f"render: canvas is {rgba.shape[1]} x {rgba.shape[0]} px, expected "
                f"{self.opts.width_px} x {self.opts.height_px}"
            )
        return np.ascontiguousarray(rgba[..., :3])

    def close(self) -> None:
        self.fig.clear()
        if self.video is not None:
            self.video.close()


def mean_heading_from_joints(joints: np.ndarray) -> float:
    """Mean heading yaw (rad, physmotion.cameras.camera's convention) of (T, 24, 3) joints: the
    circular mean of the facing direction, the hips' right-to-left axis turned -90 deg about z.
    """
    left = joints[:, 1, :2] - joints[:, 2, :2]  # right hip -> left hip: the person's left
    left = left / np.maximum(np.linalg.norm(left, axis=1, keepdims=True), 1e-9)
    forward = np.stack([left[:, 1], -left[:, 0], np.zeros(len(left))], axis=1).mean(axis=0)
    return float(cam_mod.yaw_from_forward(forward))


# --- encoding ---------------------------------------------------------------------------------


def ffmpeg_exe() -> str:
    """The ffmpeg binary of the ``imageio-ffmpeg`` package (with libx264)."""
    import imageio_ffmpeg

    return imageio_ffmpeg.get_ffmpeg_exe()


def encode_mp4(
    frames: Iterator[np.ndarray],
    path: str | os.PathLike,
    fps: float,
    size: tuple[int, int],
    crf: int = 23,
    threads: int = 1,
) -> Path:
    """Encode (H, W, 3) uint8 RGB frames to an H.264 MP4 at ``path``, atomically.

    libx264, ``yuv420p`` (what browsers decode), ``+faststart`` (the index first, so playback
    starts before the download ends); ``size`` = (width, height), both even.
    """
    import imageio_ffmpeg

    w, h = size
    if w % 2 or h % 2:
        raise ValueError(f"H.264 with yuv420p needs an even frame size, got {w} x {h}")
    with atomic_path(path, suffix=".tmp.mp4") as tmp:
        writer = imageio_ffmpeg.write_frames(
            str(tmp),
            (w, h),
            fps=float(fps),
            codec="libx264",
            pix_fmt_in="rgb24",
            pix_fmt_out="yuv420p",
            quality=None,
            macro_block_size=2,
            ffmpeg_log_level="error",
            output_params=[
                "-crf",
                str(int(crf)),
                "-preset",
                "medium",
                "-threads",
                str(max(1, int(threads))),
                "-movflags",
                "+faststart",
            ],
        )
        writer.send(None)  # start ffmpeg
        try:
            for frame in frames:
                if frame.shape != (h, w, 3) or frame.dtype != np.uint8:
                    raise ValueError(
                        f"frame {frame.shape} {frame.dtype}, expected ({h}, {w}, 3) uint8"
                    )
                writer.send(frame)
        finally:
            writer.close()
    return Path(path)


def player_html(mp4: str | os.PathLike, title: str = "") -> str:
    """A standalone HTML page that plays ``mp4`` (embedded as a data URI) in a ``<video>``."""
    data = base64.b64encode(Path(mp4).read_bytes()).decode("ascii")
    t = html.escape(title or Path(mp4).name)
    return (
        "<!DOCTYPE html>\n"
        f'<html><head><meta charset="utf-8"><title>{t}</title>'
        "<style>body{font-family:sans-serif;margin:1em}video{max-width:100%}</style></head>\n"
        f"<body><p>{t}</p>\n"
        '<video controls loop muted autoplay playsinline preload="auto" '
        f'src="data:video/mp4;base64,{data}"></video>\n'
        "</body></html>\n"
    )


# --- artifacts -> MP4 -------------------------------------------------------------------------


def _read_motion(art: Artifact, frames: int) -> np.ndarray:
    j = art.read("joints")
    if j.shape != (frames, skeleton.NUM_JOINTS, 3):
        raise ArtifactError(
            f"{art.path}: joints {j.shape}, expected ({frames}, {skeleton.NUM_JOINTS}, 3)"
        )
    return np.asarray(j, dtype=np.float64)


def chunk_scene(
    ingest: str | os.PathLike | None,
    kinfit: str | os.PathLike | None,
    physfit: str | os.PathLike,
    keypoints: str | os.PathLike,
) -> Scene:
    """Read one chunk's artifacts into a ``Scene`` (``ingest``/``kinfit`` may be None: that
    skeleton is left out). A missing file or dataset is an ArtifactError naming both."""
    phys = Artifact(physfit)
    frames = int(phys.read("joints").shape[0])
    joints = {}
    for stage, path in (("gt", ingest), ("kinfit", kinfit)):
        if path is not None:
            art = Artifact(path)
            if art.fps != phys.fps:
                raise ArtifactError(f"{art.path}: fps {art.fps} differs from {phys.path}'s")
            joints[stage] = _read_motion(art, frames)
    joints["physfit"] = _read_motion(phys, frames)
    forces = np.asarray(phys.read("contact/forces"), dtype=np.float64)
    points = np.asarray(phys.read("contact/points"), dtype=np.float64)
    c = np.asarray(phys.read("contact/c"), dtype=np.float64)
    for name, arr, shape in (
        ("contact/forces", forces, (frames, pl.NUM_CONTACTS, 3)),
        ("contact/points", points, (frames, pl.NUM_CONTACTS, 3)),
        ("contact/c", c, (frames, pl.NUM_CONTACTS)),
    ):
        if arr.shape != shape:
            raise ArtifactError(f"{phys.path}: {name} {arr.shape}, expected {shape}")
    mass, gravity = fit_mass_and_gravity(phys)
    weight = mass * gravity
    size = tuple(int(v) for v in phys.read("camera/image_size"))
    camera = cam_mod.Camera(
        K=np.asarray(phys.read("camera/K"), dtype=np.float64),
        R=np.asarray(phys.read("camera/R"), dtype=np.float64),
        t=np.asarray(phys.read("camera/t"), dtype=np.float64),
        image_size=(size[0], size[1]),
    )
    kp = Artifact(keypoints)
    k2d = np.asarray(kp.read("keypoints2d"), dtype=np.float64)
    conf = np.asarray(kp.read("confidence"), dtype=np.float64)
    if k2d.shape != (frames, skeleton.NUM_JOINTS, 2) or conf.shape != (frames, skeleton.NUM_JOINTS):
        raise ArtifactError(
            f"{kp.path}: keypoints2d {k2d.shape} / confidence {conf.shape} do not match the "
            f"{frames} frames of {phys.path}"
        )
    ground_z = 0.0
    if ingest is not None:
        ground_z = float(Artifact(ingest).config.get("ground_offset_m", 0.0) or 0.0)
    video = None
    if "video_path" in kp.attrs:  # a video chunk: its frames behind the camera view
        video_fps = float(kp.attrs["video_fps"])
        start = int(kp.attrs.get("chunk_start", 0))
        frame_of = np.round((start + np.arange(frames)) / float(phys.fps) * video_fps)
        video = VideoBackground(
            path=str(kp.attrs["video_path"]),
            frame_of=frame_of.astype(np.int64),
            K=camera.K,
            distortion=np.asarray(kp.read("camera/distortion"), dtype=np.float64),
        )
    return Scene(
        joints=joints,
        points=points,
        forces=forces,
        contact=c,
        body_weight_N=weight,
        camera=camera,
        keypoints2d=k2d,
        confidence=conf,
        fps=float(phys.fps),
        title=chunk_title(phys),
        ground_z=ground_z,
        video=video,
    )


def render_scene(
    scene: Scene, out_mp4: str | os.PathLike, options: RenderOptions, threads: int = 1
) -> dict[str, Any]:
    """Render ``scene`` to an H.264 MP4; returns what was written (frames, fps, size)."""
    idx = frame_indices(scene.frames, scene.fps, options.fps, options.max_seconds)
    fps = scene.fps / frame_step(scene.fps, options.fps)
    renderer = Renderer(scene, options)
    try:
        encode_mp4(
            (renderer.frame(int(i)) for i in idx),
            out_mp4,
            fps,
            (options.width_px, options.height_px),
            options.crf,
            threads,
        )
    finally:
        renderer.close()
    return {
        "frames": len(idx),
        "fps": fps,
        "size": (options.width_px, options.height_px),
        "artifact_frames": [int(idx[0]), int(idx[-1])],
    }


def chunk_render(
    ingest: str | os.PathLike | None,
    kinfit: str | os.PathLike | None,
    physfit: str | os.PathLike,
    keypoints: str | os.PathLike,
    out_mp4: str | os.PathLike,
    out_html: str | os.PathLike | None = None,
    options: Mapping[str, Any] | RenderOptions | None = None,
    threads: int = 1,
) -> dict[str, Any]:
    """Render one chunk (``chunk_scene``) to ``out_mp4`` and, if given, its report page
    ``out_html`` (``player_html``), both atomically."""
    opts = options if isinstance(options, RenderOptions) else RenderOptions.from_config(options)
    scene = chunk_scene(ingest, kinfit, physfit, keypoints)
    info = render_scene(scene, out_mp4, opts, threads)
    if out_html is not None:
        with atomic_path(out_html, suffix=".tmp.html") as tmp:
            Path(tmp).write_text(player_html(out_mp4, scene.title))
    return info

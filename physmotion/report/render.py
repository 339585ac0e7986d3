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
moving artists per frame on a copy of that background (blitting), and encoded to H.264
(physmotion.report.mp4); what is drawn is a ``Scene`` read from the chunk's artifacts
(physmotion.report.scene).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Rectangle

from physmotion.body import skeleton
from physmotion.cameras import camera as cam_mod
from physmotion.errors import InputError, reject_unknown_keys
from physmotion.io.atomic import atomic_path
from physmotion.report.mp4 import encode_mp4, player_html
from physmotion.report.scene import Scene, VideoFrames, chunk_scene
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


# --- drawing a scene --------------------------------------------------------------------------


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
            VideoFrames(scene.video, self.window, options.height_px) if scene.video else None
        )
        self._build()

    # figure and artists
    def _build(self) -> None:
        """The figure, its static parts drawn once (the background) and its moving artists
        (``self.animated``), drawn per frame by ``frame``."""
        o, s = self.opts, self.scene
        fig = Figure(figsize=(o.width_px / o.dpi, o.height_px / o.dpi), dpi=o.dpi)
        self.canvas = FigureCanvasAgg(fig)
        self.fig = fig
        pt = o.dpi / 72.0  # pixels per point
        top = 1.0 - 34.0 * pt / o.height_px
        bottom = 30.0 * pt / o.height_px
        gs = fig.add_gridspec(1, 3, left=0.01, right=0.99, top=top, bottom=bottom, wspace=0.05)
        self.animated: list[Any] = []
        self.views = {}
        for k, view in enumerate(("front", "side")):
            parts = self._build_view(fig.add_subplot(gs[0, k]), view)
            self.views[view] = parts
            self.animated += [
                parts["grid"],
                *parts["skel"].values(),
                parts["dots"],
                parts["arrows"],
            ]
        self.cam = self._build_camera_view(fig.add_subplot(gs[0, 2]))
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

    def _build_view(self, ax: Axes, view: str) -> dict[str, Any]:
        """One orthographic view's axes and its moving artists: the ground grid, a skeleton
        per stage, the contact dots and the force arrows."""
        o, s = self.opts, self.scene
        half = o.view_width_m / 2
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
        zeros = np.zeros(self.arrow_origins.shape[1])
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
        return {"grid": grid, "skel": skel, "dots": dots, "arrows": arrows}

    def _build_camera_view(self, ax: Axes) -> dict[str, Any]:
        """The camera panel's axes (the image frame, the video behind it) and its moving
        artists: the reprojected physics fit, the detections and the force arrows."""
        s = self.scene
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
        cam = {}
        if self.video is not None:
            cam["video"] = ax.imshow(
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
        return cam | {
            "phys": phys2d,
            "det_lines": det_lines,
            "det_ok": det_ok,
            "det_low": det_low,
            "forces": force2d,
        }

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


# --- artifacts -> MP4 -------------------------------------------------------------------------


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

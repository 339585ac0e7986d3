"""Per-chunk diagnostic plots (PNG) of the fits (docs/report.md).

One function per plot, each taking arrays (SI units, world frame, z up) and returning a
matplotlib ``Figure``; ``chunk_plots`` reads a chunk's artifacts, draws all five and writes
them atomically:

* ``contact_force_figure``: vertical contact force per foot over time (physics fit), the
  ground truth's contact phases shaded, body weight m g marked (paper eq. 3-5, Table 2);
* ``foot_height_figure``: height of each foot's lowest contact point (GT / kin / phys);
* ``root_trajectory_figure``: the pelvis path seen from above;
* ``jitter_figure``: per-joint e_smooth (eq. 8-10) of smooth / kin / phys;
* ``loss_figure``: the fits' weighted loss terms per L-BFGS iteration.

The figures' colours, labels and canvas are physmotion.report.style's; the per-foot
reductions of the contact arrays are physmotion.evaluation.feet's.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from physmotion.body import skeleton
from physmotion.evaluation import plausibility as pl
from physmotion.evaluation.feet import (
    contact_forces_and_weight,
    foot_contact,
    foot_vertical_forces,
    lowest_point_heights,
)
from physmotion.evaluation.metrics import smoothness_errors_mm
from physmotion.io.artifacts import Artifact, ArtifactError, chunk_title
from physmotion.report.style import (
    FEET,
    FOOT_COLORS,
    STAGE_COLORS,
    STAGE_LABELS,
    new_figure,
    save_figure,
    set_figure_title,
    shade_runs,
)

PLOT_NAMES: tuple[str, ...] = (
    "contact_forces",
    "foot_heights",
    "root_trajectory",
    "jitter",
    "losses",
)
"""The PNGs ``chunk_plots`` writes (``<name>.png``), in report order."""
MIN_TRAJECTORY_EXTENT_M = 0.5
"""The trajectory plot shows at least this many metres in x and y (a standing person's few
centimetres of drift would otherwise fill the frame)."""
LOSS_RANGE = 1e-6
"""The loss plot's y axis spans down to this fraction of the smallest total."""
_LOSS_STYLES = ("-", "-.")


# --- helpers on arrays ------------------------------------------------------------------------


def per_joint_acceleration_mm(pred: np.ndarray) -> np.ndarray:
    """(15,) mean second difference ``||p_{t+1} - 2 p_t + p_{t-1}||`` (mm per frame^2) of each
    evaluation joint: the jitter of a motion when there is no ground truth to compare with."""
    acc = np.diff(np.asarray(pred)[:, list(skeleton.EVAL_JOINTS)], n=2, axis=0)
    return np.linalg.norm(acc, axis=-1).mean(axis=0) * 1000.0


def per_joint_e_smooth(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """(15,) e_smooth (mm) of each evaluation joint: metrics.smoothness_errors_mm, mean over
    frames (the joints' mean is the table's ``e_smooth_mm``)."""
    return smoothness_errors_mm(np.asarray(pred), np.asarray(gt)).mean(axis=0)


def _time(frames: int, fps: float) -> np.ndarray:
    return np.arange(frames) / float(fps)


# --- (a) contact forces -----------------------------------------------------------------------


def contact_force_figure(
    forces: np.ndarray,
    point_labels: np.ndarray | None,
    fps: float,
    body_mass_kg: float,
    gravity: float = pl.GRAVITY,
    title: str = "",
) -> Figure:
    """Vertical contact force per foot over time, GT contact phases shaded, m g marked.

    Args:
        forces: (T, 8, 3) contact forces (N, world frame) of the physics fit.
        point_labels: (T, 8) bool GT contact labels (plausibility.gt_contact_labels); a foot is
            shaded where any of its points is in contact. None: no ground truth, no shading.
        body_mass_kg, gravity: the body weight m g (N) drawn as a dashed line; the right axis
            reads the force in multiples of it.

    One panel per foot (left, right), each with one force line and the weight line.
    """
    fz = foot_vertical_forces(forces)
    feet = (
        np.zeros((fz.shape[0], 2), dtype=bool)
        if point_labels is None
        else foot_contact(point_labels)
    )
    if feet.shape[0] != fz.shape[0]:
        raise ValueError(f"contact labels have {feet.shape[0]} frames, forces {fz.shape[0]}")
    weight = float(body_mass_kg) * float(gravity)
    t = _time(fz.shape[0], fps)
    top = max(1.25 * weight, 1.05 * float(np.nanmax(fz, initial=0.0)))
    bottom = min(0.0, 1.05 * float(np.nanmin(fz, initial=0.0)))
    fig = new_figure(13, 6.5)
    axes = fig.subplots(2, 1)
    for i, (ax, foot) in enumerate(zip(axes, FEET, strict=True)):
        shade_runs(ax, feet[:, i], fps, "ground-truth contact", "contact")
        ax.plot(t, fz[:, i], color=FOOT_COLORS[i], lw=1.6, label=f"{foot} foot (sum of 4 points)")
        ax.axhline(
            weight, color="black", ls="--", lw=1.0, label=f"body weight m g = {weight:.0f} N"
        )
        ax.set_xlim(t[0], t[-1] if len(t) > 1 else t[0] + 1.0 / fps)
        ax.set_ylim(bottom, top)
        ax.set_title(f"{foot} foot", loc="left")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("vertical force (N)")
        ax.grid(alpha=0.3)
        sec = ax.secondary_yaxis(
            "right", functions=(lambda f, w=weight: f / w, lambda b, w=weight: b * w)
        )
        sec.set_ylabel("vertical force (× body weight m g)")
        ax.legend(loc="upper left", bbox_to_anchor=(1.08, 1.0), fontsize=9, framealpha=0.9)
    set_figure_title(fig, title, "vertical contact force per foot (physics fit)")
    return fig


# --- (b) foot heights -------------------------------------------------------------------------


def foot_height_figure(
    heights: Mapping[str, np.ndarray],
    fps: float,
    point_labels: np.ndarray | None = None,
    ground_z: float = 0.0,
    title: str = "",
) -> Figure:
    """Height above the ground of each foot's lowest contact point over time.

    Args:
        heights: stage -> (T, 2) world z (m) of the lowest point of the left and right foot
            (``lowest_point_heights``), e.g. ``gt``, ``kinfit``, ``physfit``.
        point_labels: optional (T, 8) GT contact labels, shaded as in the force plot.
        ground_z: the ground plane's height (m); drawn as the line "ground" at 0 cm.

    One panel per foot; one line per stage plus the ground line; heights in cm.
    """
    if not heights:
        raise ValueError("foot_height_figure: no stage to plot")
    frames = next(iter(heights.values())).shape[0]
    t = _time(frames, fps)
    feet = foot_contact(point_labels) if point_labels is not None else None
    fig = new_figure(13, 6.5)
    axes = fig.subplots(2, 1)
    for i, (ax, foot) in enumerate(zip(axes, FEET, strict=True)):
        if feet is not None:
            shade_runs(ax, feet[:, i], fps, "ground-truth contact", "contact")
        for stage, h in heights.items():
            h = np.asarray(h, dtype=float)
            if h.shape != (frames, 2):
                raise ValueError(f"foot heights of {stage}: {h.shape}, expected ({frames}, 2)")
            ax.plot(
                t,
                (h[:, i] - ground_z) * 100.0,
                color=STAGE_COLORS.get(stage),
                lw=2.0 if stage == "gt" else 1.4,
                label=STAGE_LABELS.get(stage, stage),
            )
        ax.axhline(0.0, color="saddlebrown", lw=1.2, label="ground")
        ax.set_xlim(t[0], t[-1] if len(t) > 1 else t[0] + 1.0 / fps)
        ax.set_title(f"{foot} foot (lowest of its 4 contact points)", loc="left")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("height above ground (cm)")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=9, framealpha=0.9)
    set_figure_title(fig, title, "foot heights")
    return fig


# --- (c) root trajectory ----------------------------------------------------------------------


def root_trajectory_figure(roots: Mapping[str, np.ndarray], title: str = "") -> Figure:
    """The pelvis path seen from above (world x-y, equal aspect), start of each path marked.

    Args:
        roots: stage -> (T, 3) pelvis positions (m), e.g. ``gt``, ``smooth``, ``kinfit``,
            ``physfit``.

    One axes; one line per stage; the starts as filled circles (a scatter), the ends as
    crosses.
    """
    if not roots:
        raise ValueError("root_trajectory_figure: no stage to plot")
    fig = new_figure(7.5, 7.0)
    ax = fig.subplots()
    xy_all = []
    for stage, r in roots.items():
        r = np.asarray(r, dtype=float)
        color = STAGE_COLORS.get(stage)
        ax.plot(
            r[:, 0],
            r[:, 1],
            color=color,
            lw=2.0 if stage == "gt" else 1.3,
            label=STAGE_LABELS.get(stage, stage),
        )
        ax.scatter(r[:1, 0], r[:1, 1], color=color, s=45, marker="o", zorder=3)
        ax.scatter(r[-1:, 0], r[-1:, 1], color=color, s=45, marker="x", zorder=3)
        xy_all.append(r[:, :2])
    xy = np.concatenate(xy_all)
    first = next(iter(roots.values()))
    ax.annotate(
        "start",
        (first[0, 0], first[0, 1]),
        xytext=(8, 8),
        textcoords="offset points",
        bbox={"boxstyle": "round", "fc": "white", "alpha": 0.8, "lw": 0},
    )
    centre = (np.nanmax(xy, axis=0) + np.nanmin(xy, axis=0)) / 2
    half = max(float(np.nanmax(np.ptp(xy, axis=0))) * 0.55, MIN_TRAJECTORY_EXTENT_M / 2)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(alpha=0.3)
    ax.scatter([], [], color="gray", marker="o", label="start")
    ax.scatter([], [], color="gray", marker="x", label="end")
    ax.legend(loc="best", fontsize=9, framealpha=0.9)
    set_figure_title(fig, title, "root (pelvis) trajectory from above")
    return fig


# --- (d) per-joint jitter ---------------------------------------------------------------------


def jitter_figure(
    errors: Mapping[str, np.ndarray],
    joint_names: Sequence[str] | None = None,
    title: str = "",
    metric: str | None = None,
) -> Figure:
    """Bar chart of per-joint e_smooth (mm) per stage (``per_joint_e_smooth``).

    Args:
        errors: stage -> (J,) per-joint e_smooth in mm, e.g. ``smooth``, ``kinfit``,
            ``physfit``.
        joint_names: J names (default: the 15 evaluation joints).
        metric: None for e_smooth; ``"acceleration"`` for ``per_joint_acceleration_mm`` (no
            ground truth).

    One axes; one group of bars per joint, one bar per stage (J x stages bar patches); the
    legend gives each stage's mean over joints (the tables' e_smooth_mm).
    """
    if not errors:
        raise ValueError("jitter_figure: no stage to plot")
    names = list(joint_names or [skeleton.JOINT_NAMES[j] for j in skeleton.EVAL_JOINTS])
    n = len(names)
    width = 0.8 / len(errors)
    x = np.arange(n)
    fig = new_figure(12, 5.5)
    ax = fig.subplots()
    for k, (stage, e) in enumerate(errors.items()):
        e = np.asarray(e, dtype=float)
        if e.shape != (n,):
            raise ValueError(f"jitter of {stage}: {e.shape}, expected ({n},)")
        ax.bar(
            x + (k - (len(errors) - 1) / 2) * width,
            e,
            width,
            color=STAGE_COLORS.get(stage),
            label=f"{STAGE_LABELS.get(stage, stage)} (mean {np.mean(e):.2f} mm)",
        )
    ax.set_xticks(x, [s.replace("_", " ") for s in names], rotation=40, ha="right")
    ax.set_xlabel("joint (15 evaluation joints)")
    if metric == "acceleration":
        ax.set_ylabel("mean acceleration (mm per frame²)")
        what = "per-joint jitter: mean acceleration, no ground truth (lower is smoother)"
    else:
        ax.set_ylabel("e_smooth (mm per frame)")
        what = "per-joint jitter e_smooth vs ground truth (lower is smoother)"
    ax.grid(axis="y", alpha=0.3)
    ax.legend(loc="upper left", fontsize=9, framealpha=0.9)
    set_figure_title(fig, title, what)
    return fig


# --- (e) loss curves --------------------------------------------------------------------------


def loss_figure(losses: Mapping[str, Mapping[str, np.ndarray]], title: str = "") -> Figure:
    """The fits' loss per L-BFGS iteration, log y: one panel per fit.

    Args:
        losses: fit -> {term -> (N,) weighted value per iteration}, each with a ``total``;
            e.g. ``{"kinfit": {...}, "physfit": {...}}`` from the artifacts' ``loss/*``.

    Each panel has one line per term (``total`` thick, black). A log axis cannot show
    non-positive values: a term that is negative somewhere (the GMM prior's negative
    log-likelihood) is drawn as its absolute value, dashed, and says so in the legend; a term
    that is 0 throughout has no visible line and says "(0)".
    """
    if not losses:
        raise ValueError("loss_figure: no fit to plot")
    fig = new_figure(13, 5.5)
    axes = np.atleast_1d(fig.subplots(1, len(losses)))
    for ax, (fit, terms) in zip(axes, losses.items(), strict=True):
        if "total" not in terms:
            raise ValueError(f"losses of {fit}: no 'total' term")
        others = sorted(k for k in terms if k != "total")
        total = np.abs(np.asarray(terms["total"], dtype=float))
        for k, name in enumerate(["total", *others]):
            v = np.asarray(terms[name], dtype=float)
            label, style = name, _LOSS_STYLES[(k - 1) // 10 % len(_LOSS_STYLES)]
            if np.all(v == 0):
                label = f"{name} (0)"
            elif np.nanmin(v) < 0:
                v, label, style = np.abs(v), f"|{name}| (negative)", ":"
            ax.plot(
                np.arange(len(v)),
                v,
                style if name != "total" else "-",
                color="black" if name == "total" else f"C{(k - 1) % 10}",
                lw=2.6 if name == "total" else 1.3,
                label=label,
            )
        ax.set_yscale("log")
        positive = total[np.isfinite(total) & (total > 0)]
        if positive.size:  # terms under 1e-6 of the total do not matter: keep the range useful
            ax.set_ylim(bottom=positive.min() * LOSS_RANGE)
        ax.set_title(STAGE_LABELS.get(fit, fit) + f" ({fit}.h5)", loc="left")
        ax.set_xlabel("L-BFGS iteration (count; 0 = start)")
        ax.set_ylabel("weighted loss term (dimensionless)")
        ax.grid(alpha=0.3)
        ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=8, framealpha=0.9)
    set_figure_title(fig, title, "loss per iteration of the fits")
    return fig


# --- artifacts -> PNGs ------------------------------------------------------------------------

_MOTION = ("root_pos", "root_quat", "local_quat", "bone_lengths")


def _points(art: Artifact) -> np.ndarray:
    return pl.contact_points_from_motion(**{n: art.read(n) for n in _MOTION})


def _losses(art: Artifact) -> dict[str, np.ndarray]:
    art.read("loss/total")  # a clear error naming the file if the fit stored no losses
    return {n.split("/", 1)[1]: art.read(n) for n in art.names() if n.startswith("loss/")}


def chunk_figures(
    ingest: str | os.PathLike | None,
    smooth: str | os.PathLike,
    kinfit: str | os.PathLike,
    physfit: str | os.PathLike,
    options: Mapping[str, Any] | None = None,
) -> dict[str, Figure]:
    """Read one chunk's artifacts and draw its five figures (name -> Figure, PLOT_NAMES order).

    ``options``: the ``evaluate:`` config section (``contact_height_m``,
    ``contact_speed_mps`` set the GT contact labels, as in the metrics). Every array is read
    before anything is drawn; a missing file or dataset is an ArtifactError naming both.
    Without ``ingest`` (video: no ground truth) there is no GT line or contact shading, and the
    jitter plot shows each joint's mean acceleration instead of e_smooth.
    """
    opts = {
        "contact_height_m": pl.CONTACT_HEIGHT_M,
        "contact_speed_mps": pl.CONTACT_SPEED_MPS,
        **{k: float(v) for k, v in (options or {}).items() if k.startswith("contact_")},
    }
    paths = (("gt", ingest), ("smooth", smooth), ("kinfit", kinfit), ("physfit", physfit))
    arts = {s: Artifact(p) for s, p in paths if p is not None}
    has_gt = "gt" in arts
    ref = arts["gt"] if has_gt else arts["physfit"]
    fps = ref.fps
    joints = {s: a.read("joints") for s, a in arts.items()}
    for s, j in joints.items():
        if arts[s].fps != fps:
            raise ArtifactError(
                f"{arts[s].path}: fps {arts[s].fps} differs from {ref.path}'s {fps}"
            )
        ref_joints = joints["gt" if has_gt else "physfit"]
        if j.shape != ref_joints.shape:
            raise ArtifactError(
                f"{arts[s].path}: joints {j.shape} do not match the shape {ref_joints.shape} "
                f"of {ref.path}"
            )
    frames = joints["gt" if has_gt else "physfit"].shape[0]
    ground_z = float(arts["gt"].config.get("ground_offset_m", 0.0) or 0.0) if has_gt else 0.0
    points = {s: _points(arts[s]) for s in ("gt", "kinfit", "physfit") if s in arts}
    labels = (
        pl.gt_contact_labels(
            points["gt"], fps, opts["contact_height_m"], opts["contact_speed_mps"], ground_z
        )
        if has_gt
        else None
    )
    forces, mass, gravity = contact_forces_and_weight(arts["physfit"], frames)
    losses = {s: _losses(arts[s]) for s in ("kinfit", "physfit")}
    title = chunk_title(ref)
    if has_gt:
        jitter = {
            s: per_joint_e_smooth(joints[s], joints["gt"]) for s in ("smooth", "kinfit", "physfit")
        }
    else:
        jitter = {s: per_joint_acceleration_mm(joints[s]) for s in ("smooth", "kinfit", "physfit")}

    return {
        "contact_forces": contact_force_figure(forces, labels, fps, mass, gravity, title),
        "foot_heights": foot_height_figure(
            {s: lowest_point_heights(p) for s, p in points.items()},
            fps,
            labels,
            ground_z,
            title,
        ),
        "root_trajectory": root_trajectory_figure({s: j[:, 0] for s, j in joints.items()}, title),
        "jitter": jitter_figure(jitter, title=title, metric=None if has_gt else "acceleration"),
        "losses": loss_figure(losses, title),
    }


def chunk_plots(
    ingest: str | os.PathLike | None,
    smooth: str | os.PathLike,
    kinfit: str | os.PathLike,
    physfit: str | os.PathLike,
    out_dir: str | os.PathLike,
    options: Mapping[str, Any] | None = None,
) -> dict[str, Path]:
    """Draw one chunk's five plots (``chunk_figures``) and write ``out_dir/<name>.png`` for
    every name of PLOT_NAMES, each atomically; returns name -> path."""
    figures = chunk_figures(ingest, smooth, kinfit, physfit, options)
    out = Path(out_dir)
    written = {}
    try:
        for name in PLOT_NAMES:
            written[name] = save_figure(figures[name], out / f"{name}.png")
    finally:
        for fig in figures.values():
            fig.clear()
    return written

"""The figures' common style and helpers (matplotlib only; docs/report.md).

Shared by the per-chunk plots (physmotion.report.plots), the renders (report.render), the
force-plate figure (report.force_plates_plot) and the synthesis figure (synthesis.plots), so that
a stage has one colour and one name everywhere. Torch-free: importing it loads no dynamics.

Figures are ``matplotlib.figure.Figure`` objects on an Agg canvas (headless, PNG), not
registered with pyplot: the caller's pyplot backend is left alone and nothing global stays open.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from physmotion.io.atomic import atomic_path

DPI = 110
FEET: tuple[str, ...] = ("left", "right")
"""Foot 0 is contact points 0-3, foot 1 points 4-7 (physmotion.body.contacts)."""
STAGE_LABELS: dict[str, str] = {
    "gt": "ground truth",
    "smooth": "init (smooth)",
    "kinfit": "kinematic fit",
    "physfit": "physics fit",
}
STAGE_COLORS: dict[str, str] = {
    "gt": "black",
    "smooth": "tab:orange",
    "kinfit": "tab:blue",
    "physfit": "tab:red",
}
FOOT_COLORS: tuple[str, ...] = ("tab:green", "tab:purple")
CONTACT_SHADE = {"color": "tab:gray", "alpha": 0.25, "linewidth": 0}
"""How time spans are shaded (contact phases; frames a comparison does not score)."""


def new_figure(width: float, height: float) -> Figure:
    """A ``width`` x ``height`` inch figure (constrained layout, Agg canvas, the plots' DPI)."""
    fig = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def set_figure_title(fig: Figure, title: str, what: str) -> None:
    """The figure's title: ``title: what`` (``what`` alone without a title)."""
    fig.suptitle(f"{title}: {what}" if title else what, fontsize=13)


def save_figure(fig: Figure, path: str | os.PathLike) -> Path:
    """Write ``fig`` as PNG to ``path`` atomically (temporary sibling, then rename)."""
    with atomic_path(path, suffix=".tmp.png") as tmp:
        fig.savefig(tmp, format="png", dpi=DPI)
    return Path(path)


def label_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Runs of True in a (T,) bool array as ``(start, stop)`` frame ranges, stop exclusive."""
    m = np.asarray(mask, dtype=bool).astype(np.int8)
    edges = np.diff(np.concatenate([[0], m, [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return list(zip(starts.tolist(), stops.tolist(), strict=True))


def run_extent_s(start: int, stop: int, frames: int, fps: float) -> tuple[float, float]:
    """Time span (s) shaded for frames ``start .. stop-1``: half a frame either side of the
    run, clipped to the plotted range 0 .. (frames - 1) / fps."""
    lo = max(start - 0.5, 0.0) / fps
    hi = min(stop - 0.5, frames - 1.0) / fps
    return lo, hi


def shade_runs(ax: Axes, mask: np.ndarray, fps: float, label: str | None, gid: str) -> None:
    """Shade the runs of ``mask`` (T,) on ``ax`` (``CONTACT_SHADE``, artist id ``gid``); only
    the first span carries the legend label."""
    frames = len(mask)
    for start, stop in label_runs(mask):
        lo, hi = run_extent_s(start, stop, frames, fps)
        ax.axvspan(lo, hi, label=label, gid=gid, **CONTACT_SHADE)
        label = None

"""Sampled futures against the ground truth, for a few validation windows (PNG).

For each window two rows of panels, one column per joint (wrists and ankles by default): the
joint's forward (x) and up (z) offset from the pelvis in the window's canonical heading, over
time, history (grey) and ground-truth future (black) beside each sampled future (colours).
Time 0 is the last history frame. Matplotlib Agg, in physmotion.report.style's style.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from physmotion.body import skeleton
from physmotion.report.style import new_figure, save_figure, set_figure_title
from physmotion.synthesis.windows import FPS, POSE_JOINTS, SynthesisDataset

PLOT_JOINTS: tuple[str, ...] = ("left_wrist", "right_wrist", "left_ankle", "right_ankle")
"""The end effectors drawn by default: where sampled futures differ most."""
COORDS: tuple[tuple[str, int], ...] = (("forward", 0), ("up", 2))
"""(label, axis) of the drawn coordinates: x (the heading at time 0) and z (up)."""
HISTORY_COLOR = "0.6"
GT_COLOR = "black"
SAMPLE_COLORS: tuple[str, ...] = tuple(f"C{i}" for i in range(10))
"""Sample colours: matplotlib's default cycle (tab10)."""


def _column(joint: str, axis: int) -> int:
    """Window column of ``joint``'s coordinate ``axis`` (a pose column, 0..41)."""
    index = skeleton.JOINT_NAMES.index(joint)
    if index not in POSE_JOINTS:
        names = ", ".join(skeleton.JOINT_NAMES[j] for j in POSE_JOINTS)
        raise ValueError(f"joint '{joint}' is not in the synthesis pose ({names})")
    return 3 * POSE_JOINTS.index(index) + axis


def _batch(x: np.ndarray, ndim: int) -> np.ndarray:
    """A single window's array with a leading window axis added."""
    a = np.asarray(x, dtype=np.float64)
    return a[None] if a.ndim == ndim - 1 else a


def sampled_futures_figure(
    history: np.ndarray,
    futures: np.ndarray,
    gt_future: np.ndarray,
    *,
    fps: float = FPS,
    window_titles: Sequence[str] | None = None,
    joints: Sequence[str] = PLOT_JOINTS,
    title: str = "",
) -> Figure:
    """Figure of (W, H, D) histories, (W, K, F, D) sampled futures and (W, F, D) ground-truth
    futures (a single window may drop the W axis); D is 42 or 45 window columns."""
    hist, samp, gt = _batch(history, 3), _batch(futures, 4), _batch(gt_future, 3)
    if not (len(hist) == len(samp) == len(gt)) or samp.shape[2:] != gt.shape[1:]:
        raise ValueError(f"history {hist.shape}, futures {samp.shape}, gt {gt.shape} disagree")
    n_win, k = len(samp), samp.shape[1]
    t_hist = (np.arange(hist.shape[1]) - hist.shape[1] + 1) / fps
    t_fut = np.arange(1, gt.shape[1] + 1) / fps
    colors = [SAMPLE_COLORS[i % len(SAMPLE_COLORS)] for i in range(k)]
    fig = new_figure(3.4 * len(joints), 2.2 * len(COORDS) * n_win + 0.9)
    panels = []
    for w, sub in enumerate(np.atleast_1d(fig.subfigures(n_win, 1))):
        sub.suptitle(window_titles[w] if window_titles else f"window {w}", fontsize=10)
        axes = sub.subplots(len(COORDS), len(joints), sharex=True, squeeze=False)
        panels.append(axes)
        for r, (label, axis) in enumerate(COORDS):
            for c, joint in enumerate(joints):
                ax = axes[r, c]
                col = _column(joint, axis)
                for i in range(k):
                    ax.plot(t_fut, samp[w, i, :, col], color=colors[i], lw=0.9, alpha=0.8)
                ax.plot(t_hist, hist[w, :, col], color=HISTORY_COLOR, lw=2.0)
                ax.plot(t_fut, gt[w, :, col], color=GT_COLOR, lw=2.0)
                ax.axvline(0.0, color="0.3", lw=0.6, ls=":")
                ax.grid(alpha=0.3)
                if r == 0:
                    ax.set_title(joint.replace("_", " "), fontsize=9)
                if c == 0:
                    ax.set_ylabel(f"{label} from pelvis (m)", fontsize=8)
    for ax in panels[-1][-1]:
        ax.set_xlabel("time from the last history frame (s)")
    handles = [
        Line2D([], [], color=HISTORY_COLOR, lw=2.0, label="history (ground truth)"),
        Line2D([], [], color=GT_COLOR, lw=2.0, label="future (ground truth)"),
        *(Line2D([], [], color=colors[i], lw=0.9, label=f"sample {i + 1}") for i in range(k)),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 6))
    set_figure_title(fig, title, f"{k} sampled futures vs the ground truth")
    return fig


def plot_sampled_futures(
    history: np.ndarray,
    futures: np.ndarray,
    gt_future: np.ndarray,
    path: str | os.PathLike,
    **kwargs,
) -> Path:
    """Draw ``sampled_futures_figure`` (same arguments) and write it to ``path`` (PNG,
    atomically)."""
    return save_figure(sampled_futures_figure(history, futures, gt_future, **kwargs), path)


def pick_windows(count: int, n: int = 3) -> np.ndarray:
    """Indices of ``n`` windows spread evenly over ``count`` (all if fewer)."""
    if count <= n:
        return np.arange(count)
    return np.unique(np.linspace(0, count - 1, n).round().astype(int))


def window_title(data: SynthesisDataset, index: int, split: str = "val") -> str:
    """``val 12: s39/39_11/c00 frames 150-274`` for window ``index`` of a dataset's split."""
    ws = data.val if split == "val" else data.train
    chunk = data.chunks.iloc[int(ws.chunk_index[index])]
    start = int(ws.starts[index])
    name = "/".join(str(chunk[k]) for k in ("subject", "sequence", "chunk"))
    return f"{split} {index}: {name} frames {start}-{start + data.history + data.future - 1}"

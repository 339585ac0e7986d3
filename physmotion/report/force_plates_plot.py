"""The force-plate comparison's figure (docs/forces.md "Evaluation against force plates").

``grf_figure`` draws one chunk's ``physmotion.evaluation.force_plates.ChunkGRF``: the vertical
ground reaction force over time in body weights, per foot and in total, measured against the
physics fit (and its ablations) and the kinematic baselines; the frames the comparison does not
score shaded, each foot's measured and estimated stance as strips.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from physmotion.evaluation.force_plates import (
    BASELINE_GT,
    BASELINE_KINFIT,
    MEASURED,
    PHYSFIT,
    ChunkGRF,
)
from physmotion.report.style import (
    FEET,
    STAGE_COLORS,
    label_runs,
    new_figure,
    run_extent_s,
    set_figure_title,
    shade_runs,
)

METHOD_STYLES: dict[str, dict[str, Any]] = {
    MEASURED: {"color": "black", "lw": 2.2, "label": "measured (force plates)"},
    PHYSFIT: {"color": STAGE_COLORS["physfit"], "lw": 1.6, "label": "physics fit"},
    BASELINE_KINFIT: {
        "color": STAGE_COLORS["kinfit"],
        "lw": 1.3,
        "ls": "--",
        "label": "kinematic baseline (kinematic fit)",
    },
    BASELINE_GT: {
        "color": "tab:gray",
        "lw": 1.3,
        "ls": ":",
        "label": "kinematic baseline (ground-truth motion)",
    },
}
ABLATION_COLOR = "tab:pink"
"""Physics-fit ablations (any other method), dash-dotted."""
_STRIPS = ((MEASURED, -0.26, "black"), (PHYSFIT, -0.14, STAGE_COLORS["physfit"]))
_STRIP_HEIGHT = 0.09
_STRIP_LABELS = {MEASURED: "measured stance (strip)", PHYSFIT: "physics-fit stance (strip)"}


def _style(name: str) -> dict[str, Any]:
    return METHOD_STYLES.get(name, {"color": ABLATION_COLOR, "lw": 1.2, "ls": "-.", "label": name})


def grf_figure(chunk: ChunkGRF) -> Figure:
    """Vertical ground reaction force over time in body weights: left foot, right foot and
    both together; measured, physics fit (and ablations), the kinematic baselines. Frames not
    scored (``valid`` False) are shaded; under each foot's curves two strips mark the measured
    stance (force above the threshold) and the physics fit's stance
    (physmotion.evaluation.force_plates.physics_stance)."""
    t = np.arange(chunk.valid.shape[0]) / chunk.fps
    frames = len(t)
    series = {MEASURED: chunk.measured_bw, **chunk.estimates}
    fig = new_figure(13, 9.5)
    axes = fig.subplots(3, 1, sharex=True)
    top = 1.2
    for est in series.values():
        with np.errstate(invalid="ignore"):
            top = max(top, 1.08 * float(np.nanmax(est.sum(axis=1), initial=0.0)))
    for i, ax in enumerate(axes):
        shade_runs(ax, ~chunk.valid, chunk.fps, "not scored (off the plates)", "invalid")
        for name, est in series.items():
            y = est[:, i] if i < 2 else est.sum(axis=1)
            ax.plot(t, y, **_style(name))
        ax.axhline(1.0, color="black", lw=0.8, ls="--", alpha=0.6)
        if i < 2:
            for name, y0, color in _STRIPS:
                mask = chunk.measured_stance[:, i] if name == MEASURED else chunk.stance[name][:, i]
                spans = [
                    run_extent_s(a, b, frames, chunk.fps) for a, b in label_runs(np.asarray(mask))
                ]
                ax.broken_barh(
                    [(lo, hi - lo) for lo, hi in spans],
                    (y0, _STRIP_HEIGHT),
                    color=color,
                    gid=f"stance_{name}",
                )
            ax.set_title(f"{FEET[i]} foot", loc="left")
            ax.set_ylim(-0.3, top)
        else:
            ax.set_title("both feet (total)", loc="left")
            ax.set_ylim(-0.05, top)
        ax.set_ylabel("vertical force (BW)")
        ax.grid(alpha=0.3)
        ax.set_xlim(t[0], t[-1] if frames > 1 else t[0] + 1.0 / chunk.fps)
    handles, labels = axes[0].get_legend_handles_labels()
    for name, _, color in _STRIPS:
        handles.append(Patch(color=color))
        labels.append(_STRIP_LABELS[name])
    axes[0].legend(
        handles, labels, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, framealpha=0.9
    )
    axes[-1].set_xlabel("time (s)")
    set_figure_title(
        fig,
        chunk.title,
        f"vertical ground reaction force (body weights; measured: plate mass "
        f"{chunk.plate_mass_kg:.1f} kg)",
    )
    return fig

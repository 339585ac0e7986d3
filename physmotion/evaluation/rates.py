"""The frame rates the evaluation scores every chunk at (docs/metrics.md "Frame rates").

The working fps and the config's ``evaluate.extra_fps``, each a whole-number subsampling of
the artifacts' frames. Used by the per-chunk evaluation (evaluation.estimation), the tables'
script and the workflow's config check (workflow/rules/common.smk), so it sits here, below
the workflow.
"""

from __future__ import annotations

from collections.abc import Sequence

from physmotion.errors import ConfigError

EVALUATE_EXTRA_FPS: tuple[float, ...] = (25.0,)
"""Default of ``evaluate.extra_fps``: the rates evaluated besides the working fps (the paper
compares with PhysCap at 25 fps)."""


def evaluation_rates(
    fps: float, extra_fps: Sequence[float] | None = None
) -> list[tuple[float, int]]:
    """``(rate, step)`` pairs the evaluation scores every chunk at: the working ``fps`` (step
    1) first, then every rate of ``extra_fps`` (``evaluate.extra_fps``; None: the default
    EVALUATE_EXTRA_FPS) by descending rate, duplicates dropped. A rate is every ``step``-th
    frame of the artifacts, so ``fps / rate`` must be an integer >= 1 (ConfigError otherwise,
    naming the key and the rates that would do).
    """
    fps = float(fps)
    extra = EVALUATE_EXTRA_FPS if extra_fps is None else extra_fps
    steps = {1}
    for rate in extra:
        ratio = fps / float(rate) if float(rate) > 0 else 0.0
        step = round(ratio)
        if step < 1 or abs(ratio - step) > 1e-6 * step:
            options = ", ".join(f"{fps / k:.4g}" for k in range(2, 6))
            raise ConfigError(
                f"config: evaluate.extra_fps = {rate!r}: not the working fps {fps:g} divided by "
                f"an integer (a rate keeps every k-th frame); use {fps:g} / k for an integer "
                f"k >= 2, e.g. {options}"
            )
        steps.add(step)
    return [(fps / step, step) for step in sorted(steps)]

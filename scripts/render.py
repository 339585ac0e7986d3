"""render: ingest.h5 + kinfit.h5 + physfit.h5 + keypoints.h5 -> render.mp4 + render.html.

``snakemake.input``: ``ingest``, ``kinfit``, ``physfit``, ``keypoints`` (named, as
``workflow/rules/report.smk`` lists them); ``snakemake.output``: ``mp4`` (H.264) and ``html``
(the report's player page, the MP4 embedded). ``snakemake.params.options``: the ``render``
config section (physmotion.report.render.RenderOptions).
"""

import logging
import time
from typing import Any

from physmotion.report.render import chunk_render
from physmotion.workflow.stage import run_stage


def main(snakemake: Any, log: logging.Logger) -> None:
    start = time.perf_counter()
    info = chunk_render(
        getattr(snakemake.input, "ingest", None),  # none for video (no ground truth)
        snakemake.input.kinfit,
        snakemake.input.physfit,
        snakemake.input.keypoints,
        snakemake.output.mp4,
        snakemake.output.html,
        snakemake.params.options,
        threads=snakemake.threads,
    )
    log.info(
        "%d frames (artifact frames %d..%d) at %g fps, %d x %d px -> %s in %.1f s",
        info["frames"],
        *info["artifact_frames"],
        info["fps"],
        *info["size"],
        snakemake.output.mp4,
        time.perf_counter() - start,
    )


run_stage(snakemake, main)

"""plots: ingest.h5 + smooth.h5 + kinfit.h5 + physfit.h5 -> plots/*.png of one chunk.

``snakemake.input``: ``ingest`` (datasets with ground truth only), ``smooth``, ``kinfit``,
``physfit`` (named, as
``workflow/rules/report.smk`` lists them); ``snakemake.output``: one PNG per name of
``physmotion.report.plots.PLOT_NAMES``, all in one folder. ``snakemake.params.options``: the chunk's
metadata and the ``evaluate`` config section (the GT contact-label thresholds).
"""

import logging
from pathlib import Path
from typing import Any

from physmotion.report.plots import PLOT_NAMES, chunk_plots
from physmotion.workflow.stage import run_stage


def main(snakemake: Any, log: logging.Logger) -> None:
    outputs = {name: Path(snakemake.output[name]) for name in PLOT_NAMES}
    folders = {p.parent for p in outputs.values()}
    if len(folders) != 1 or any(p.name != f"{n}.png" for n, p in outputs.items()):
        raise ValueError(f"plots: outputs must be <folder>/<name>.png, got {outputs}")
    written = chunk_plots(
        getattr(snakemake.input, "ingest", None),  # none for video (no ground truth)
        snakemake.input.smooth,
        snakemake.input.kinfit,
        snakemake.input.physfit,
        folders.pop(),
        snakemake.params.options.get("evaluate"),
    )
    for name, path in written.items():
        log.info("%s -> %s", name, path)


run_stage(snakemake, main)

"""grf_compare: ingest.h5 (with measured forces) + kinfit.h5 + physfit.h5 -> grf.tsv +
plots/grf.png of one chunk (docs/forces.md "Evaluation against force plates").

``snakemake.input``: ``ingest``, ``kinfit``, ``physfit`` and ``ablations`` (the ablations'
physics fits, named by ``params.options["ablations"]``, as ``workflow/rules/grf.smk`` lists
them); ``snakemake.output``: ``tsv``, ``png``. ``snakemake.params.options``: ``ablations`` and
``grf`` (settings, ``physmotion.evaluation.force_plates.GRF_DEFAULTS`` keys).
"""

import logging
from typing import Any

from physmotion.evaluation.force_plates import compare_chunk
from physmotion.io.atomic import atomic_text
from physmotion.report.force_plates_plot import grf_figure
from physmotion.report.style import save_figure
from physmotion.workflow.stage import run_stage


def main(snakemake: Any, log: logging.Logger) -> None:
    opts = snakemake.params.options
    ablations = dict(zip(opts.get("ablations") or [], snakemake.input.ablations, strict=True))
    chunk = compare_chunk(
        snakemake.input.ingest,
        snakemake.input.kinfit,
        snakemake.input.physfit,
        ablations,
        opts.get("grf"),
    )
    for _, row in chunk.rows.iterrows():
        log.info(
            "%s: %d frames, vertical GRF RMSE left %.3f right %.3f total %.3f BW, peaks %.2f / "
            "%.2f BW, stance accuracy %.3f",
            row["method"],
            row["frames"],
            row["grf_rmse_left_bw"],
            row["grf_rmse_right_bw"],
            row["total_rmse_bw"],
            row["peak_left_bw"],
            row["peak_right_bw"],
            row["stance_accuracy"],
        )
    log.info("plate mass %.1f kg", chunk.plate_mass_kg)
    with atomic_text(snakemake.output.tsv) as f:
        chunk.rows.to_csv(f, sep="\t", index=False, float_format="%.5f")
    fig = grf_figure(chunk)
    try:
        save_figure(fig, snakemake.output.png)
    finally:
        fig.clear()


run_stage(snakemake, main)

"""export: physfit.h5 (+ ingest.h5 where the dataset has one) -> export/physfit.bvh,
export/contacts.csv, export/physfit.trc, export/physfit_grf.mot of one chunk.

``snakemake.input``: ``physfit``, optional ``ingest`` (a TRC source's frame for the OpenSim
files); ``snakemake.output``: ``bvh``, ``csv``, ``trc``, ``mot``; ``snakemake.params.options``:
the ``export`` config section (physmotion.report.export.ExportOptions).
"""

import logging
from typing import Any

from physmotion.report.export import chunk_export
from physmotion.workflow.stage import run_stage


def main(snakemake: Any, log: logging.Logger) -> None:
    info = chunk_export(
        snakemake.input.physfit,
        snakemake.output.bvh,
        snakemake.output.csv,
        snakemake.params.options,
        out_trc=snakemake.output.trc,
        out_mot=snakemake.output.mot,
        ingest=snakemake.input.get("ingest") or None,
    )
    frame = info["opensim_frame"]
    log.info("%d frames at %g fps -> %s, %s", info["frames"], info["fps"], info["bvh"], info["csv"])
    log.info(
        "OpenSim files in the %s frame (up %s, TRC in %s, ground shift %+.4f m, t0 %.4f s) -> "
        "%s, %s",
        frame.source,
        frame.up_axis,
        frame.units,
        frame.ground_shift_m,
        frame.start_time_s,
        info["trc"],
        info["mot"],
    )


run_stage(snakemake, main)

"""export: physfit.h5 -> export/physfit.bvh + export/contacts.csv of one chunk.

``snakemake.input``: ``physfit``; ``snakemake.output``: ``bvh``, ``csv``;
``snakemake.params.options``: the ``export`` config section (physmotion.export.ExportOptions).
"""

import logging
from typing import Any

from physmotion.export import chunk_export
from physmotion.workflow import run_stage


def main(snakemake: Any, log: logging.Logger) -> None:
    info = chunk_export(
        snakemake.input.physfit,
        snakemake.output.bvh,
        snakemake.output.csv,
        snakemake.params.options,
    )
    log.info("%d frames at %g fps -> %s, %s", info["frames"], info["fps"], info["bvh"], info["csv"])


run_stage(snakemake, main)

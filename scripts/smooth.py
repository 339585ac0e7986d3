"""smooth: ik.h5 -> smooth.h5 (paper section 3.2).

``snakemake.params.options``: the ``smooth`` config section, ``fps`` and the chunk's metadata
(dataset, subject, sequence, action, split, chunk), as ``workflow/rules/smooth.smk`` passes them.
"""

import logging
from typing import Any

from physmotion.fitting.smoothing import make_smooth_artifact
from physmotion.io.artifacts import METADATA_KEYS
from physmotion.workflow.stage import run_stage


def main(snakemake: Any, log: logging.Logger) -> None:
    opts = snakemake.params.options
    make_smooth_artifact(
        snakemake.input[0],
        snakemake.output[0],
        opts.get("smooth") or {},
        fps=opts.get("fps"),
        metadata={k: opts[k] for k in METADATA_KEYS if k in opts},
        log=log,
    )


run_stage(snakemake, main)

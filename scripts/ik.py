"""ik: keypoints.h5 -> ik.h5 (paper sections 3.1-3.2).

``snakemake.params.options``: the ``ik`` config section, ``fps`` and the chunk's metadata
(dataset, subject, sequence, action, split, chunk), as ``workflow/rules/ik.smk`` passes them.
"""

import logging
from typing import Any

from physmotion.body.ik import make_ik_artifact
from physmotion.io.artifacts import METADATA_KEYS
from physmotion.workflow.stage import run_stage


def main(snakemake: Any, log: logging.Logger) -> None:
    opts = snakemake.params.options
    make_ik_artifact(
        snakemake.input[0],
        snakemake.output[0],
        opts.get("ik") or {},
        fps=opts.get("fps"),
        metadata={k: opts[k] for k in METADATA_KEYS if k in opts},
        log=log,
    )


run_stage(snakemake, main)

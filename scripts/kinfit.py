"""kinfit: smooth.h5 + keypoints.h5 + shape_space.h5 + pose_prior.h5 -> kinfit.h5 (paper 3.3).

``snakemake.input``: ``smooth``, ``keypoints``, ``shape_space``, ``pose_prior`` (named, as
``workflow/rules/kinfit.smk`` lists them). ``snakemake.params.options``: the ``kinfit`` config
section, ``fps`` and the chunk's metadata (dataset, subject, sequence, action, split, chunk).
"""

import logging
from typing import Any

from physmotion.fitting.kinfit import make_kinfit_artifact
from physmotion.io.artifacts import METADATA_KEYS
from physmotion.workflow.stage import run_stage


def main(snakemake: Any, log: logging.Logger) -> None:
    opts = snakemake.params.options
    make_kinfit_artifact(
        snakemake.input.smooth,
        snakemake.input.keypoints,
        snakemake.input.shape_space,
        snakemake.input.pose_prior,
        snakemake.output[0],
        opts.get("kinfit") or {},
        fps=opts.get("fps"),
        metadata={k: opts[k] for k in METADATA_KEYS if k in opts},
        log=log,
    )


run_stage(snakemake, main)

"""pose_prior: ingest.h5 of the train sequences -> the GMM pose prior artifact.

An 8-component full-covariance Gaussian mixture over joint rotations as axis-angle
(physmotion/fitting/pose_prior.py; paper supplementary A, ``L_prior``; SPEC "Method constants"),
fitted by EM on the ground-truth local rotations of the ``train`` subjects.
``snakemake.input``: the train chunks' ``ingest.h5``; ``snakemake.output[0]``: the artifact;
``snakemake.params.options``: ``{"pose_prior": {...}}`` (keys: ``physmotion.fitting.pose_prior.
DEFAULT_CONFIG``) and optionally ``datasets`` (the datasets it was fitted on).
"""

import logging
from typing import Any

from physmotion.fitting.pose_prior import make_pose_prior_artifact
from physmotion.workflow.stage import run_stage


def main(snakemake: Any, log: logging.Logger) -> None:
    opts = snakemake.params.options
    make_pose_prior_artifact(
        list(snakemake.input),
        snakemake.output[0],
        opts.get("pose_prior") or {},
        log=log,
        fitted_on=list(opts.get("datasets") or []),
    )


run_stage(snakemake, main)

"""physfit: kinfit.h5 (or smooth.h5) + keypoints.h5 + priors -> physfit.h5 (paper 3.3.1).

``snakemake.input``: ``start`` (kinfit.h5, or smooth.h5 when ``physfit.init`` is ``smooth``),
``keypoints``, ``shape_space``, ``pose_prior``. ``snakemake.params.options``: the ``physfit``
and ``kinfit`` config sections, ``fps`` and the chunk's metadata.
"""

import logging
from typing import Any

from physmotion.fitting.physfit import make_physfit_artifact
from physmotion.io.artifacts import METADATA_KEYS
from physmotion.workflow.stage import run_stage


def main(snakemake: Any, log: logging.Logger) -> None:
    opts = snakemake.params.options
    make_physfit_artifact(
        snakemake.input.start,
        snakemake.input.keypoints,
        snakemake.input.shape_space,
        snakemake.input.pose_prior,
        snakemake.output[0],
        opts.get("physfit") or {},
        opts.get("kinfit") or {},
        fps=opts.get("fps"),
        metadata={k: opts[k] for k in METADATA_KEYS if k in opts},
        log=log,
    )


run_stage(snakemake, main)

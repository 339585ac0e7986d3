"""shape_space: ingest.h5 of the train sequences -> priors/shape_space.h5.

A symmetric linear shape space of bone lengths (physmotion/body/shape.py; SPEC "Skeleton and body";
the paper's SMPL ``beta``, section 3.3 and supplementary B). ``snakemake.params.options``: the
``shape_space`` config section, the datasets it was fitted on and ``fps``, as
``workflow/rules/shape_space.smk`` passes them.
"""

import logging
from typing import Any

from physmotion.body.shape import make_shape_space_artifact
from physmotion.body.skeleton import JOINT_NAMES
from physmotion.workflow.stage import run_stage


def main(snakemake: Any, log: logging.Logger) -> None:
    opts = snakemake.params.options
    cfg = opts["shape_space"]
    space = make_shape_space_artifact(
        list(snakemake.input), snakemake.output[0], cfg, opts["datasets"], float(opts["fps"])
    )
    log.info(
        "%d train sequences of %s -> %d distinct skeletons: %s",
        len(snakemake.input),
        ", ".join(opts["datasets"]),
        len(space.names),
        "; ".join(space.names),
    )
    if space.n_components < int(cfg["components"]):
        log.info(
            "%d components requested, %d supported by %d distinct skeletons (size + rank of "
            "the size-normalised residuals)",
            int(cfg["components"]),
            space.n_components,
            len(space.names),
        )
    for name, std, row in zip(space.component_names(), space.prior_std, space.basis, strict=True):
        top = sorted(range(len(row)), key=lambda b: -abs(row[b]))[:4]
        log.info(
            "component %s: prior std %.4f; largest entries (bone: log-length) %s",
            name,
            std,
            ", ".join(f"{JOINT_NAMES[b + 1]}: {row[b]:+.3f}" for b in top),
        )
    log.info("mean body bone lengths sum %.3f m -> %s", space.mean.sum(), snakemake.output[0])


run_stage(snakemake, main)

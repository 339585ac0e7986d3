"""keypoints: ingest.h5 -> keypoints.h5 (paper section 3.1; backend ``simulated``).

``snakemake.params.options``: the ``keypoints`` config section, ``fps`` and the chunk's
metadata (dataset, subject, sequence, action, split, chunk), as
``workflow/rules/keypoints.smk`` passes them.
"""

from physmotion.detections import make_keypoints_artifact
from physmotion.io.artifacts import METADATA_KEYS
from physmotion.workflow import run_stage


def main(snakemake, log):
    opts = snakemake.params.options
    make_keypoints_artifact(
        snakemake.input[0],
        snakemake.output[0],
        opts.get("keypoints") or {},
        fps=opts.get("fps"),
        metadata={k: opts[k] for k in METADATA_KEYS if k in opts},
        log=log,
    )


run_stage(snakemake, main)

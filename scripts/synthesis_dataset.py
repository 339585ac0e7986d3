"""synthesis_dataset: one training source's window dataset (SPEC stage ``dataset``).

``snakemake.input``: the source's artifact of every train chunk and the ``ingest.h5`` of every
val chunk; ``snakemake.output[0]``: ``synthesis/{source}/dataset.h5``;
``snakemake.params.options``: ``source``, ``entries`` (the chunk entries, as
``physmotion.synthesis.windows.dataset_entries`` gives them), ``history``, ``future``,
``train_stride``, ``val_stride``, ``fps``.
"""

import logging
from typing import Any

from physmotion.synthesis.windows import ChunkEntry, build_dataset
from physmotion.workflow.stage import run_stage


def main(snakemake: Any, log: logging.Logger) -> None:
    opts = snakemake.params.options
    entries = [ChunkEntry(**e) for e in opts["entries"]]
    table = build_dataset(
        entries,
        opts["source"],
        snakemake.output[0],
        history=opts["history"],
        future=opts["future"],
        train_stride=opts["train_stride"],
        val_stride=opts["val_stride"],
        fps=opts["fps"],
        log=log,
    )
    for split in ("train", "val"):
        rows = table[table["split"] == split]
        log.info("%s: %d chunks, %d windows", split, len(rows), rows["windows"].sum())


run_stage(snakemake, main)

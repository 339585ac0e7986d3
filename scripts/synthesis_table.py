"""synthesis_table: the Table 5 analogue from every source's and seed's ``metrics.tsv``.

``snakemake.input``: ``metrics`` (the ``metrics.tsv`` of every source and seed), ``dataset``
(a ``dataset.h5``: its ground-truth val windows give the zero-velocity baseline);
``snakemake.output``: ``tsv``, ``md`` and ``html`` (the report's page);
``snakemake.params.options``: ``datasets``, ``fps``, ``history``, ``future``, ``samples``,
``threshold``.
"""

import logging
from typing import Any

import pandas as pd

from physmotion.io.atomic import atomic_text
from physmotion.io.tables import markdown_tables_html
from physmotion.synthesis.metrics import zero_velocity_metrics
from physmotion.synthesis.tables import BASELINE, synthesis_table
from physmotion.synthesis.windows import read_dataset
from physmotion.workflow.stage import run_stage


def main(snakemake: Any, log: logging.Logger) -> None:
    opts = snakemake.params.options
    per_run = pd.concat([pd.read_csv(p, sep="\t") for p in snakemake.input.metrics])
    results = per_run.to_dict("records")
    data = read_dataset(snakemake.input.dataset)
    baseline = zero_velocity_metrics(data.val.windows, data.future, opts["threshold"])
    results.append({"source": "", "method": BASELINE, "seed": 0, **baseline})
    dataset = ", ".join(opts["datasets"])
    table, markdown = synthesis_table(
        results,
        dataset=dataset,
        fps=opts["fps"],
        history=opts["history"],
        future=opts["future"],
        samples=opts["samples"],
        threshold=opts["threshold"],
    )
    with atomic_text(snakemake.output.tsv) as f:
        table.to_csv(f, sep="\t", index=False, float_format="%.6f")
    with atomic_text(snakemake.output.md) as f:
        f.write(markdown)
    with atomic_text(snakemake.output.html) as f:
        f.write(markdown_tables_html(markdown, f"physmotion motion synthesis: {dataset}"))
    log.info("%d results -> %s\n%s", len(results), snakemake.output.md, markdown)


run_stage(snakemake, main)

"""estimation_tables: per-dataset tables of the estimation and plausibility metrics."""

import pandas as pd

from physmotion.evaluation import markdown_tables, summarize
from physmotion.io.atomic import atomic_text
from physmotion.workflow import run_stage


def main(snakemake, log):
    opts = snakemake.params.options
    per_chunk = pd.concat([pd.read_csv(p, sep="\t") for p in snakemake.input], ignore_index=True)
    summary = summarize(per_chunk)
    with atomic_text(snakemake.output.chunks) as f:
        per_chunk.to_csv(f, sep="\t", index=False, float_format="%.4f")
    with atomic_text(snakemake.output.tsv) as f:
        summary.to_csv(f, sep="\t", index=False, float_format="%.4f")
    with atomic_text(snakemake.output.md) as f:
        f.write(markdown_tables(summary, opts["dataset"], opts["fps"], opts.get("evaluate")))
    log.info("%d chunk rows -> %s", len(per_chunk), snakemake.output.md)


run_stage(snakemake, main)

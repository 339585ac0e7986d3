"""grf_table: every grf.tsv of a dataset -> tables/grf.{tsv,md}: per split and method, pooled
over the chunks (physmotion.evaluation.force_plates.summarize_chunks). Rule ``grf_report_table``
turns the Markdown
into the report's HTML page."""

import logging
from typing import Any

import pandas as pd

from physmotion.evaluation.force_plates import grf_markdown, summarize_chunks
from physmotion.io.atomic import atomic_text
from physmotion.workflow.stage import run_stage


def main(snakemake: Any, log: logging.Logger) -> None:
    opts = snakemake.params.options
    per_chunk = pd.concat([pd.read_csv(p, sep="\t") for p in snakemake.input], ignore_index=True)
    summary = summarize_chunks(per_chunk)
    text = grf_markdown(summary, opts["dataset"], opts["fps"], opts.get("grf"))
    with atomic_text(snakemake.output.tsv) as f:
        summary.to_csv(f, sep="\t", index=False, float_format="%.4f")
    with atomic_text(snakemake.output.md) as f:
        f.write(text)
    log.info("%d chunk rows -> %s", len(per_chunk), snakemake.output.md)


run_stage(snakemake, main)

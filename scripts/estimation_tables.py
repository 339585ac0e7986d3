"""estimation_tables: per-dataset tables of the estimation and plausibility metrics."""

import pandas as pd

from physmotion.errors import InputError
from physmotion.evaluation.estimation import markdown_tables, missing_stage_rows, summarize
from physmotion.evaluation.rates import evaluation_rates
from physmotion.io.atomic import atomic_text
from physmotion.workflow.stage import run_stage


def main(snakemake, log):
    opts = snakemake.params.options
    per_chunk = pd.concat([pd.read_csv(p, sep="\t") for p in snakemake.input], ignore_index=True)
    evaluate = opts.get("evaluate") or {}
    rates = [rate for rate, _ in evaluation_rates(opts["fps"], evaluate.get("extra_fps"))]
    missing = missing_stage_rows(per_chunk, opts.get("stages") or [], rates)
    if missing and not evaluate.get("allow_missing_stages", False):
        raise InputError(
            f"dataset {opts['dataset']}: {len(missing)} stage row(s) missing from the chunks' "
            f"metrics.tsv ({'; '.join(missing[:10])}); re-run their evaluate jobs, or set "
            "evaluate.allow_missing_stages: true to list them as missing"
        )
    summary = summarize(per_chunk)
    with atomic_text(snakemake.output.chunks) as f:
        per_chunk.to_csv(f, sep="\t", index=False, float_format="%.4f")
    with atomic_text(snakemake.output.tsv) as f:
        summary.to_csv(f, sep="\t", index=False, float_format="%.4f")
    with atomic_text(snakemake.output.md) as f:
        f.write(markdown_tables(summary, opts["dataset"], opts["fps"], evaluate))
        if missing:
            f.write("\n## Missing\n\nThese chunks lack a stage (means above exclude them):\n\n")
            f.write("".join(f"- {m}\n" for m in missing))
            log.warning("%d missing stage rows: %s", len(missing), "; ".join(missing))
    log.info("%d chunk rows -> %s", len(per_chunk), snakemake.output.md)


run_stage(snakemake, main)

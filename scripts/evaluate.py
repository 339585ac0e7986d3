"""evaluate: estimation metrics of every motion-bearing stage of one chunk (metrics.tsv)."""

from physmotion.evaluation import evaluate_chunk
from physmotion.io.atomic import atomic_text
from physmotion.workflow import run_stage


def main(snakemake, log):
    opts = snakemake.params.options
    stages = dict(zip(opts["stages"], snakemake.input.stages, strict=True))
    table = evaluate_chunk(snakemake.input.gt, stages)
    for _, row in table.iterrows():
        log.info(
            "%s: MPJPE %.1f mm, root %.1f mm, e_smooth %.2f mm",
            row["stage"],
            row["mpjpe_mm"],
            row["root_err_mm"],
            row["e_smooth_mm"],
        )
    with atomic_text(snakemake.output[0]) as f:
        table.to_csv(f, sep="\t", index=False, float_format="%.4f")


run_stage(snakemake, main)

"""evaluate: estimation and plausibility metrics of every motion-bearing stage of one chunk."""

from physmotion.evaluation import evaluate_chunk
from physmotion.io.atomic import atomic_text
from physmotion.workflow import run_stage


def main(snakemake, log):
    opts = snakemake.params.options
    stages = dict(zip(opts["stages"], snakemake.input.stages, strict=True))
    gt = snakemake.input.gt or None  # none: a dataset without ground truth
    table = evaluate_chunk(gt, stages, opts.get("evaluate"))
    for _, row in table.iterrows():  # the gt row has no estimation metrics (nan)
        log.info(
            "%s at %g fps: MPJPE %.1f mm, root %.1f mm, e_smooth %.2f mm; root residual %.3f "
            "N/kg (%s forces), penetration %.1f mm, foot skate %.2f mm/frame",
            row["stage"],
            row["fps"],
            row["mpjpe_mm"],
            row["root_err_mm"],
            row["e_smooth_mm"],
            row["root_residual_N_per_kg"],
            row["residual_forces"],
            row["penetration_mm"],
            row["foot_skate_mm"],
        )
    with atomic_text(snakemake.output[0]) as f:
        table.to_csv(f, sep="\t", index=False, float_format="%.4f")


run_stage(snakemake, main)

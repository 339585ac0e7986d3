"""evaluate: estimation and plausibility metrics of every motion-bearing stage of one chunk."""

from physmotion.evaluation.estimation import evaluate_chunk
from physmotion.io.artifacts import Artifact
from physmotion.io.atomic import atomic_text
from physmotion.workflow.stage import run_stage


def main(snakemake, log):
    opts = snakemake.params.options
    stages = dict(zip(opts["stages"], snakemake.input.stages, strict=True))
    gt = snakemake.input.gt or None  # none: a dataset without ground truth
    # detections whose camera was estimated from the floor: the fits' world frame is not the
    # ground truth's, so their joints are aligned on the floor before the estimation metrics
    camera_source = Artifact(snakemake.input.keypoints).attrs.get("camera_source", "")
    align = bool(gt) and camera_source == "estimated"
    if align:
        log.warning(
            "%s: the camera was estimated from the floor (no R, t in the detections): each "
            "stage is turned about z and shifted on the floor onto the ground truth before "
            "its estimation metrics (column aligned)",
            snakemake.input.keypoints,
        )
    table = evaluate_chunk(gt, stages, opts.get("evaluate"), align=align)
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

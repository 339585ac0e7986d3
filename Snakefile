# physmotion: physically plausible human motion from video (Xie et al., ICCV 2021, rebuilt).
# Stages: ingest -> keypoints -> ik -> smooth -> kinfit -> physfit -> evaluate -> report, and
# synthesis (dataset -> dlow_train -> synthesis_evaluate -> synthesis_table);
# fitted resources: shape_space (train subjects' skeletons), pose_prior (their rotations).
import os

configfile: os.path.join(workflow.basedir, "config.yaml")


report: "workflow/report/workflow.rst"


include: "workflow/rules/common.smk"
include: "workflow/rules/ingest.smk"
include: "workflow/rules/keypoints.smk"
include: "workflow/rules/ik.smk"
include: "workflow/rules/smooth.smk"
include: "workflow/rules/shape_space.smk"
include: "workflow/rules/pose_prior.smk"
include: "workflow/rules/kinfit.smk"  # after shape_space and pose_prior (their paths)
include: "workflow/rules/physfit.smk"
include: "workflow/rules/evaluate.smk"  # after physfit (its ablations)
include: "workflow/rules/report.smk"
include: "workflow/rules/grf.smk"  # after evaluate and report (chunk_labels)
include: "workflow/rules/synthesis.smk"  # after evaluate (its motion stages)
include: "workflow/rules/video.smk"


# On a cluster (docs/cluster.md "Jobs"): every grouped job takes one group slot and a group
# job has one (profiles/slurm: resources group_slots=1), so the stages of one group job run
# one after the other on one core instead of asking for a core each; "local": counted per
# group job, not across the jobs in flight.
resource_scopes:
    group_slots="local",


# ... and these few-second aggregations run on the submitting host.
localrules:
    shape_space,
    estimation_tables,
    report_tables,
    grf_table,
    grf_report_table,
    synthesis_table,
    video_reference_table,


rule all:
    default_target: True
    input:
        all_chunk_outputs("smooth.h5"),
        all_chunk_outputs("kinfit.h5"),
        all_chunk_outputs("physfit.h5"),
        [p for a in ABLATIONS for p in all_chunk_outputs(f"{a}.h5")],
        all_chunk_outputs("metrics.tsv"),
        all_dataset_tables(),
        all_chunk_plots(),
        all_report_tables(),
        all_grf_outputs(),
        all_chunk_renders(),
        all_chunk_exports(),
        all_synthesis_outputs(),
        all_reference_tables(),
        SHAPE_SPACE,
        POSE_PRIOR,

# The GMM pose prior over joint rotations, fitted on the train subjects' ground truth.
POSE_PRIOR_DATASETS = prior_datasets("pose_prior")
POSE_PRIOR = R + "/priors/pose_prior.h5"
# its EM's cost scales with the train frames (cluster resources, docs/cluster.md)
POSE_PRIOR_FRAMES = int(
    CHUNKS[CHUNKS["dataset"].isin(POSE_PRIOR_DATASETS) & (CHUNKS["split"] == "train")]
    .eval("stop - start")
    .sum()
)


rule pose_prior:
    """8-component full-covariance Gaussian mixture over axis-angle joint rotations (EM)."""
    input:
        train_ingest_inputs(POSE_PRIOR_DATASETS, "pose_prior"),
    output:
        POSE_PRIOR,
    log:
        R + "/logs/priors/pose_prior.log",
    benchmark:
        R + "/benchmarks/priors/pose_prior.tsv"
    params:
        options={
            "pose_prior": {k: v for k, v in config["pose_prior"].items() if k != "datasets"},
            "datasets": POSE_PRIOR_DATASETS,
        },
    resources:
        **job_resources("pose_prior", frames=POSE_PRIOR_FRAMES),
    threads: 1
    script:
        "../../scripts/pose_prior.py"

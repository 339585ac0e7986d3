# The shape space of bone lengths, fitted on the train subjects (SPEC "Skeleton and body").
SHAPE_SPACE_DATASETS = prior_datasets("shape_space")
SHAPE_SPACE_INPUTS = train_ingest_inputs(SHAPE_SPACE_DATASETS, "shape_space", first_chunk_only=True)
SHAPE_SPACE = R + "/priors/shape_space.h5"


rule shape_space:
    """Mean bone lengths + symmetric principal directions (log space) of the distinct train skeletons."""
    input:
        SHAPE_SPACE_INPUTS,
    output:
        SHAPE_SPACE,
    log:
        R + "/logs/priors/shape_space.log",
    benchmark:
        R + "/benchmarks/priors/shape_space.tsv"
    params:
        options={"shape_space": config["shape_space"], "datasets": SHAPE_SPACE_DATASETS, "fps": config["fps"]},
    resources:
        **job_resources("shape_space"),
    threads: 1
    script:
        "../../scripts/shape_space.py"

# Motion-bearing stages scored against the ingested ground truth; later stages append theirs.
# Nothing downstream names a stage: one with `contact/forces` gets the force checks, one without
# gets the residual with the best non-negative forces (physmotion.evaluation.estimation).
EVALUATED_STAGES = ["ik", "smooth", "kinfit", "physfit", *ABLATIONS]


rule evaluate:
    """Estimation metrics of every motion-bearing stage of one chunk against ground truth, and
    the physical plausibility of each stage and of the ground truth (row `gt`), at the working
    fps and at every rate of evaluate.extra_fps (25 fps: every 2nd frame; column `fps`)."""
    input:
        # no ground truth (video, detections): plausibility metrics only
        gt=lambda wc: CHUNK_DIR.format(**wc) + "/ingest.h5" if has_ground_truth(wc.dataset) else [],
        stages=expand(CHUNK_DIR + "/{stage}.h5", stage=EVALUATED_STAGES, allow_missing=True),
        # its camera_source: detections without R, t are scored after a floor alignment
        keypoints=CHUNK_DIR + "/keypoints.h5",
    output:
        CHUNK_DIR + "/metrics.tsv",
    log:
        LOG_DIR + "/evaluate.log",
    benchmark:
        BENCH_DIR + "/evaluate.tsv"
    params:
        options=lambda wc: {**chunk_meta(wc), "stages": EVALUATED_STAGES, "evaluate": config["evaluate"]},
    group: "physfit"
    resources:
        **chunk_resources("evaluate"),
        group_slots=1,
    threads: 1
    script:
        "../../scripts/evaluate.py"


rule estimation_tables:
    """Per-dataset tables: every metric per stage, per split, action and fps, frame-weighted;
    the physics plausibility tables after the estimation ones."""
    input:
        dataset_chunk_outputs("metrics.tsv"),
    output:
        tsv=R + "/{dataset}/tables/estimation.tsv",
        md=R + "/{dataset}/tables/estimation.md",
        chunks=R + "/{dataset}/tables/estimation_by_chunk.tsv",
    log:
        R + "/logs/{dataset}/estimation_tables.log",
    benchmark:
        R + "/benchmarks/{dataset}/estimation_tables.tsv"
    params:
        options=lambda wc: {
            "dataset": wc.dataset,
            "fps": config["fps"],
            "evaluate": config["evaluate"],
            "stages": EVALUATED_STAGES,
        },
    resources:
        **job_resources("estimation_tables"),
    threads: 1
    script:
        "../../scripts/estimation_tables.py"

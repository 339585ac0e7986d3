rule keypoints:
    """Per-frame 2D + 3D keypoints with confidences (backend `simulated`: a virtual camera and a
    monocular-detector noise model applied to the ground truth)."""
    input:
        CHUNK_DIR + "/ingest.h5",
    output:
        CHUNK_DIR + "/keypoints.h5",
    log:
        LOG_DIR + "/keypoints.log",
    benchmark:
        BENCH_DIR + "/keypoints.tsv"
    params:
        options=lambda wc: {**chunk_meta(wc), "keypoints": config["keypoints"], "fps": config["fps"]},
    threads: 1
    script:
        "../../scripts/keypoints.py"

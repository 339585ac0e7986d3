rule ik:
    """Analytical swing-twist inverse kinematics from 3D keypoints; root translation from 2D + 3D."""
    input:
        CHUNK_DIR + "/keypoints.h5",
    output:
        CHUNK_DIR + "/ik.h5",
    log:
        LOG_DIR + "/ik.log",
    benchmark:
        BENCH_DIR + "/ik.tsv"
    params:
        options=lambda wc: {**chunk_meta(wc), "ik": config["ik"], "fps": config["fps"]},
    group: "prep"
    resources:
        **chunk_resources("ik"),
        group_slots=1,
    threads: 1
    script:
        "../../scripts/ik.py"

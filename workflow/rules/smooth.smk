rule smooth:
    """Butterworth low-pass of rotations and root position; root yaw as accumulated deltas."""
    input:
        CHUNK_DIR + "/ik.h5",
    output:
        CHUNK_DIR + "/smooth.h5",
    log:
        LOG_DIR + "/smooth.log",
    benchmark:
        BENCH_DIR + "/smooth.tsv"
    params:
        options=lambda wc: {**chunk_meta(wc), "smooth": config["smooth"], "fps": config["fps"]},
    group: "prep"
    resources:
        **chunk_resources("smooth"),
        group_slots=1,
    threads: 1
    script:
        "../../scripts/smooth.py"

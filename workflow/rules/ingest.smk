rule ingest:
    """Parse one motion-capture file (BVH, a Human3.6M take, an OpenSim TRC: docs/datasets.md),
    retarget to the canonical skeleton, resample, cut a chunk; with the sequence's measured
    ground reactions (a .mot) where the sheet names one."""
    input:
        motion=lambda wc: chunk_row(wc)["path"],
        # measured ground reactions (sheet column `forces`), if any
        forces=lambda wc: chunk_row(wc)["forces"] or [],
    output:
        CHUNK_DIR + "/ingest.h5",
    log:
        LOG_DIR + "/ingest.log",
    benchmark:
        BENCH_DIR + "/ingest.tsv"
    params:
        options=lambda wc: {
            **chunk_meta(wc),
            "skeleton_options": chunk_row(wc)["skeleton_options"],
            "ingest": config["ingest"],
            "fps": config["fps"],
            "ground_offset_m": chunk_row(wc)["ground_offset_m"],
            "chunk_start": int(chunk_row(wc)["start"]),
            "chunk_stop": int(chunk_row(wc)["stop"]),
            "min_frames": config["min_frames"],
        },
    group: "prep"
    resources:
        **chunk_resources("ingest"),
        group_slots=1,
    threads: 1
    script:
        "../../scripts/ingest.py"

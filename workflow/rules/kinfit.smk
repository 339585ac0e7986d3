rule kinfit:
    """Kinematic fit: spline offsets, shape and detector scale by L-BFGS against the 2D/3D
    detections with the pose prior and smoothness (paper 3.3 without the physics loss)."""
    input:
        smooth=CHUNK_DIR + "/smooth.h5",
        keypoints=CHUNK_DIR + "/keypoints.h5",
        shape_space=SHAPE_SPACE,
        pose_prior=POSE_PRIOR,
    output:
        CHUNK_DIR + "/kinfit.h5",
    log:
        LOG_DIR + "/kinfit.log",
    benchmark:
        BENCH_DIR + "/kinfit.tsv"
    params:
        options=lambda wc: {**chunk_meta(wc), "kinfit": config["kinfit"], "fps": config["fps"]},
    resources:
        **chunk_resources("kinfit"),
    threads: 1
    script:
        "../../scripts/kinfit.py"

rule physfit:
    """Physics fit: the kinematic fit's motion refined with the inverse-dynamics residual on the
    root, soft contacts and contact forces as splines (paper 3.3.1, eq. 1-6), L-BFGS from a
    fresh memory. With physfit.init = smooth it starts from the smoothed motion (ablation)."""
    input:
        start=CHUNK_DIR + ("/smooth.h5" if config["physfit"].get("init", "kinfit") == "smooth" else "/kinfit.h5"),
        keypoints=CHUNK_DIR + "/keypoints.h5",
        shape_space=SHAPE_SPACE,
        pose_prior=POSE_PRIOR,
    output:
        CHUNK_DIR + "/physfit.h5",
    log:
        LOG_DIR + "/physfit.log",
    benchmark:
        BENCH_DIR + "/physfit.tsv"
    params:
        options=lambda wc: {
            **chunk_meta(wc),
            "physfit": config["physfit"],
            "kinfit": config["kinfit"],
            "fps": config["fps"],
        },
    threads: 1
    script:
        "../../scripts/physfit.py"

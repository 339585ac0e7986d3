PHYSFIT_START = "/smooth.h5" if config["physfit"].get("init", "kinfit") == "smooth" else "/kinfit.h5"
ABLATIONS = list(config.get("ablations", []))


rule physfit:
    """Physics fit: the kinematic fit's motion refined with the inverse-dynamics residual on the
    root, soft contacts and contact forces as splines (paper 3.3.1, eq. 1-6), L-BFGS from a
    fresh memory. With physfit.init = smooth it starts from the smoothed motion (ablation)."""
    input:
        start=CHUNK_DIR + PHYSFIT_START,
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
    group: "physfit"
    resources:
        **chunk_resources("physfit"),
        group_slots=1,
    threads: 1
    script:
        "../../scripts/physfit.py"


rule physfit_no_dynamics:
    """Ablation: the physics fit with w_dynamics = 0 (only the ground-contact terms act), to
    show how much of the physics fit's gain is the dynamics term."""
    input:
        start=CHUNK_DIR + PHYSFIT_START,
        keypoints=CHUNK_DIR + "/keypoints.h5",
        shape_space=SHAPE_SPACE,
        pose_prior=POSE_PRIOR,
    output:
        CHUNK_DIR + "/physfit_no_dynamics.h5",
    log:
        LOG_DIR + "/physfit_no_dynamics.log",
    benchmark:
        BENCH_DIR + "/physfit_no_dynamics.tsv"
    params:
        options=lambda wc: {
            **chunk_meta(wc),
            "physfit": {
                **config["physfit"],
                "weights": {**config["physfit"].get("weights", {}), "w_dynamics": 0.0},
            },
            "kinfit": config["kinfit"],
            "fps": config["fps"],
        },
    resources:
        **chunk_resources("physfit_no_dynamics"),
    threads: 1
    script:
        "../../scripts/physfit.py"

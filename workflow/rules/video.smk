# The multi-view reference of a video dataset (docs/video.md "Reference"): where a dataset
# names `reference_views` (sheet sequences of one subject, filmed at the same time by
# calibrated cameras), BlazePose on every view is triangulated with the calibration, and every
# monocular fit of those views is scored against it.


def reference_datasets():
    return [
        d for d, ds in fitted_datasets(config).items()
        if ds["format"] == "video" and ds.get("reference_views")
    ]


def reference_rows(wc):
    views = config["datasets"][wc.dataset]["reference_views"]
    rows = CHUNKS[(CHUNKS["dataset"] == wc.dataset) & (CHUNKS["subject"] == wc.subject)]
    rows = rows[rows["chunk"] == "c00"].set_index("sequence")
    missing = [v for v in views if v not in rows.index]
    if missing:
        sys.exit(
            f"physmotion: config: datasets.{wc.dataset}.reference_views names {', '.join(missing)}, "
            f"not a sequence of subject {wc.subject} in the sheet"
        )
    return rows.loc[views]


rule video_reference:
    """Triangulated BlazePose of the reference views of one subject (reference.h5) and its
    summary (per view: reprojection error, flipped frames, the monocular floor estimate)."""
    input:
        videos=lambda wc: list(reference_rows(wc)["path"]),
        calibration=lambda wc: config["datasets"][wc.dataset]["calibration"],
    output:
        h5=R + "/{dataset}/{subject}/reference/reference.h5",
        summary=R + "/{dataset}/{subject}/reference/summary.json",
    log:
        R + "/logs/{dataset}/{subject}/reference.log",
    benchmark:
        R + "/benchmarks/{dataset}/{subject}/reference.tsv"
    params:
        tables=lambda wc: " ".join(reference_rows(wc)["camera"]),
        views=lambda wc: " ".join(reference_rows(wc).index),
        # this Python and the workflow's own script, whatever the working directory
        python=sys.executable,
        script=os.path.join(workflow.basedir, "scripts", "video_reference.py"),
    resources:
        **job_resources("video_reference"),
    threads: 1
    shell:
        "{params.python:q} {params.script:q} --videos {input.videos:q} --calibration {input.calibration:q}"
        " --tables {params.tables} --views {params.views} --output {output.h5:q}"
        " --summary {output.summary:q} > {log:q} 2>&1"


def reference_table_inputs(wc):
    rows = CHUNKS[(CHUNKS["dataset"] == wc.dataset) & CHUNKS["fit"]]
    subjects = sorted(set(rows["subject"]))
    chunks = [
        f"{R}/{wc.dataset}/{s}/{q}/{c}"
        for s, q, c in rows[["subject", "sequence", "chunk"]].itertuples(index=False)
    ]
    return {
        "references": [f"{R}/{wc.dataset}/{s}/reference/reference.h5" for s in subjects],
        "chunks": [f"{c}/{stage}.h5" for c in chunks for stage in ("keypoints", *REFERENCE_STAGES)],
    }


REFERENCE_STAGES = ["ik", "smooth", "kinfit", "physfit"]


rule video_reference_table:
    """Every monocular fit of the reference views against the triangulation: MPJPE, root error,
    sole height during the reference's stance, and the flip detector against the flips the
    triangulation labels."""
    input:
        unpack(reference_table_inputs),
    output:
        md=R + "/{dataset}/tables/reference.md",
        tsv=R + "/{dataset}/tables/reference.tsv",
    log:
        R + "/logs/{dataset}/reference_table.log",
    params:
        options=lambda wc: {
            "dataset": wc.dataset,
            "stages": REFERENCE_STAGES,
            "views": config["datasets"][wc.dataset]["reference_views"],
        },
    resources:
        **job_resources("video_reference_table"),
    threads: 1
    script:
        "../../scripts/video_reference_table.py"


def all_reference_tables():
    return [f"{R}/{d}/tables/reference.md" for d in reference_datasets()]

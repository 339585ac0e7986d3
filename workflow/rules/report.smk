# Per-chunk plots and the report's tables (docs/report.md). After the workflow has run,
# `snakemake --report report.html` embeds every output wrapped in report(): one category per
# plot (a subcategory per dataset, one row per chunk), the tables, each with its caption from
# workflow/report/*.rst.
PLOTS = {  # output name -> report category (physmotion.report.plots.PLOT_NAMES, in that order; no
    # colon in a category: the report turns each into an rst link target, and captions may link
    # to it as `Contact forces`_)
    "contact_forces": "Contact forces",
    "foot_heights": "Foot heights",
    "root_trajectory": "Root trajectory",
    "jitter": "Per-joint jitter",
    "losses": "Fit losses",
}


def chunk_labels(wc):
    row = chunk_row(wc)
    return {
        "subject": wc.subject,
        "sequence": wc.sequence,
        "chunk": wc.chunk,
        "action": str(row["action"]),
        "split": str(row["split"]),
    }


def plot_output(name):
    return report(
        CHUNK_DIR + f"/plots/{name}.png",
        caption=f"../report/{name}.rst",
        category=PLOTS[name],
        subcategory="dataset {dataset}",
        labels=chunk_labels,
    )


rule plots:
    """Diagnostic plots of one chunk: contact forces per foot with the GT contact phases, foot
    heights, root trajectory from above, per-joint jitter, loss curves of the fits."""
    input:
        unpack(lambda wc: {"ingest": CHUNK_DIR.format(**wc) + "/ingest.h5"} if has_ground_truth(wc.dataset) else {}),
        smooth=CHUNK_DIR + "/smooth.h5",
        kinfit=CHUNK_DIR + "/kinfit.h5",
        physfit=CHUNK_DIR + "/physfit.h5",
    output:
        contact_forces=plot_output("contact_forces"),
        foot_heights=plot_output("foot_heights"),
        root_trajectory=plot_output("root_trajectory"),
        jitter=plot_output("jitter"),
        losses=plot_output("losses"),
    log:
        LOG_DIR + "/plots.log",
    benchmark:
        BENCH_DIR + "/plots.tsv"
    params:
        # only the contact-label thresholds: another evaluate key must not rerun the plots
        options=lambda wc: {
            **chunk_meta(wc),
            "evaluate": {k: v for k, v in config["evaluate"].items() if k.startswith("contact_")},
        },
    group: "physfit"
    resources:
        **chunk_resources("plots"),
        group_slots=1,
    threads: 1
    script:
        "../../scripts/plots.py"


rule report_tables:
    """The per-dataset tables (tables/estimation.md) as one HTML page for the report, which
    shows HTML inline (Markdown and TSV only as downloads)."""
    input:
        R + "/{dataset}/tables/estimation.md",
    output:
        report(
            R + "/{dataset}/tables/estimation.html",
            caption="../report/estimation_tables.rst",
            category="Tables",
            subcategory="dataset {dataset}",
            labels={"dataset": "{dataset}", "table": "estimation and physics plausibility"},
        ),
    log:
        R + "/logs/{dataset}/report_tables.log",
    benchmark:
        R + "/benchmarks/{dataset}/report_tables.tsv"
    params:
        options=lambda wc: {"dataset": wc.dataset, "fps": config["fps"]},
    resources:
        **job_resources("report_tables"),
    threads: 1
    script:
        "../../scripts/report_tables.py"


def all_chunk_plots():
    return [p for name in PLOTS for p in all_chunk_outputs(f"plots/{name}.png")]


def all_report_tables():
    return [f"{R}/{d}/tables/estimation.html" for d in fitted_datasets(config)]


rule grf_report_table:
    """The ground-reaction-force table (tables/grf.md, rule grf_table in grf.smk) as an HTML
    page for the report."""
    input:
        R + "/{dataset}/tables/grf.md",
    output:
        report(
            R + "/{dataset}/tables/grf.html",
            caption="../report/grf_table.rst",
            category="Tables",
            subcategory="dataset {dataset}",
            labels={"dataset": "{dataset}", "table": "ground reaction forces"},
        ),
    log:
        R + "/logs/{dataset}/grf_report_table.log",
    benchmark:
        R + "/benchmarks/{dataset}/grf_report_table.tsv"
    params:
        options=lambda wc: {"dataset": wc.dataset, "fps": config["fps"]},
    resources:
        **job_resources("grf_report_table"),
    threads: 1
    script:
        "../../scripts/report_tables.py"


# Renders and exports per chunk (docs/report.md "Renders", "Export"); each has an `enabled`
# switch in its config section that takes it out of `rule all`.
def render_config():
    return config.get("render", {})


def export_config():
    return config.get("export", {})


rule render:
    """An H.264 MP4 of one chunk (front and side views of GT / kinfit / physfit with the contact
    forces, the physics fit and its forces reprojected over the 2D detections, and over the
    video frames for video chunks) and its report page."""
    input:
        unpack(lambda wc: {"ingest": CHUNK_DIR.format(**wc) + "/ingest.h5"} if has_ground_truth(wc.dataset) else {}),
        kinfit=CHUNK_DIR + "/kinfit.h5",
        physfit=CHUNK_DIR + "/physfit.h5",
        keypoints=CHUNK_DIR + "/keypoints.h5",
    output:
        mp4=CHUNK_DIR + "/render.mp4",
        html=report(
            CHUNK_DIR + "/render.html",
            caption="../report/render.rst",
            category="Renders",
            subcategory="dataset {dataset}",
            labels=chunk_labels,
        ),
    log:
        LOG_DIR + "/render.log",
    benchmark:
        BENCH_DIR + "/render.tsv"
    params:
        options=lambda wc: render_config(),
    group: "physfit"
    resources:
        **chunk_resources("render"),
        group_slots=1,
    threads: 1
    script:
        "../../scripts/render.py"


rule export:
    """The physics fit of one chunk as a BVH (Y up, metres: opens in Blender with the default
    import settings), its contact forces and states as CSV, and for OpenSim its joints as a TRC
    and its per-foot ground reactions as a .mot (a TRC dataset's own frame; docs/forces.md)."""
    input:
        unpack(lambda wc: {"ingest": CHUNK_DIR.format(**wc) + "/ingest.h5"} if has_ground_truth(wc.dataset) else {}),
        physfit=CHUNK_DIR + "/physfit.h5",
    output:
        bvh=CHUNK_DIR + "/export/physfit.bvh",
        csv=CHUNK_DIR + "/export/contacts.csv",
        trc=CHUNK_DIR + "/export/physfit.trc",
        mot=CHUNK_DIR + "/export/physfit_grf.mot",
    log:
        LOG_DIR + "/export.log",
    benchmark:
        BENCH_DIR + "/export.tsv"
    params:
        options=lambda wc: export_config(),
    group: "physfit"
    resources:
        **chunk_resources("export"),
        group_slots=1,
    threads: 1
    script:
        "../../scripts/export.py"


def all_chunk_renders():
    if not render_config().get("enabled", True):
        return []
    return [p for name in ("render.mp4", "render.html") for p in all_chunk_outputs(name)]


def all_chunk_exports():
    if not export_config().get("enabled", True):
        return []
    names = ("physfit.bvh", "contacts.csv", "physfit.trc", "physfit_grf.mot")
    return [p for name in names for p in all_chunk_outputs(f"export/{name}")]

# Per-chunk plots and the report's tables (docs/report.md). After the workflow has run,
# `snakemake --report report.html` embeds every output wrapped in report(): one category per
# plot (a subcategory per dataset, one row per chunk), the tables, each with its caption from
# workflow/report/*.rst.
PLOTS = {  # output name -> report category (physmotion.plots.PLOT_NAMES, in that order; no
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
        ingest=CHUNK_DIR + "/ingest.h5",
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
        options=lambda wc: {**chunk_meta(wc), "evaluate": config["evaluate"]},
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
    threads: 1
    script:
        "../../scripts/report_tables.py"


def all_chunk_plots():
    return [p for name in PLOTS for p in all_chunk_outputs(f"plots/{name}.png")]


def all_report_tables():
    return [f"{R}/{d}/tables/estimation.html" for d in enabled_datasets(config)]

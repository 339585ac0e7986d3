# Estimated vs measured ground reaction forces (issue 11; docs/forces.md "Evaluation against
# force plates"), for the chunks whose sheet row names a force file (column `forces`; the
# ingest then writes the measured forces `grf/*` into ingest.h5). Included after report.smk
# (chunk_labels) and physfit.smk (ABLATIONS).


def grf_settings():
    """The comparison's settings (physmotion.evaluation.force_plates.GRF_DEFAULTS keys); absent: the defaults."""
    return config.get("grf") or {}


def force_chunk_rows(dataset=None):
    """The fitted chunks whose sequence has a force file (of one dataset, or of all)."""
    if "forces" not in CHUNKS:
        return CHUNKS.iloc[0:0]
    rows = CHUNKS[CHUNKS["fit"] & (CHUNKS["forces"].fillna("").astype(str) != "")]
    return rows if dataset is None else rows[rows["dataset"] == dataset]


def grf_chunk_outputs(name, dataset=None):
    return [
        f"{R}/{d}/{s}/{q}/{c}/{name}"
        for d, s, q, c in force_chunk_rows(dataset)[["dataset", "subject", "sequence", "chunk"]]
        .itertuples(index=False)
    ]


def grf_datasets():
    return sorted(set(force_chunk_rows()["dataset"]))


rule grf_compare:
    """Vertical ground reaction force per foot of the physics fit (and its ablations) and of
    the kinematic baselines (m (g + a_com) of the kinematic fit and of the ground truth, split
    between the feet in contact) against the force plates: RMSE in body weights, peaks, stance
    agreement, and the plot over time."""
    input:
        ingest=CHUNK_DIR + "/ingest.h5",
        kinfit=CHUNK_DIR + "/kinfit.h5",
        physfit=CHUNK_DIR + "/physfit.h5",
        ablations=expand(CHUNK_DIR + "/{stage}.h5", stage=ABLATIONS, allow_missing=True),
    output:
        tsv=CHUNK_DIR + "/grf.tsv",
        png=report(
            CHUNK_DIR + "/plots/grf.png",
            caption="../report/grf.rst",
            category="Ground reaction forces",
            subcategory="dataset {dataset}",
            labels=chunk_labels,
        ),
    log:
        LOG_DIR + "/grf_compare.log",
    benchmark:
        BENCH_DIR + "/grf_compare.tsv"
    params:
        options=lambda wc: {"ablations": ABLATIONS, "grf": grf_settings()},
    group: "physfit"
    resources:
        **chunk_resources("grf_compare"),
        group_slots=1,
    threads: 1
    script:
        "../../scripts/grf_compare.py"


rule grf_table:
    """Per-dataset GRF table: every method per split, pooled over the chunks with forces."""
    input:
        lambda wc: grf_chunk_outputs("grf.tsv", wc.dataset),
    output:
        tsv=R + "/{dataset}/tables/grf.tsv",
        md=R + "/{dataset}/tables/grf.md",
    log:
        R + "/logs/{dataset}/grf_table.log",
    benchmark:
        R + "/benchmarks/{dataset}/grf_table.tsv"
    params:
        options=lambda wc: {"dataset": wc.dataset, "fps": config["fps"], "grf": grf_settings()},
    resources:
        **job_resources("grf_table"),
    threads: 1
    script:
        "../../scripts/grf_table.py"


def all_grf_outputs():
    """Per chunk with forces grf.tsv and plots/grf.png; per dataset with any, the table and
    its report page (rule grf_report_table, report.smk)."""
    chunks = [p for name in ("grf.tsv", "plots/grf.png") for p in grf_chunk_outputs(name)]
    tables = [f"{R}/{d}/tables/grf.{ext}" for d in grf_datasets() for ext in ("md", "html")]
    return chunks + tables

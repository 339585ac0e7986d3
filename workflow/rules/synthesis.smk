# Motion synthesis with DLow (paper sections 3.4 and 4.3, Table 5; docs/synthesis.md "Workflow").
# Per training source (synthesis.sources: gt = ingest.h5, kinfit, physfit, ...) a window
# dataset: train windows from that source's artifacts of the train chunks, val windows always
# from the ground truth of the val chunks (the sheet's synth_split, else split). Per source and
# seed the cVAE + DLow training (checkpointed: a re-run job resumes), its evaluation and an ONNX
# export; then the Table 5 analogue (with the zero-velocity baseline) and a plot of sampled
# futures per source, both in the report.
from physmotion.synthesis.windows import dataset_entries

SYNTHESIS = config.get("synthesis") or {}
SYNTHESIS_SOURCES = list(SYNTHESIS.get("sources", ["gt", "kinfit", "physfit"]))
SYNTHESIS_SEEDS = [int(s) for s in SYNTHESIS.get("seeds", [0])]
SYNTHESIS_SAMPLES = int(SYNTHESIS.get("samples", 10))
SYNTHESIS_THRESHOLD = float(SYNTHESIS.get("threshold", 0.5))
SYN_DIR = R + "/synthesis"
SYN_LOG = R + "/logs/synthesis"
SYN_BENCH = R + "/benchmarks/synthesis"
# Cluster resources of one training (docs/cluster.md): its time scales with the windows drawn
# over all epochs; a GPU only where synthesis.train.device is cuda (auto: none requested).
DLOW_TRAIN_WINDOWS = (
    SYNTHESIS_TRAIN.vae_epochs * SYNTHESIS_TRAIN.vae_samples_per_epoch
    + SYNTHESIS_TRAIN.dlow_epochs * SYNTHESIS_TRAIN.dlow_samples_per_epoch
)
DLOW_TRAIN_GPUS = 1 if SYNTHESIS_TRAIN.device == "cuda" else 0
# Only datasets with ground truth (GROUND_TRUTH_FORMATS, common.smk) can train and evaluate
# synthesis (a video dataset has no ground-truth val motion).


wildcard_constraints:
    source="[A-Za-z0-9_]+",
    seed="[0-9]+",


_SYNTHESIS_CHUNKS = []


def synthesis_chunks():
    """The chunk rows of synthesis.datasets, checked once (exits naming the key and the fix): a
    known source, datasets with ground truth, and at least one train and one val chunk of a
    window's length (history + future frames) by the synthesis split."""
    if _SYNTHESIS_CHUNKS:
        return _SYNTHESIS_CHUNKS[0]
    motion_stages = ["gt", *EVALUATED_STAGES]
    unknown = [s for s in SYNTHESIS_SOURCES if s not in motion_stages]
    if unknown:
        sys.exit(
            f"physmotion: config: synthesis.sources names {', '.join(unknown)}: a source is gt "
            f"(the ingested motion capture) or a motion stage ({', '.join(EVALUATED_STAGES)})"
        )
    datasets = prior_datasets("synthesis")
    no_gt = [d for d in datasets if config["datasets"][d]["format"] not in GROUND_TRUTH_FORMATS]
    if no_gt:
        sys.exit(
            f"physmotion: config: synthesis.datasets: {', '.join(no_gt)} has no ground-truth "
            f"motion (format not {', '.join(GROUND_TRUTH_FORMATS)}), which synthesis evaluates "
            "on; list motion-capture datasets there or set synthesis.enabled: false"
        )
    rows = CHUNKS[CHUNKS["dataset"].isin(datasets)]
    length = SYNTHESIS_TRAIN.history + SYNTHESIS_TRAIN.future
    for split in ("train", "val"):
        sub = rows[rows["synth_split"] == split]
        if not ((sub["stop"] - sub["start"]) >= length).any():
            longest = int((sub["stop"] - sub["start"]).max()) if len(sub) else 0
            sys.exit(
                f"physmotion: config: synthesis.datasets ({', '.join(datasets)}) has no {split} "
                f"chunk of a window's {length} frames (synthesis.history + synthesis.future; "
                f"{len(sub)} {split} chunk(s), the longest {longest} frames): mark longer "
                f"sequences {split} in the sheet (`synth_split` or `split`), shorten the "
                "windows, or set synthesis.enabled: false"
            )
    _SYNTHESIS_CHUNKS.append(rows)
    return rows


def synthesis_entries(wc):
    """build_dataset's chunk entries of one source: its artifact of every train chunk, the
    ground truth of every val chunk (physmotion.synthesis.windows.dataset_entries)."""
    return dataset_entries(synthesis_chunks(), wc.source, R)


def synthesis_run_dir(wc):
    return f"{SYN_DIR}/{wc.source}/seed{wc.seed}"


rule synthesis_dataset:
    """The window dataset of one training source (SPEC stage `dataset`): history + future
    windows of pelvis-relative joints and pelvis velocity in canonical heading, train windows
    from the source's artifacts, val windows from the ground truth of the val chunks."""
    input:
        lambda wc: [e.path for e in synthesis_entries(wc)],
    output:
        SYN_DIR + "/{source}/dataset.h5",
    log:
        SYN_LOG + "/{source}/dataset.log",
    benchmark:
        SYN_BENCH + "/{source}/dataset.tsv"
    params:
        options=lambda wc: {
            "source": wc.source,
            "entries": [vars(e) for e in synthesis_entries(wc)],
            "history": SYNTHESIS_TRAIN.history,
            "future": SYNTHESIS_TRAIN.future,
            "train_stride": SYNTHESIS.get("train_stride", 5),
            "val_stride": SYNTHESIS.get("val_stride", 25),
            "fps": config["fps"],
        },
    resources:
        **job_resources("synthesis_dataset"),
    threads: 1
    script:
        "../../scripts/synthesis_dataset.py"


rule dlow_train:
    """The cVAE, then the DLow sampler on the frozen cVAE, on one source's train windows
    (synthesis.train: schedule and overrides). A checkpoint after every epoch in checkpoints/
    (not an output, so it outlives a failed or interrupted job): the job re-run resumes."""
    input:
        dataset=SYN_DIR + "/{source}/dataset.h5",
    output:
        models=SYN_DIR + "/{source}/seed{seed}/models.pt",
        history=SYN_DIR + "/{source}/seed{seed}/train_history.tsv",
    log:
        SYN_LOG + "/{source}/seed{seed}/dlow_train.log",
    benchmark:
        SYN_BENCH + "/{source}/seed{seed}/dlow_train.tsv"
    params:
        options=lambda wc: {
            "source": wc.source,
            "seed": int(wc.seed),
            "train": SYNTHESIS_TRAIN.as_dict(),
            "checkpoints": synthesis_run_dir(wc) + "/checkpoints",
        },
    group: "dlow"
    resources:
        **job_resources("dlow_train", work=DLOW_TRAIN_WINDOWS),
        gpu=DLOW_TRAIN_GPUS,
        group_slots=1,
    threads: 1
    script:
        "../../scripts/dlow_train.py"


rule synthesis_evaluate:
    """APD, ADE, FDE, MMADE, MMFDE of DLow's samples and of the cVAE's random samples on the
    ground-truth val windows (synthesis.samples per window, seeded by the training seed)."""
    input:
        models=SYN_DIR + "/{source}/seed{seed}/models.pt",
        dataset=SYN_DIR + "/{source}/dataset.h5",
    output:
        SYN_DIR + "/{source}/seed{seed}/metrics.tsv",
    log:
        SYN_LOG + "/{source}/seed{seed}/synthesis_evaluate.log",
    benchmark:
        SYN_BENCH + "/{source}/seed{seed}/synthesis_evaluate.tsv"
    params:
        options=lambda wc: {
            "source": wc.source,
            "seed": int(wc.seed),
            "samples": SYNTHESIS_SAMPLES,
            "threshold": SYNTHESIS_THRESHOLD,
        },
    group: "dlow"
    resources:
        **job_resources("synthesis_evaluate"),
        group_slots=1,
    threads: 1
    script:
        "../../scripts/synthesis_evaluate.py"


rule synthesis_onnx:
    """The DLow sampler and cVAE decoder as one ONNX graph (history, eps) -> futures, checked
    against torch with onnxruntime on the val histories (scripts/synthesize.py samples it)."""
    input:
        models=SYN_DIR + "/{source}/seed{seed}/models.pt",
        dataset=SYN_DIR + "/{source}/dataset.h5",
    output:
        SYN_DIR + "/{source}/seed{seed}/dlow.onnx",
    log:
        SYN_LOG + "/{source}/seed{seed}/synthesis_onnx.log",
    benchmark:
        SYN_BENCH + "/{source}/seed{seed}/synthesis_onnx.tsv"
    params:
        options=lambda wc: {"seed": int(wc.seed), "tolerance": 1e-4},
    group: "dlow"
    resources:
        **job_resources("synthesis_onnx"),
        group_slots=1,
    threads: 1
    script:
        "../../scripts/synthesis_onnx.py"


rule synthesis_table:
    """The Table 5 analogue: every source's DLow and cVAE rows (mean ± std over the seeds) and
    the zero-velocity baseline on the same val windows, as TSV, Markdown and the report's HTML."""
    input:
        metrics=expand(
            SYN_DIR + "/{source}/seed{seed}/metrics.tsv", source=SYNTHESIS_SOURCES, seed=SYNTHESIS_SEEDS
        ),
        dataset=SYN_DIR + f"/{SYNTHESIS_SOURCES[0]}/dataset.h5",  # val windows: the same in every source's
    output:
        tsv=SYN_DIR + "/tables/synthesis.tsv",
        md=SYN_DIR + "/tables/synthesis.md",
        html=report(
            SYN_DIR + "/tables/synthesis.html",
            caption="../report/synthesis_table.rst",
            category="Synthesis",
            labels={"table": "Table 5 analogue (DLow)"},
        ),
    log:
        SYN_LOG + "/synthesis_table.log",
    benchmark:
        SYN_BENCH + "/synthesis_table.tsv"
    params:
        options=lambda wc: {
            "datasets": list(synthesis_chunks()["dataset"].unique()),
            "fps": config["fps"],
            "history": SYNTHESIS_TRAIN.history,
            "future": SYNTHESIS_TRAIN.future,
            "samples": SYNTHESIS_SAMPLES,
            "threshold": SYNTHESIS_THRESHOLD,
        },
    resources:
        **job_resources("synthesis_table"),
    threads: 1
    script:
        "../../scripts/synthesis_table.py"


rule synthesis_plot:
    """Sampled DLow futures of a few val windows against the ground truth, for the model of
    one source trained with the first seed."""
    input:
        models=SYN_DIR + f"/{{source}}/seed{SYNTHESIS_SEEDS[0]}/models.pt",
        dataset=SYN_DIR + "/{source}/dataset.h5",
    output:
        report(
            SYN_DIR + "/plots/sampled_futures_{source}.png",
            caption="../report/sampled_futures.rst",
            category="Synthesis",
            labels={"figure": "sampled futures", "source": "{source}"},
        ),
    log:
        SYN_LOG + "/{source}/synthesis_plot.log",
    benchmark:
        SYN_BENCH + "/{source}/synthesis_plot.tsv"
    params:
        options=lambda wc: {
            "source": wc.source,
            "seed": SYNTHESIS_SEEDS[0],
            "samples": SYNTHESIS_SAMPLES,
            "windows": SYNTHESIS.get("plot_windows", 3),
        },
    group: "dlow"
    resources:
        **job_resources("synthesis_plot"),
        group_slots=1,
    threads: 1
    script:
        "../../scripts/synthesis_plot.py"


def all_synthesis_outputs():
    if not SYNTHESIS.get("enabled", True):
        return []
    synthesis_chunks()  # check the config now, before any job
    return [
        SYN_DIR + "/tables/synthesis.tsv",
        SYN_DIR + "/tables/synthesis.md",
        SYN_DIR + "/tables/synthesis.html",
        *expand(SYN_DIR + "/plots/sampled_futures_{source}.png", source=SYNTHESIS_SOURCES),
        *expand(SYN_DIR + "/{source}/seed{seed}/dlow.onnx", source=SYNTHESIS_SOURCES, seed=SYNTHESIS_SEEDS),
    ]

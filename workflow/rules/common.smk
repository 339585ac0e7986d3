# Input functions over the sample sheets, config validation, shared wildcard constraints.
import sys

from physmotion.workflow import cluster as cluster_model
from physmotion.workflow.config import (
    ConfigError,
    dataset_keypoints_section,
    load_schema,
    validate_config,
)
from physmotion.evaluation.rates import evaluation_rates
from physmotion.workflow.dag import build_chunk_table, enabled_datasets, fitted_datasets
from physmotion.keypoints.noise import noise_params
from physmotion.errors import InputError
from physmotion.keypoints.precomputed import check_detections_listed
from physmotion.synthesis.settings import workflow_train_config

try:
    validate_config(config, load_schema(os.path.join(workflow.basedir, "workflow/schemas/config.schema.yaml")))
    noise_params(config["keypoints"]["preset"], config["keypoints"].get("noise", {}))
    for _name, _dataset in enabled_datasets(config).items():  # a dataset's own preset / noise
        if "preset" in _dataset or "noise" in _dataset:
            _section = dataset_keypoints_section(config["keypoints"], _dataset)
            try:
                noise_params(_section["preset"], _section.get("noise", {}))
            except InputError as exc:
                raise InputError(f"datasets.{_name}: {exc}") from exc
    evaluation_rates(config["fps"], config["evaluate"].get("extra_fps"))
    SYNTHESIS_TRAIN = workflow_train_config(config.get("synthesis") or {})  # synthesis.train
    CHUNKS = build_chunk_table(config)
    check_detections_listed(config, CHUNKS)  # backend precomputed: a file for every sequence
except InputError as exc:  # a one-line message naming the file/key and the fix
    sys.exit(f"physmotion: {exc}")

R = config["results"]
CHUNK_DIR = R + "/{dataset}/{subject}/{sequence}/{chunk}"
LOG_DIR = R + "/logs/{dataset}/{subject}/{sequence}/{chunk}"
BENCH_DIR = R + "/benchmarks/{dataset}/{subject}/{sequence}/{chunk}"


wildcard_constraints:
    dataset="[A-Za-z0-9_]+",
    subject="[A-Za-z0-9_]+",
    sequence="[A-Za-z0-9_]+",
    chunk="c[0-9]+",


# Dataset formats whose ingest.h5 is measured motion (ground truth). Chunks of other formats
# (video, detections) get the plausibility metrics only and cannot feed synthesis.
GROUND_TRUTH_FORMATS = ("bvh", "h36m", "trc")


def has_ground_truth(dataset):
    return config["datasets"][dataset]["format"] in GROUND_TRUTH_FORMATS


def chunk_row(wc):
    return CHUNKS.loc[(wc.dataset, wc.subject, wc.sequence, wc.chunk)]


def chunk_meta(wc):
    """Sequence metadata every stage copies into its artifact."""
    row = chunk_row(wc)
    return {
        "dataset": wc.dataset,
        "subject": wc.subject,
        "sequence": wc.sequence,
        "chunk": wc.chunk,
        "action": row["action"],
        "split": row["split"],
    }


def all_chunk_outputs(name):
    """`name` of every chunk that is fitted (datasets with `fit: false` feed the priors only, and
    a dataset's `fit_splits` names the splits whose chunks it fits)."""
    rows = CHUNKS[CHUNKS["fit"]]
    return [
        f"{R}/{d}/{s}/{q}/{c}/{name}"
        for d, s, q, c in rows[["dataset", "subject", "sequence", "chunk"]].itertuples(index=False)
    ]


def dataset_chunk_outputs(name):
    def inner(wc):
        sub = CHUNKS[(CHUNKS["dataset"] == wc.dataset) & CHUNKS["fit"]]
        return [f"{R}/{wc.dataset}/{s}/{q}/{c}/{name}" for s, q, c in
                sub[["subject", "sequence", "chunk"]].itertuples(index=False)]

    return inner


def all_dataset_tables():
    return [f"{R}/{d}/tables/estimation.md" for d in fitted_datasets(config)]


def prior_datasets(section):
    """The datasets a fitted prior (config section `section`) learns from: its `datasets` that
    are enabled; if none is, every enabled dataset (with a warning)."""
    wanted = list(config[section]["datasets"])
    unknown = [d for d in wanted if d not in config["datasets"]]
    if unknown:
        sys.exit(
            f"physmotion: config: {section}.datasets names {', '.join(unknown)}, not a dataset "
            f"under `datasets` (defined: {', '.join(sorted(config['datasets']))})"
        )
    enabled = list(enabled_datasets(config))
    chosen = [d for d in wanted if d in enabled]
    if not chosen:
        chosen = enabled
        print(
            f"physmotion: {section}.datasets ({', '.join(wanted)}) are all disabled; fitting "
            f"{section} on the train subjects of {', '.join(chosen)} instead",
            file=sys.stderr,
        )
    return chosen


def train_ingest_inputs(datasets, section, first_chunk_only=False):
    """ingest.h5 of the train chunks of `datasets` (only chunk c00 of each sequence if asked)."""
    rows = CHUNKS[CHUNKS["dataset"].isin(datasets) & (CHUNKS["split"] == "train")]
    if first_chunk_only:
        rows = rows[rows["chunk"] == "c00"]
    if rows.empty:
        sys.exit(
            f"physmotion: config: no train sequence in {', '.join(datasets)} to fit {section} on: "
            f"mark some sheet rows `split = train` or change {section}.datasets"
        )
    return [
        f"{R}/{d}/{s}/{q}/{c}/ingest.h5"
        for d, s, q, c in rows[["dataset", "subject", "sequence", "chunk"]].itertuples(index=False)
    ]


# Cluster resources (docs/cluster.md "Resources"): mem_mb and runtime (minutes) of every job
# from the measured model of physmotion.workflow.cluster, grown with the attempt; gpu where a stage
# can use one. Local runs only schedule by threads (1 per job), so these change nothing there.
def chunk_frames(wc):
    row = chunk_row(wc)
    return int(row["stop"]) - int(row["start"])


def _chunk_request(model, wc, attempt):
    frames = chunk_frames(wc)
    render = config.get("render") or {}
    max_s = float(render.get("max_seconds", 20) or 0)
    work = cluster_model.work_frames(
        model,
        frames,
        kinfit_iterations=config["kinfit"].get("iterations", cluster_model.KINFIT_ITERATIONS),
        physfit_iterations=config["physfit"].get("iterations", 500),
        force_warmup_iterations=config["physfit"].get("force_warmup_iterations", 100),
        render_frames=min(frames, max_s * config["fps"]) if max_s > 0 else frames,
        render_fps=render.get("fps", cluster_model.RENDER_FPS),
    )
    return cluster_model.request(model, frames, work=work, attempt=attempt)


def chunk_resources(model):
    """Resources of a per-chunk rule's job, from the chunk's frames and the fit settings;
    `model` names the rule's model (physmotion.workflow.cluster.MODELS) or is a function of the
    wildcards that does."""
    name = model if callable(model) else (lambda wc: model)
    return {
        "mem_mb": lambda wc, attempt: _chunk_request(name(wc), wc, attempt)["mem_mb"],
        "runtime": lambda wc, attempt: _chunk_request(name(wc), wc, attempt)["runtime"],
    }


def job_resources(model, frames=0, work=None):
    """Resources of a job that is not per chunk (priors, tables, synthesis, conversions)."""
    return {
        "mem_mb": lambda wc, attempt: cluster_model.request(model, frames, work, attempt)["mem_mb"],
        "runtime": lambda wc, attempt: cluster_model.request(model, frames, work, attempt)["runtime"],
    }

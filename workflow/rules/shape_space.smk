# The shape space of bone lengths, fitted on the train subjects (SPEC "Skeleton and body").
from physmotion.chunking import chunk_name


def _shape_space_datasets():
    """The configured datasets that are enabled; if none is, every enabled dataset (warned)."""
    wanted = list(config["shape_space"]["datasets"])
    unknown = [d for d in wanted if d not in config["datasets"]]
    if unknown:
        sys.exit(
            f"physmotion: config: shape_space.datasets names {', '.join(unknown)}, not a dataset "
            f"under `datasets` (defined: {', '.join(sorted(config['datasets']))})"
        )
    enabled = list(enabled_datasets(config))
    chosen = [d for d in wanted if d in enabled]
    if not chosen:
        chosen = enabled
        print(
            f"physmotion: shape_space.datasets ({', '.join(wanted)}) are all disabled; fitting "
            f"the shape space on the train subjects of {', '.join(chosen)} instead",
            file=sys.stderr,
        )
    return chosen


SHAPE_SPACE_DATASETS = _shape_space_datasets()
_first_train = CHUNKS[
    CHUNKS["dataset"].isin(SHAPE_SPACE_DATASETS)
    & (CHUNKS["split"] == "train")
    & (CHUNKS["chunk"] == chunk_name(0))
]
if _first_train.empty:
    sys.exit(
        f"physmotion: config: no train sequence in {', '.join(SHAPE_SPACE_DATASETS)} to fit the "
        "shape space on: mark some sheet rows `split = train` or change shape_space.datasets"
    )
SHAPE_SPACE_INPUTS = [
    f"{R}/{d}/{s}/{q}/{c}/ingest.h5"
    for d, s, q, c in _first_train[["dataset", "subject", "sequence", "chunk"]].itertuples(index=False)
]
SHAPE_SPACE = R + "/priors/shape_space.h5"


rule shape_space:
    """Mean bone lengths + symmetric principal directions (log space) of the distinct train skeletons."""
    input:
        SHAPE_SPACE_INPUTS,
    output:
        SHAPE_SPACE,
    log:
        R + "/logs/priors/shape_space.log",
    benchmark:
        R + "/benchmarks/priors/shape_space.tsv"
    params:
        options={"shape_space": config["shape_space"], "datasets": SHAPE_SPACE_DATASETS, "fps": config["fps"]},
    threads: 1
    script:
        "../../scripts/shape_space.py"

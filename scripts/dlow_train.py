"""dlow_train: the cVAE, then the DLow sampler, on one source's train windows, for one seed.

``snakemake.input.dataset``: ``synthesis/{source}/dataset.h5``; ``snakemake.output``:
``models`` (``models.pt``: both models, ``physmotion.synthesis.train.save_models``) and
``history`` (``train_history.tsv``: per model and epoch the mean loss terms and the learning
rate); ``snakemake.params.options``: ``source``, ``seed``, ``train`` (the resolved
``TrainConfig``), ``checkpoints`` (a folder outside the outputs, so an interrupted job's
checkpoints survive and its re-run resumes). The progress bars go to the log file.
"""

import logging
from pathlib import Path
from typing import Any

import pandas as pd

from physmotion.errors import InputError
from physmotion.io.atomic import atomic_text
from physmotion.synthesis.settings import resolve_train_config
from physmotion.synthesis.train import save_models, train_cvae, train_dlow
from physmotion.synthesis.windows import read_dataset
from physmotion.workflow.stage import run_stage, stderr_to_log_file


def main(snakemake: Any, log: logging.Logger) -> None:
    opts = snakemake.params.options
    cfg = resolve_train_config(opts["train"], section="synthesis.train")
    seed = int(opts["seed"])
    data = read_dataset(snakemake.input.dataset)
    if (data.history, data.future) != (cfg.history, cfg.future):
        raise InputError(
            f"{snakemake.input.dataset}: windows of {data.history} + {data.future} frames, but "
            f"the training expects {cfg.history} + {cfg.future}: re-run its synthesis_dataset job"
        )
    checkpoints = Path(opts["checkpoints"])
    checkpoints.mkdir(parents=True, exist_ok=True)
    windows = data.train.windows
    log.info(
        "source %s, seed %d: %d train windows; cVAE %d epochs, DLow %d epochs",
        opts["source"],
        seed,
        len(windows),
        cfg.vae_epochs,
        cfg.dlow_epochs,
    )
    with stderr_to_log_file(log):  # tqdm's bars
        cvae = train_cvae(windows, cfg, checkpoints, seed, log=log)
        dlow = train_dlow(cvae["model"], windows, cfg, checkpoints, seed, log=log)
    runs = {"cvae": cvae, "dlow": dlow}
    meta = {
        "source": opts["source"],
        "seed": seed,
        "dataset": str(snakemake.input.dataset),
        "train_windows": len(windows),
        "history": cfg.history,
        "future": cfg.future,
        "config": cfg.as_dict(),
        **{f"{k}_{f}": r[f] for k, r in runs.items() for f in ("epochs", "resumed_from")},
        **{f"{k}_seconds": r["seconds"] for k, r in runs.items()},
        "device": cvae["device"],
    }
    save_models(snakemake.output.models, cvae["model"], dlow["model"], meta)
    history = pd.DataFrame(
        [
            {"model": name, "epoch": epoch, **terms}
            for name, run in runs.items()
            for epoch, terms in enumerate(run["history"], start=1)
        ]
    )
    with atomic_text(snakemake.output.history) as f:
        history.to_csv(f, sep="\t", index=False, float_format="%.6g")
    for name, run in runs.items():
        last = run["history"][-1]
        log.info(
            "%s: %d epochs (resumed after %d) in %.1f s on %s, last loss %.5g",
            name,
            run["epochs"],
            run["resumed_from"],
            run["seconds"],
            run["device"],
            last["total"],
        )


run_stage(snakemake, main)

"""synthesis_evaluate: the DLow protocol's metrics of one source's trained models, one seed.

``snakemake.input``: ``models`` (``models.pt``), ``dataset`` (its ``dataset.h5``; the val
windows are the ground truth's); ``snakemake.output[0]``: ``metrics.tsv``, one row per method:
``dlow`` (the sampler's ``samples`` futures per history) and ``cvae`` (as many cVAE futures
from random latents), with ``apd ade fde mmade mmfde`` (m), ``windows``, ``samples`` and
``multimodal_futures``. ``snakemake.params.options``: ``source``, ``seed`` (of the sampling
noise: the training seed), ``samples``, ``threshold``.
"""

import logging
from typing import Any

import pandas as pd

from physmotion.io.atomic import atomic_text
from physmotion.synthesis.metrics import evaluate_samples
from physmotion.synthesis.train import load_models, sample_cvae_random, sample_dlow
from physmotion.synthesis.windows import read_dataset
from physmotion.workflow.stage import run_stage


def main(snakemake: Any, log: logging.Logger) -> None:
    opts = snakemake.params.options
    seed, k = int(opts["seed"]), int(opts["samples"])
    models = load_models(snakemake.input.models)
    data = read_dataset(snakemake.input.dataset)
    val = data.val.windows
    history = val[:, : data.history]
    samples = {
        "dlow": sample_dlow(models.cvae, models.sampler, history, nk=k, seed=seed),
        "cvae": sample_cvae_random(models.cvae, history, nk=k, seed=seed),
    }
    rows = []
    for method, futures in samples.items():
        scores = evaluate_samples(futures, val, threshold=opts["threshold"])
        rows.append({"source": opts["source"], "method": method, "seed": seed, **scores})
        log.info(
            "%s %s seed %d on %d val windows: APD %.3f ADE %.3f FDE %.3f MMADE %.3f MMFDE %.3f",
            opts["source"],
            method,
            seed,
            scores["windows"],
            *(scores[m] for m in ("apd", "ade", "fde", "mmade", "mmfde")),
        )
    with atomic_text(snakemake.output[0]) as f:
        pd.DataFrame(rows).to_csv(f, sep="\t", index=False, float_format="%.6f")


run_stage(snakemake, main)

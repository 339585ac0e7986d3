"""synthesis_plot: sampled DLow futures of a few val windows against the ground truth.

``snakemake.input``: ``models`` (one source's ``models.pt`` of the first seed), ``dataset``;
``snakemake.output[0]``: ``plots/sampled_futures_{source}.png``;
``snakemake.params.options``: ``source``, ``seed``, ``samples``, ``windows`` (how many). The
futures are those synthesis_evaluate scores (the same noise: all val windows are sampled).
"""

import logging
from typing import Any

from physmotion.report.style import STAGE_LABELS
from physmotion.synthesis.plots import pick_windows, plot_sampled_futures, window_title
from physmotion.synthesis.train import load_models, sample_dlow
from physmotion.synthesis.windows import read_dataset
from physmotion.workflow.stage import run_stage


def main(snakemake: Any, log: logging.Logger) -> None:
    opts = snakemake.params.options
    seed, source = int(opts["seed"]), opts["source"]
    models = load_models(snakemake.input.models)
    data = read_dataset(snakemake.input.dataset)
    val, h = data.val.windows, data.history
    futures = sample_dlow(models.cvae, models.sampler, val[:, :h], nk=opts["samples"], seed=seed)
    index = pick_windows(len(val), int(opts["windows"]))
    plot_sampled_futures(
        val[index, :h],
        futures[index],
        val[index, h:],
        snakemake.output[0],
        fps=data.fps,
        window_titles=[window_title(data, int(i)) for i in index],
        title=f"DLow trained on the {STAGE_LABELS.get(source, source)} ({source}, seed {seed})",
    )
    log.info("val windows %s -> %s", index.tolist(), snakemake.output[0])


run_stage(snakemake, main)

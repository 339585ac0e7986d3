"""synthesis_onnx: one source's DLow sampler and cVAE decoder as one ONNX graph.

``snakemake.input``: ``models`` (``models.pt``), ``dataset`` (its val histories are the check's
input); ``snakemake.output[0]``: ``dlow.onnx`` (``(history, eps) -> futures``,
``physmotion.synthesis.onnx_export``). onnxruntime's futures must equal torch's within
``snakemake.params.options["tolerance"]`` (noise of ``seed``), else the job fails and writes
nothing.
"""

import logging
from typing import Any

from physmotion.io.atomic import atomic_path
from physmotion.synthesis.onnx_export import export_dlow_onnx, onnx_torch_difference
from physmotion.synthesis.train import load_models
from physmotion.synthesis.windows import read_dataset
from physmotion.workflow.stage import run_stage


def main(snakemake: Any, log: logging.Logger) -> None:
    opts = snakemake.params.options
    models = load_models(snakemake.input.models)
    data = read_dataset(snakemake.input.dataset)
    history = data.val.windows[:, : data.history]
    with atomic_path(snakemake.output[0], suffix=".tmp.onnx") as tmp:
        export_dlow_onnx(models.cvae, models.sampler, tmp, history_frames=data.history)
        diff = onnx_torch_difference(models.cvae, models.sampler, tmp, history, int(opts["seed"]))
        log.info(
            "onnxruntime vs torch on %d val histories: max |difference| %.3g (tolerance %g)",
            len(history),
            diff,
            opts["tolerance"],
        )
        if not diff < opts["tolerance"]:
            raise RuntimeError(
                f"{snakemake.output[0]}: the ONNX graph's futures differ from torch's by {diff:.3g}"
                f" (tolerance {opts['tolerance']:g}) on {snakemake.input.dataset}'s val histories"
            )
    log.info("-> %s", snakemake.output[0])


run_stage(snakemake, main)

"""ONNX export of the trained DLow models (docs/synthesis.md "ONNX export and sampling").

:func:`export_dlow_onnx` writes the sampler and the cVAE decoder as one graph
``(history (N, H, D), eps (N, nz)) -> futures (N, nk, F, D)``; :func:`export_decoder_onnx`
the decoder alone, ``(history (N, H, D), z (N, nz)) -> future (N, F, D)``. The batch axis is
dynamic, ``H`` is fixed at export. Both use torch's TorchScript-based exporter
(``dynamo=False``): it traces the decoder's 100-step loop into an unrolled graph in about a
second, where the ``torch.export`` exporter takes half a minute, needs ``onnxscript`` and
writes a larger file. The graph's sizes are stored as JSON under the metadata key
``runtime.METADATA_KEY``, which ``runtime.OnnxDLow`` (and ``scripts/synthesize.py``) read.
"""

from __future__ import annotations

import copy
import json
import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import torch
from torch import Tensor, nn

from physmotion.io.atomic import atomic_path
from physmotion.synthesis.models import CVAE, DLowSampler
from physmotion.synthesis.runtime import METADATA_KEY

OPSET = 17
_EXAMPLE_BATCH = 2  # not 1: a traced batch of 1 lets the exporter fold the axis away


class DLowGraph(nn.Module):
    """Sampler + decoder: ``nk`` futures per history from one noise vector ``eps``."""

    def __init__(self, cvae: CVAE, sampler: DLowSampler):
        super().__init__()
        self.cvae, self.sampler = cvae, sampler

    def forward(self, history: Tensor, eps: Tensor) -> Tensor:
        z, _, _ = self.sampler(history, eps)
        return self.cvae.decode_many(history, z)


class DecoderGraph(nn.Module):
    """The cVAE decoder: one future per history and latent."""

    def __init__(self, cvae: CVAE):
        super().__init__()
        self.cvae = cvae

    def forward(self, history: Tensor, z: Tensor) -> Tensor:
        return self.cvae.decode(history, z)


def _export(
    graph: nn.Module,
    inputs: tuple[Tensor, Tensor],
    names: tuple[str, str, str],
    path: str | os.PathLike,
    meta: dict[str, Any],
    opset: int,
) -> Path:
    path = Path(path)
    dynamic = {name: {0: "batch"} for name in names}
    with atomic_path(path, suffix=".tmp.onnx") as tmp:
        with warnings.catch_warnings():
            # the TorchScript exporter is deprecated in favour of dynamo (see module doc); its
            # GRU batch-size warning does not apply (the GRUs get explicit initial states),
            # nor do the tracer's warnings on the GRU's input-size checks (shape asserts)
            warnings.simplefilter("ignore", DeprecationWarning)
            warnings.filterwarnings("ignore", message=".*batch_size other than 1.*")
            warnings.filterwarnings(
                "ignore", category=torch.jit.TracerWarning, module=r"torch\.nn\.modules\.rnn"
            )
            torch.onnx.export(
                graph,
                inputs,
                str(tmp),
                dynamo=False,
                input_names=list(names[:2]),
                output_names=[names[2]],
                dynamic_axes=dynamic,
                opset_version=opset,
            )
        model = onnx.load(str(tmp))
        entry = model.metadata_props.add()
        entry.key, entry.value = METADATA_KEY, json.dumps(meta, sort_keys=True)
        onnx.checker.check_model(model)
        onnx.save(model, str(tmp))
    return path


def _cpu_eval_copy(model: nn.Module) -> nn.Module:
    """A CPU, eval-mode copy (the caller's model keeps its device and mode)."""
    return copy.deepcopy(model).cpu().eval()


def export_dlow_onnx(
    cvae: CVAE,
    sampler: DLowSampler,
    path: str | os.PathLike,
    history_frames: int = 25,
    opset: int = OPSET,
) -> Path:
    """Write the DLow graph ``(history, eps) -> futures`` to ``path`` (atomically)."""
    if sampler.nz != cvae.nz or sampler.nx != cvae.nx:
        raise ValueError(
            f"sampler (nx {sampler.nx}, nz {sampler.nz}) does not fit the cVAE "
            f"(nx {cvae.nx}, nz {cvae.nz})"
        )
    graph = DLowGraph(_cpu_eval_copy(cvae), _cpu_eval_copy(sampler))
    history = torch.zeros((_EXAMPLE_BATCH, history_frames, cvae.nx))
    eps = torch.zeros((_EXAMPLE_BATCH, cvae.nz))
    meta = {
        "graph": "dlow",
        "history": int(history_frames),
        "future": cvae.horizon,
        "features": cvae.nx,
        "nz": cvae.nz,
        "nk": sampler.nk,
        "cvae": cvae.constructor_args,
        "sampler": sampler.constructor_args,
    }
    return _export(graph, (history, eps), ("history", "eps", "futures"), path, meta, opset)


def export_decoder_onnx(
    cvae: CVAE, path: str | os.PathLike, history_frames: int = 25, opset: int = OPSET
) -> Path:
    """Write the cVAE decoder graph ``(history, z) -> future`` to ``path`` (atomically)."""
    graph = DecoderGraph(_cpu_eval_copy(cvae))
    history = torch.zeros((_EXAMPLE_BATCH, history_frames, cvae.nx))
    z = torch.zeros((_EXAMPLE_BATCH, cvae.nz))
    meta = {
        "graph": "decoder",
        "history": int(history_frames),
        "future": cvae.horizon,
        "features": cvae.nx,
        "nz": cvae.nz,
        "cvae": cvae.constructor_args,
    }
    return _export(graph, (history, z), ("history", "z", "future"), path, meta, opset)


def onnx_torch_difference(
    cvae: CVAE, sampler: DLowSampler, path: str | os.PathLike, history: np.ndarray, seed: int
) -> float:
    """Largest absolute difference between the exported graph at ``path`` (onnxruntime) and
    the torch models on ``history`` (N, H, D), both with the noise of ``seed``."""
    from physmotion.synthesis.runtime import OnnxDLow
    from physmotion.synthesis.train import sample_dlow

    onnx_out = OnnxDLow(path).sample(history, seed)
    torch_out = sample_dlow(cvae, sampler, history, seed=seed)
    return float(np.abs(onnx_out - torch_out).max())

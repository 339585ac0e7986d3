"""Sampling futures from an exported DLow model with onnxruntime (no torch needed).

The ONNX graph (``physmotion.synthesis.onnx_export``) maps ``history`` (N, H, D) and one
latent noise vector ``eps`` (N, nz) per history to ``futures`` (N, nk, F, D). The noise comes
from :func:`latent_noise`, which the torch sampler (``train.sample_dlow``) uses too, so the
same seed gives the same futures with either runtime.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from physmotion.errors import InputError

METADATA_KEY = "physmotion"
"""Key of the ONNX model's metadata entry holding the model's sizes as JSON."""


def latent_noise(shape: tuple[int, ...], seed: int) -> np.ndarray:
    """Standard normal float32 noise of ``shape`` from ``numpy.random.default_rng(seed)``."""
    return np.random.default_rng(seed).standard_normal(shape, dtype=np.float32)


class OnnxDLow:
    """An exported DLow model (sampler + cVAE decoder) in an onnxruntime CPU session."""

    def __init__(self, path: str | os.PathLike):
        import onnxruntime as ort  # imported here: only this class needs it

        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(f"{self.path}: ONNX model not found")
        try:
            self.session = ort.InferenceSession(str(self.path), providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own exception types
            raise InputError(f"{self.path}: not a readable ONNX model ({exc})") from exc
        meta = self.session.get_modelmeta().custom_metadata_map
        if METADATA_KEY not in meta:
            raise InputError(
                f"{self.path}: metadata '{METADATA_KEY}' missing (not exported by "
                "physmotion.synthesis.onnx_export.export_dlow_onnx)"
            )
        self.meta: dict[str, Any] = json.loads(meta[METADATA_KEY])
        if self.meta.get("graph") != "dlow":
            raise InputError(
                f"{self.path}: metadata graph '{self.meta.get('graph')}', expected 'dlow' "
                "(the sampler + decoder graph)"
            )

    @property
    def history(self) -> int:
        return int(self.meta["history"])

    @property
    def future(self) -> int:
        return int(self.meta["future"])

    @property
    def features(self) -> int:
        return int(self.meta["features"])

    @property
    def nk(self) -> int:
        return int(self.meta["nk"])

    @property
    def nz(self) -> int:
        return int(self.meta["nz"])

    def sample(self, history: np.ndarray, seed: int, batch: int = 256) -> np.ndarray:
        """``(N, nk, F, D)`` float32 futures for ``history`` (N, H, D), seeded."""
        history = np.ascontiguousarray(history, dtype=np.float32)
        expected = (self.history, self.features)
        if history.ndim != 3 or history.shape[1:] != expected:
            raise InputError(
                f"history of shape {history.shape}, but {self.path} expects (N, {expected[0]}, "
                f"{expected[1]})"
            )
        eps = latent_noise((history.shape[0], self.nz), seed)
        out = [
            self.session.run(
                ["futures"], {"history": history[i : i + batch], "eps": eps[i : i + batch]}
            )[0]
            for i in range(0, history.shape[0], batch)
        ]
        if not out:
            return np.zeros((0, self.nk, self.future, self.features), np.float32)
        return np.concatenate(out, axis=0)

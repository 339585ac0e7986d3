"""Training settings of the DLow cVAE and sampler: the schedules and the config check
(docs/synthesis.md "Settings").

Torch-free, so the workflow checks ``synthesis.train`` at start-up (workflow/rules/common.smk)
without importing torch; physmotion.synthesis.train does the training.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from physmotion.errors import InputError, check_values, reject_unknown_keys

DECODER_OUTPUTS = ("absolute", "residual", "offset")
"""``TrainConfig.decoder_output`` values (physmotion.synthesis.models.CVAE's ``output``): the
decoder's network output per future frame is the frame itself, the change from the previous
frame, or the offset from the last history frame."""

DEVICES = ("auto", "cpu", "cuda")
"""``TrainConfig.device`` values: ``auto`` picks CUDA where available."""


@dataclass(frozen=True)
class TrainConfig:
    """Settings of both trainings. The defaults are DLow's published Human3.6M settings
    (``motion_pred/cfg/h36m_nsamp10.yml`` of DLow's code): :func:`paper_schedule`."""

    history: int = 25
    future: int = 100
    device: str = "auto"
    # cVAE
    nz: int = 128
    nh_rnn: int = 128
    vae_nh_mlp: tuple[int, ...] = (300, 200)
    decoder_output: str = "absolute"  # DECODER_OUTPUTS; "residual" also by residual=True
    residual: bool = False  # the older switch: true = decoder_output "residual"
    vae_epochs: int = 500
    vae_epochs_fix: int = 100
    vae_lr: float = 1e-3
    vae_batch_size: int = 64
    vae_samples_per_epoch: int = 5000
    lambda_v: float = 1000.0
    beta: float = 0.1
    # DLow sampler
    nk: int = 10
    dlow_nh_mlp: tuple[int, ...] = (1024, 512)
    dlow_epochs: int = 500
    dlow_epochs_fix: int = 100
    dlow_lr: float = 1e-4
    dlow_batch_size: int = 64
    dlow_samples_per_epoch: int = 5000
    d_scale: float = 100.0
    lambda_kl: float = 1.0
    lambda_j: float = 25.0
    lambda_recon: float = 2.0

    @property
    def cvae_output(self) -> str:
        """The cVAE decoder's output mode: ``"residual"`` where the older ``residual`` switch
        is on, else ``decoder_output``."""
        return "residual" if self.residual else self.decoder_output

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready settings (tuples as lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in vars(self).items()}


TRAIN_KEYS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(TrainConfig))

_POSITIVE_INTS = (
    "history",
    "future",
    "nz",
    "nh_rnn",
    "vae_epochs",
    "vae_batch_size",
    "vae_samples_per_epoch",
    "nk",
    "dlow_epochs",
    "dlow_batch_size",
    "dlow_samples_per_epoch",
)
_POSITIVE_FLOATS = ("vae_lr", "dlow_lr", "d_scale")
_NONNEGATIVE_FLOATS = ("lambda_v", "beta", "lambda_kl", "lambda_j", "lambda_recon")


def paper_schedule() -> TrainConfig:
    """DLow's published Human3.6M settings (500 + 500 epochs of 5000 windows)."""
    return TrainConfig()


def default_schedule() -> TrainConfig:
    """A short schedule of the same models for the default run: about 1.5 minutes per model
    on one CPU thread (docs/synthesis.md). The sampler's learning rate is raised to 1e-3
    because 80 steps at DLow's 1e-4 barely move it."""
    return dataclasses.replace(
        TrainConfig(),
        vae_epochs=30,
        vae_epochs_fix=6,
        vae_samples_per_epoch=640,
        dlow_epochs=16,
        dlow_epochs_fix=3,
        dlow_samples_per_epoch=320,
        dlow_lr=1e-3,
    )


SCHEDULES: dict[str, Callable[[], TrainConfig]] = {
    "default": default_schedule,
    "paper": paper_schedule,
}


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def resolve_train_config(cfg: Mapping[str, Any], section: str = "dlow_train") -> TrainConfig:
    """A :class:`TrainConfig` from a config mapping: the named ``schedule`` (``default`` or
    ``paper``; default ``default``) with the mapping's other keys (of ``TRAIN_KEYS``) over it.
    Unknown keys and bad values raise InputError naming ``section.key``."""
    cfg = dict(cfg)
    name = cfg.pop("schedule", "default")
    reject_unknown_keys(cfg, TRAIN_KEYS, section)
    if name not in SCHEDULES:
        raise InputError(
            f"config {section}.schedule: unknown schedule {name!r} (known: {', '.join(SCHEDULES)})"
        )
    base = SCHEDULES[name]()
    merged = {**vars(base), **cfg}
    checks: dict[str, Callable[[Any], bool]] = {
        **dict.fromkeys(_POSITIVE_INTS, lambda v: _is_int(v) and v > 0),
        **dict.fromkeys(_POSITIVE_FLOATS, lambda v: _is_number(v) and v > 0),
        **dict.fromkeys(_NONNEGATIVE_FLOATS, lambda v: _is_number(v) and v >= 0),
        "vae_epochs_fix": lambda v: _is_int(v) and 0 <= v <= merged["vae_epochs"],
        "dlow_epochs_fix": lambda v: _is_int(v) and 0 <= v <= merged["dlow_epochs"],
        "vae_nh_mlp": lambda v: len(v) > 0 and all(_is_int(w) and w > 0 for w in v),
        "dlow_nh_mlp": lambda v: len(v) > 0 and all(_is_int(w) and w > 0 for w in v),
        "residual": lambda v: isinstance(v, bool),
        "decoder_output": lambda v: v in DECODER_OUTPUTS,
        "device": lambda v: v in DEVICES,
    }
    check_values(merged, checks, section)
    if merged["residual"] and cfg.get("decoder_output", "residual") != "residual":
        raise InputError(
            f"config {section}.residual: true contradicts {section}.decoder_output "
            f"{merged['decoder_output']!r} (residual: true is decoder_output: residual)"
        )
    for key in ("vae_nh_mlp", "dlow_nh_mlp"):
        merged[key] = tuple(int(w) for w in merged[key])
    for key in (*_POSITIVE_FLOATS, *_NONNEGATIVE_FLOATS):
        merged[key] = float(merged[key])
    return TrainConfig(**merged)


WORKFLOW_KEYS: dict[str, str] = {"history": "history", "future": "future", "nk": "samples"}
"""TrainConfig keys the workflow takes from the ``synthesis`` section (train key -> section
key): the window lengths shared by the dataset, the training and the evaluation, and the
samples per history (DLow's nk = the evaluation's K)."""


def workflow_train_config(synthesis: Mapping[str, Any]) -> TrainConfig:
    """The :class:`TrainConfig` of the workflow's ``synthesis`` config section: its ``train``
    mapping (``schedule`` plus overrides, :func:`resolve_train_config`) with ``history``,
    ``future`` and ``nk`` from the section's ``history``, ``future`` and ``samples`` (absent:
    the schedule's). InputError naming ``synthesis.train.<key>`` for an unknown key or a bad
    value, and for one of those three given under ``train`` (set once, in the section)."""
    train = dict(synthesis.get("train") or {})
    for key, outer in WORKFLOW_KEYS.items():
        if key in train:
            raise InputError(
                f"config synthesis.train.{key}: set synthesis.{outer} instead (one value for "
                "the window dataset, the training and the evaluation)"
            )
        if outer in synthesis:
            train[key] = synthesis[outer]
    return resolve_train_config(train, section="synthesis.train")

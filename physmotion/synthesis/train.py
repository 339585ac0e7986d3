"""Training of the DLow cVAE and sampler, checkpointed and resumable (docs/synthesis.md).

Both models train with Adam and DLow's learning-rate schedule (constant for ``*_epochs_fix``
epochs, then linear decay), in float32. An epoch draws ``*_samples_per_epoch`` windows (in
whole batches) from the training windows. Everything random in an epoch (window order,
reparameterisation and sampler noise) comes from generators seeded by ``(seed, model,
epoch)`` alone, so a run interrupted and resumed from its checkpoint follows the same loss
curve as one run without a stop.

A checkpoint (model, optimizer, scheduler, epoch, loss history, RNG state) is written
atomically after every epoch. A later call with the same config, seed and data resumes from
it; one with other settings starts over (and says so in the log).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import math
import os
import sys
import time
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from tqdm import tqdm

from physmotion.errors import InputError
from physmotion.io.atomic import atomic_path
from physmotion.synthesis.models import CVAE, DLowSampler, cvae_loss, dlow_loss
from physmotion.synthesis.runtime import latent_noise
from physmotion.synthesis.settings import DEVICES, TrainConfig

MODELS_FORMAT = "physmotion-dlow-models-1"
"""Format tag of the file ``save_models`` writes."""


def resolve_device(name: str) -> torch.device:
    """``cpu``, ``cuda``, or ``auto`` (CUDA where available)."""
    if name not in DEVICES:
        raise InputError(f"device {name!r}: expected one of {', '.join(DEVICES)}")
    if name == "cuda" and not torch.cuda.is_available():
        raise InputError("device 'cuda': no CUDA device is available (use 'cpu' or 'auto')")
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    return torch.device(name)


def lr_factor(epoch: int, epochs: int, epochs_fix: int) -> float:
    """DLow's learning-rate factor in ``epoch`` (from 0): 1 up to ``epochs_fix``, then a
    linear decay that reaches ``2 / (epochs - epochs_fix + 1)`` in the last epoch."""
    return 1.0 - max(0, epoch - epochs_fix) / float(epochs - epochs_fix + 1)


def check_windows(windows: np.ndarray, cfg: TrainConfig, name: str = "train_windows") -> None:
    """Raise InputError unless ``windows`` is a finite (N >= 1, history + future, D) array."""
    frames = cfg.history + cfg.future
    if windows.ndim != 3 or windows.shape[1] != frames or windows.shape[0] == 0:
        raise InputError(
            f"{name}: shape {windows.shape}, expected (N >= 1, {frames}, D) windows of "
            f"history {cfg.history} + future {cfg.future} frames"
        )
    if not np.isfinite(windows).all():
        raise InputError(f"{name}: contains NaN or infinite values")


def epoch_batches(
    n_windows: int, samples: int, batch_size: int, rng: np.random.Generator
) -> np.ndarray:
    """``(samples // batch_size, batch_size)`` window indices (at least one batch): random
    permutations of all windows laid end to end, so every window is drawn equally often."""
    n_batches = max(1, samples // batch_size)
    need = n_batches * batch_size
    perms = [rng.permutation(n_windows) for _ in range(-(-need // n_windows))]
    return np.concatenate(perms)[:need].reshape(n_batches, batch_size)


def _epoch_rngs(seed: int, model: str, epoch: int) -> tuple[np.random.Generator, int]:
    """The epoch's data-order generator and its torch noise seed, from (seed, model, epoch)."""
    stream = {"cvae": 0, "dlow": 1}[model]
    rng = np.random.default_rng([seed, stream, epoch])
    return rng, int(rng.integers(2**62))


def _digest(arrays: list[np.ndarray]) -> str:
    h = hashlib.sha1()
    for arr in arrays:
        arr = np.ascontiguousarray(arr)
        h.update(str((arr.dtype.str, arr.shape)).encode())
        h.update(arr.tobytes())
    return h.hexdigest()


def _state_digest(model: torch.nn.Module) -> str:
    return _digest([t.detach().cpu().numpy() for t in model.state_dict().values()])


class _Run(NamedTuple):
    model: torch.nn.Module
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LambdaLR
    history: list[dict[str, float]]
    start_epoch: int


def _open_run(
    kind: str,
    model: torch.nn.Module,
    lr: float,
    epochs: int,
    epochs_fix: int,
    ckpt: Path,
    fingerprint: dict[str, Any],
    log: logging.Logger,
) -> _Run:
    """Model, Adam and DLow's schedule, restored from ``ckpt`` where it fits ``fingerprint``."""
    optimizer = torch.optim.Adam(model.parameters(), lr=lr)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda e: lr_factor(e, epochs, epochs_fix)
    )
    if not ckpt.exists():
        return _Run(model, optimizer, scheduler, [], 0)
    try:
        state = torch.load(ckpt, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for an unreadable file
        log.warning("%s: unreadable checkpoint (%s); training anew", ckpt, exc)
        return _Run(model, optimizer, scheduler, [], 0)
    if state.get("kind") != kind or state.get("fingerprint") != json.dumps(fingerprint):
        log.warning("%s: settings, seed or data differ from this run's; training anew", ckpt)
        return _Run(model, optimizer, scheduler, [], 0)
    model.load_state_dict(state["model"])
    optimizer.load_state_dict(state["optimizer"])
    scheduler.load_state_dict(state["scheduler"])
    torch.set_rng_state(state["torch_rng"])
    log.info("%s: resuming %s training after epoch %d", ckpt, kind, state["epoch"])
    return _Run(model, optimizer, scheduler, list(state["history"]), int(state["epoch"]))


def _save_checkpoint(ckpt: Path, kind: str, run: _Run, epoch: int, fingerprint: dict) -> None:
    state = {
        "kind": kind,
        "fingerprint": json.dumps(fingerprint),
        "epoch": epoch,
        "history": run.history,
        "model": run.model.state_dict(),
        "optimizer": run.optimizer.state_dict(),
        "scheduler": run.scheduler.state_dict(),
        "torch_rng": torch.get_rng_state(),
    }
    with atomic_path(ckpt, suffix=".tmp.pt") as tmp:
        torch.save(state, tmp)


def _train_loop(
    kind: str,
    run: _Run,
    step: Callable[[torch.Tensor, torch.Generator], dict[str, torch.Tensor]],
    windows: torch.Tensor,
    epochs: int,
    samples: int,
    batch_size: int,
    seed: int,
    ckpt: Path,
    fingerprint: dict[str, Any],
    progress: bool,
    stop_after: int | None,
    log: logging.Logger,
) -> dict[str, Any]:
    """Epochs ``run.start_epoch .. epochs - 1`` of ``step`` (loss terms of one batch, whose
    ``total`` is minimised), a checkpoint after each."""
    last = epochs if stop_after is None else min(epochs, max(stop_after, run.start_epoch))
    n_batches = max(1, samples // batch_size)
    device = windows.device
    t_start = time.perf_counter()
    bar = tqdm(
        total=(last - run.start_epoch) * n_batches,
        desc=kind,
        file=sys.stderr,
        disable=not progress,
        dynamic_ncols=True,
    )
    with bar:
        for epoch in range(run.start_epoch, last):
            rng, noise_seed = _epoch_rngs(seed, kind, epoch)
            noise = torch.Generator(device=device).manual_seed(noise_seed)
            batches = epoch_batches(windows.shape[0], samples, batch_size, rng)
            sums: dict[str, float] = {}
            t_epoch = time.perf_counter()
            for i, idx in enumerate(batches):
                terms = step(windows[torch.from_numpy(idx).to(device)], noise)
                run.optimizer.zero_grad(set_to_none=True)
                terms["total"].backward()
                run.optimizer.step()
                for name, value in terms.items():
                    sums[name] = sums.get(name, 0.0) + float(value.detach())
                bar.update(1)
                bar.set_postfix(
                    epoch=epoch + 1, **{k: f"{v / (i + 1):.4g}" for k, v in sums.items()}
                )
            lr = run.optimizer.param_groups[0]["lr"]
            run.scheduler.step()
            record = {k: v / len(batches) for k, v in sums.items()}
            record["lr"] = lr
            if not math.isfinite(record["total"]):
                raise FloatingPointError(
                    f"{kind} training diverged in epoch {epoch + 1} (mean loss "
                    f"{record['total']}); lower the learning rate"
                )
            run.history.append(record)
            _save_checkpoint(ckpt, kind, run, epoch + 1, fingerprint)
            log.info(
                "%s epoch %d/%d (%.1f s): %s",
                kind,
                epoch + 1,
                epochs,
                time.perf_counter() - t_epoch,
                " ".join(f"{k} {v:.5g}" for k, v in record.items()),
            )
    return {
        "model": run.model,
        "history": run.history,
        "epochs": len(run.history),
        "finished": len(run.history) >= epochs,
        "resumed_from": run.start_epoch,
        "seconds": time.perf_counter() - t_start,
        "device": str(device),
        "checkpoint": str(ckpt),
    }


def train_cvae(
    train_windows: np.ndarray,
    cfg: TrainConfig,
    checkpoint_dir: str | os.PathLike,
    seed: int,
    progress: bool = True,
    log: logging.Logger | None = None,
    stop_after: int | None = None,
) -> dict[str, Any]:
    """Train DLow's cVAE on ``train_windows`` (N, history + future, D) float32.

    Resumes from ``checkpoint_dir/cvae_checkpoint.pt`` where it holds a run of the same
    settings, seed and data. ``stop_after``: stop after this many epochs in all (the
    checkpoint lets a later call go on), for time-boxed jobs.

    Returns a dict: ``model`` (the :class:`CVAE`, in eval mode), ``history`` (per epoch: mean
    ``total``, ``mse``, ``mse_v``, ``kld`` and the ``lr`` used), ``epochs`` (done),
    ``finished``, ``resumed_from``, ``seconds`` (this call), ``device``, ``checkpoint``.
    """
    log = log or logging.getLogger("physmotion.synthesis")
    check_windows(train_windows, cfg)
    device = resolve_device(cfg.device)
    torch.manual_seed(seed)  # the initial weights
    d = train_windows.shape[2]
    sizes = (cfg.nz, cfg.future, cfg.nh_rnn, cfg.vae_nh_mlp)
    model = CVAE(d, d, *sizes, output=cfg.cvae_output).to(device)
    fingerprint = {"config": cfg.as_dict(), "seed": seed, "data": _digest([train_windows])}
    ckpt = Path(checkpoint_dir) / "cvae_checkpoint.pt"
    run = _open_run(
        "cvae", model, cfg.vae_lr, cfg.vae_epochs, cfg.vae_epochs_fix, ckpt, fingerprint, log
    )
    model.to(device).train()
    h = cfg.history

    def step(batch: torch.Tensor, noise: torch.Generator) -> dict[str, torch.Tensor]:
        x, y = batch[:, :h], batch[:, h:]
        y_rec, mu, logvar = model(x, y, generator=noise)
        return cvae_loss(x, y, y_rec, mu, logvar, cfg.lambda_v, cfg.beta)

    windows = torch.as_tensor(train_windows, dtype=torch.float32, device=device)
    out = _train_loop(
        "cvae",
        run,
        step,
        windows,
        cfg.vae_epochs,
        cfg.vae_samples_per_epoch,
        cfg.vae_batch_size,
        seed,
        ckpt,
        fingerprint,
        progress,
        stop_after,
        log,
    )
    model.eval()
    return out


def train_dlow(
    cvae: CVAE,
    train_windows: np.ndarray,
    cfg: TrainConfig,
    checkpoint_dir: str | os.PathLike,
    seed: int,
    progress: bool = True,
    log: logging.Logger | None = None,
    stop_after: int | None = None,
) -> dict[str, Any]:
    """Train the DLow sampler on top of the frozen ``cvae`` (whose weights are not changed).

    As :func:`train_cvae` (checkpoint ``checkpoint_dir/dlow_checkpoint.pt``, which also
    records a digest of the cVAE's weights); ``history`` holds per epoch the mean ``total``,
    ``kld``, ``diversity``, ``recon`` and the ``lr``; ``model`` is the :class:`DLowSampler`.
    """
    log = log or logging.getLogger("physmotion.synthesis")
    check_windows(train_windows, cfg)
    d = train_windows.shape[2]
    if cvae.nx != d or cvae.horizon != cfg.future:
        raise InputError(
            f"train_dlow: the cVAE takes {cvae.nx} features and {cvae.horizon} future frames, "
            f"the windows have {d} and the config {cfg.future}"
        )
    device = resolve_device(cfg.device)
    torch.manual_seed(seed + 1)  # the initial weights; differ from the cVAE's stream
    sampler = DLowSampler(d, cvae.nz, cfg.nk, cfg.nh_rnn, cfg.dlow_nh_mlp).to(device)
    fingerprint = {
        "config": cfg.as_dict(),
        "seed": seed,
        "data": _digest([train_windows]),
        "cvae": _state_digest(cvae),
    }
    ckpt = Path(checkpoint_dir) / "dlow_checkpoint.pt"
    run = _open_run(
        "dlow", sampler, cfg.dlow_lr, cfg.dlow_epochs, cfg.dlow_epochs_fix, ckpt, fingerprint, log
    )
    sampler.to(device).train()
    h = cfg.history

    def step(batch: torch.Tensor, noise: torch.Generator) -> dict[str, torch.Tensor]:
        x, y = batch[:, :h], batch[:, h:]
        eps = torch.randn((x.shape[0], cvae.nz), generator=noise, device=x.device)
        z, a, b = sampler(x, eps)
        return dlow_loss(
            cvae.decode_many(x, z),
            y,
            a,
            b,
            cfg.d_scale,
            cfg.lambda_kl,
            cfg.lambda_j,
            cfg.lambda_recon,
        )

    with _frozen(cvae, device):  # gradients flow through the cVAE to z only
        windows = torch.as_tensor(train_windows, dtype=torch.float32, device=device)
        out = _train_loop(
            "dlow",
            run,
            step,
            windows,
            cfg.dlow_epochs,
            cfg.dlow_samples_per_epoch,
            cfg.dlow_batch_size,
            seed,
            ckpt,
            fingerprint,
            progress,
            stop_after,
            log,
        )
    sampler.eval()
    return out


@contextlib.contextmanager
def _frozen(model: torch.nn.Module, device: torch.device) -> Iterator[None]:
    """``model`` on ``device``, in eval mode and with no gradient to its weights, for the
    block; its device, mode and ``requires_grad`` flags are restored after it."""
    model_device = next(model.parameters()).device
    was_training = model.training
    grad_flags = [p.requires_grad for p in model.parameters()]
    model.to(device).eval()
    for p in model.parameters():
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p, flag in zip(model.parameters(), grad_flags, strict=True):
            p.requires_grad_(flag)
        model.to(model_device).train(was_training)


def _batched(fn: Callable[[slice], torch.Tensor], n: int, batch: int) -> np.ndarray:
    with torch.no_grad():
        parts = [fn(slice(i, i + batch)).cpu().numpy() for i in range(0, n, batch)]
    return np.concatenate(parts, axis=0).astype(np.float32, copy=False)


def _history_tensor(model: torch.nn.Module, history: np.ndarray, nx: int) -> torch.Tensor:
    history = np.asarray(history, dtype=np.float32)
    if history.ndim != 3 or history.shape[2] != nx or history.shape[0] == 0:
        raise InputError(f"history: shape {history.shape}, expected (N >= 1, H, {nx})")
    return torch.as_tensor(history, device=next(model.parameters()).device)


def sample_dlow(
    cvae: CVAE,
    sampler: DLowSampler,
    history: np.ndarray,
    nk: int | None = None,
    seed: int = 0,
    batch: int = 256,
) -> np.ndarray:
    """``(N, nk, F, D)`` DLow futures for ``history`` (N, H, D): one noise vector per history
    (``runtime.latent_noise((N, nz), seed)``, as the ONNX sampler), mapped by the first ``nk``
    (default all) of the sampler's maps and decoded by the cVAE."""
    nk = sampler.nk if nk is None else int(nk)
    if not 1 <= nk <= sampler.nk:
        raise InputError(f"sample_dlow: nk {nk} outside 1..{sampler.nk} (the sampler's maps)")
    x = _history_tensor(cvae, history, cvae.nx)
    eps = torch.as_tensor(latent_noise((x.shape[0], cvae.nz), seed), device=x.device)
    cvae.eval()
    sampler.eval()

    def run(s: slice) -> torch.Tensor:
        return cvae.decode_many(x[s], sampler(x[s], eps[s])[0][:, :nk])

    return _batched(run, x.shape[0], batch)


def sample_cvae_random(
    cvae: CVAE, history: np.ndarray, nk: int = 10, seed: int = 0, batch: int = 256
) -> np.ndarray:
    """``(N, nk, F, D)`` cVAE futures for ``history`` (N, H, D) with independent latents
    ``z ~ N(0, I)`` (``runtime.latent_noise((N, nk, nz), seed)``): the paper's "cVAE" rows."""
    x = _history_tensor(cvae, history, cvae.nx)
    z = torch.as_tensor(latent_noise((x.shape[0], int(nk), cvae.nz), seed), device=x.device)
    cvae.eval()

    return _batched(lambda s: cvae.decode_many(x[s], z[s]), x.shape[0], batch)


class SynthesisModels(NamedTuple):
    """What :func:`load_models` returns."""

    cvae: CVAE
    sampler: DLowSampler | None
    meta: dict[str, Any]


def save_models(
    path: str | os.PathLike,
    cvae: CVAE,
    sampler: DLowSampler | None,
    meta: Mapping[str, Any] | None = None,
) -> None:
    """Write both models (weights and constructor arguments) and JSON-able ``meta`` to one
    file, atomically; :func:`load_models` rebuilds them without a config."""

    def entry(model: torch.nn.Module) -> dict[str, Any]:
        weights = {k: v.detach().cpu() for k, v in model.state_dict().items()}
        return {"args": json.dumps(model.constructor_args), "state": weights}

    state = {
        "format": MODELS_FORMAT,
        "cvae": entry(cvae),
        "sampler": None if sampler is None else entry(sampler),
        "meta": json.dumps(dict(meta or {}), sort_keys=True, default=str),
    }
    with atomic_path(path, suffix=".tmp.pt") as tmp:
        torch.save(state, tmp)


def load_models(path: str | os.PathLike, device: str = "cpu") -> SynthesisModels:
    """The models :func:`save_models` wrote, in eval mode on ``device``."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: model file not found")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for a corrupt or foreign file
        raise InputError(f"{path}: not a readable model file ({exc})") from exc
    if not isinstance(state, dict) or state.get("format") != MODELS_FORMAT:
        raise InputError(f"{path}: not a physmotion DLow model file (format {MODELS_FORMAT})")

    def build(cls: type[torch.nn.Module], entry: dict[str, Any]) -> Any:
        model = cls(**json.loads(entry["args"]))
        model.load_state_dict(entry["state"])
        return model.to(device).eval()

    cvae = build(CVAE, state["cvae"])
    sampler = None if state["sampler"] is None else build(DLowSampler, state["sampler"])
    return SynthesisModels(cvae, sampler, json.loads(state["meta"]))

"""The DLow models: a recurrent cVAE and the DLow latent sampler (paper section 3.4, 4.3).

Yuan & Kitani, "DLow: Diversifying Latent Flows for Diverse Human Motion Prediction" (ECCV
2020), whose published architecture and losses these follow (docs/synthesis.md "Models and
training"):

* :class:`CVAE`: GRU encoders of the history ``x`` and of the future ``y``, an MLP to the
  mean and log-variance of the latent ``z``, and an autoregressive GRU decoder that predicts
  the future frame by frame from ``[encoded history, z, previous frame]``.
* :class:`DLowSampler`: a GRU encoder of the history and an MLP producing ``nk`` diagonal
  affine maps, so that one shared ``eps ~ N(0, I)`` gives ``nk`` correlated latents
  ``z_k = A_k * eps + b_k``; the frozen cVAE decodes each into one future.

Tensors are batch-first: ``(N, T, D)``. The models work on any feature size ``D``.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor, nn

from physmotion.synthesis.settings import DECODER_OUTPUTS

KL_VARIANCE_FLOOR = 1e-12
"""Floor of ``A^2`` inside the sampler's KL logarithm, so a map coefficient at exactly zero
gives a large finite loss instead of ``inf``/NaN gradients (DLow has no floor)."""


def resolve_decoder_output(output: str | None, residual: bool | None = None) -> str:
    """The decoder output mode of ``output`` and the older ``residual`` switch (true =
    ``"residual"``, false = ``"absolute"``); neither given: ``"absolute"``. ValueError for an
    unknown mode or for the two contradicting each other."""
    legacy = None if residual is None else ("residual" if residual else "absolute")
    if output is None:
        return legacy or "absolute"
    if output not in DECODER_OUTPUTS:
        raise ValueError(f"CVAE: output {output!r} not one of {', '.join(DECODER_OUTPUTS)}")
    if legacy is not None and legacy != output:
        raise ValueError(f"CVAE: residual={residual} contradicts output={output!r}")
    return output


class MLP(nn.Module):
    """Linear layers each followed by tanh (DLow's MLP); ``out_dim`` is the last width."""

    def __init__(self, in_dim: int, hidden: Sequence[int]):
        super().__init__()
        widths = [in_dim, *hidden]
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in itertools.pairwise(widths))
        self.out_dim = widths[-1]

    def forward(self, h: Tensor) -> Tensor:
        for layer in self.layers:
            h = torch.tanh(layer(h))
        return h


def _last_state(rnn: nn.GRU, seq: Tensor) -> Tensor:
    """The final hidden state ``(N, nh)`` of a one-layer, one-direction GRU over ``seq``.

    The zero initial state is built from ``seq``'s own batch size, so an ONNX export keeps the
    batch axis dynamic (an implicit state would freeze the traced batch size).
    """
    h0 = seq.new_zeros((1, seq.shape[0], rnn.hidden_size))
    _, h_last = rnn(seq, h0)
    return h_last[0]


class CVAE(nn.Module):
    """DLow's recurrent conditional VAE of a future ``y`` (N, F, ny) given a history ``x``.

    Args:
        nx: features per history frame.
        ny: features per future frame; the decoder starts from the last history frame, so
            ``ny`` must equal ``nx``.
        nz: latent size.
        horizon: future frames ``F`` the decoder produces.
        nh_rnn: GRU width of the encoders and the decoder.
        nh_mlp: widths of the tanh MLPs (encoder head, decoder output, decoder start state).
        output: what the decoder's network output ``out_t`` is (:data:`DECODER_OUTPUTS`):
            ``"absolute"`` the frame itself, ``y_t = out_t`` (DLow's published decoder);
            ``"residual"`` the change from the previous frame, ``y_t = y_{t-1} + out_t``
            (accumulates); ``"offset"`` the offset from the last history frame,
            ``y_t = x[:, -1] + out_t`` (the copy built in, no accumulation).
        residual: the older switch, kept for saved models and configs: true means
            ``output="residual"``, false ``output="absolute"``; ``None`` (default) defers to
            ``output``. A value that contradicts an explicit ``output`` raises ValueError.
    """

    def __init__(
        self,
        nx: int,
        ny: int,
        nz: int = 128,
        horizon: int = 100,
        nh_rnn: int = 128,
        nh_mlp: Sequence[int] = (300, 200),
        residual: bool | None = None,
        output: str | None = None,
    ):
        super().__init__()
        if nx != ny:
            raise ValueError(f"CVAE: nx ({nx}) must equal ny ({ny}): decoding starts at x[:, -1]")
        self.nx, self.ny, self.nz, self.horizon = int(nx), int(ny), int(nz), int(horizon)
        self.nh_rnn, self.nh_mlp = int(nh_rnn), tuple(int(w) for w in nh_mlp)
        self.output = resolve_decoder_output(output, residual)
        # encoders
        self.x_rnn = nn.GRU(nx, nh_rnn, batch_first=True)
        self.e_rnn = nn.GRU(ny, nh_rnn, batch_first=True)
        self.e_mlp = MLP(2 * nh_rnn, self.nh_mlp)
        self.e_mu = nn.Linear(self.e_mlp.out_dim, nz)
        self.e_logvar = nn.Linear(self.e_mlp.out_dim, nz)
        # decoder: its start state comes from the encoded history (DLow's use_drnn_mlp)
        self.d_start = MLP(nh_rnn, (*self.nh_mlp, nh_rnn))
        self.d_rnn = nn.GRUCell(ny + nz + nh_rnn, nh_rnn)
        self.d_mlp = MLP(nh_rnn, self.nh_mlp)
        self.d_out = nn.Linear(self.d_mlp.out_dim, ny)

    @property
    def constructor_args(self) -> dict[str, Any]:
        """The arguments that rebuild this model (saved beside its weights)."""
        return {
            "nx": self.nx,
            "ny": self.ny,
            "nz": self.nz,
            "horizon": self.horizon,
            "nh_rnn": self.nh_rnn,
            "nh_mlp": list(self.nh_mlp),
            "output": self.output,
        }

    @property
    def residual(self) -> bool:
        """Whether the decoder accumulates changes (``output == "residual"``)."""
        return self.output == "residual"

    def encode_history(self, x: Tensor) -> Tensor:
        """``(N, nh_rnn)``: the history encoder's last state."""
        return _last_state(self.x_rnn, x)

    def encode(self, x: Tensor, y: Tensor) -> tuple[Tensor, Tensor]:
        """Posterior ``q(z | x, y)``: its mean and log-variance, each ``(N, nz)``."""
        h = torch.cat((self.encode_history(x), _last_state(self.e_rnn, y)), dim=1)
        h = self.e_mlp(h)
        return self.e_mu(h), self.e_logvar(h)

    def decode(self, x: Tensor, z: Tensor) -> Tensor:
        """Future ``(N, F, ny)`` for history ``x`` (N, H, nx) and latent ``z`` (N, nz)."""
        h_x = self.encode_history(x)
        h = self.d_start(h_x)
        last = prev = x[:, -1]
        frames = []
        for _ in range(self.horizon):  # autoregressive: each frame feeds the next
            h = self.d_rnn(torch.cat((h_x, z, prev), dim=1), h)
            out = self.d_out(self.d_mlp(h))
            if self.output == "residual":
                prev = prev + out
            elif self.output == "offset":
                prev = last + out
            else:
                prev = out
            frames.append(prev)
        return torch.stack(frames, dim=1)

    def decode_many(self, x: Tensor, z: Tensor) -> Tensor:
        """Futures ``(N, K, F, ny)`` for history ``x`` (N, H, nx) and ``K`` latents per
        history ``z`` (N, K, nz), decoded as one batch of ``N K``."""
        k = z.shape[1]
        x_rep = x[:, None].expand(-1, k, -1, -1).reshape(-1, x.shape[1], x.shape[2])
        futures = self.decode(x_rep, z.reshape(-1, self.nz))
        return futures.reshape(-1, k, self.horizon, self.ny)

    def sample(
        self, x: Tensor, z: Tensor | None = None, generator: torch.Generator | None = None
    ) -> Tensor:
        """Decode ``z`` (default: one draw from the prior ``N(0, I)`` per history)."""
        if z is None:
            z = torch.randn(
                (x.shape[0], self.nz), generator=generator, device=x.device, dtype=x.dtype
            )
        return self.decode(x, z)

    def forward(
        self, x: Tensor, y: Tensor, generator: torch.Generator | None = None
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Reconstruction of ``y``, with the posterior's mean and log-variance.

        In training mode ``z`` is drawn from the posterior (reparameterised, noise from
        ``generator``); in eval mode ``z`` is the posterior mean.
        """
        mu, logvar = self.encode(x, y)
        if self.training:
            noise = torch.randn(mu.shape, generator=generator, device=mu.device, dtype=mu.dtype)
            z = mu + noise * torch.exp(0.5 * logvar)
        else:
            z = mu
        return self.decode(x, z), mu, logvar


class DLowSampler(nn.Module):
    """DLow's sampler (DLow's ``NFDiag``): ``nk`` diagonal affine maps of one shared ``eps``.

    Args:
        nx: features per history frame.
        nz: latent size of the cVAE it samples for.
        nk: samples (maps) per history.
        nh_rnn: width of the history GRU.
        nh_mlp: widths of the tanh MLP before the two linear heads.
    """

    def __init__(
        self,
        nx: int,
        nz: int = 128,
        nk: int = 10,
        nh_rnn: int = 128,
        nh_mlp: Sequence[int] = (1024, 512),
    ):
        super().__init__()
        self.nx, self.nz, self.nk, self.nh_rnn = int(nx), int(nz), int(nk), int(nh_rnn)
        self.nh_mlp = tuple(int(w) for w in nh_mlp)
        self.x_rnn = nn.GRU(nx, nh_rnn, batch_first=True)
        self.mlp = MLP(nh_rnn, self.nh_mlp)
        self.head_a = nn.Linear(self.mlp.out_dim, nz * nk)
        self.head_b = nn.Linear(self.mlp.out_dim, nz * nk)

    @property
    def constructor_args(self) -> dict[str, Any]:
        """The arguments that rebuild this model (saved beside its weights)."""
        return {
            "nx": self.nx,
            "nz": self.nz,
            "nk": self.nk,
            "nh_rnn": self.nh_rnn,
            "nh_mlp": list(self.nh_mlp),
        }

    def forward(self, x: Tensor, eps: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Latents ``z`` (N, nk, nz) for history ``x`` (N, H, nx) and ``eps`` (N, nz), with
        the maps' scales ``A`` and offsets ``b`` (each (N, nk, nz)): ``z = A * eps + b``."""
        h = self.mlp(_last_state(self.x_rnn, x))
        a = self.head_a(h).view(-1, self.nk, self.nz)
        b = self.head_b(h).view(-1, self.nk, self.nz)
        return a * eps[:, None, :] + b, a, b


def kl_to_standard_normal(mu: Tensor, logvar: Tensor) -> Tensor:
    """``sum KL(N(mu, exp(logvar)) || N(0, I))`` over all elements (a scalar)."""
    return -0.5 * torch.sum(1.0 + logvar - mu.pow(2) - logvar.exp())


def cvae_loss(
    x: Tensor,
    y: Tensor,
    y_rec: Tensor,
    mu: Tensor,
    logvar: Tensor,
    lambda_v: float = 1000.0,
    beta: float = 0.1,
) -> dict[str, Tensor]:
    """DLow's cVAE loss; each term summed over frames and features, averaged over the batch.

    ``mse = sum (y_rec - y)^2``, ``mse_v = sum (x[:, -1] - y_rec[:, 0])^2`` (continuity of
    the first predicted frame with the last history frame, DLow's ``MSE_v``),
    ``kld = KL(q(z | x, y) || N(0, I))``; ``total = mse + lambda_v mse_v + beta kld``.
    """
    n = y.shape[0]
    mse = (y_rec - y).pow(2).sum() / n
    mse_v = (x[:, -1] - y_rec[:, 0]).pow(2).sum() / n
    kld = kl_to_standard_normal(mu, logvar) / n
    total = mse + lambda_v * mse_v + beta * kld
    return {"total": total, "mse": mse, "mse_v": mse_v, "kld": kld}


def pairwise_squared_distances(samples: Tensor) -> Tensor:
    """``(N, K, K)`` squared Euclidean distances between the ``K`` samples of each row of
    ``samples`` (N, K, ...), flattened; from the Gram matrix (no square root: finite
    gradients at zero distance)."""
    flat = samples.reshape(samples.shape[0], samples.shape[1], -1)
    sq = flat.pow(2).sum(-1)
    d2 = sq[:, :, None] + sq[:, None, :] - 2.0 * flat @ flat.transpose(1, 2)
    return d2.clamp_min(0.0)


def diversity_loss(samples: Tensor, d_scale: float = 100.0) -> Tensor:
    """DLow's diversity ("joint") loss: the mean over histories and over the ``K (K - 1) / 2``
    sample pairs of ``exp(-||Y_i - Y_j||^2 / d_scale)`` for ``samples`` (N, K, F, D)."""
    k = samples.shape[1]
    i, j = torch.triu_indices(k, k, offset=1, device=samples.device)
    d2 = pairwise_squared_distances(samples)[:, i, j]
    return torch.exp(-d2 / d_scale).mean()


def best_of_k_loss(samples: Tensor, y: Tensor) -> Tensor:
    """DLow's reconstruction loss: per history, the squared error (summed over frames and
    features) of the sample closest to the truth ``y`` (N, F, D); averaged over histories."""
    err = (samples - y[:, None]).pow(2).flatten(2).sum(-1)
    return err.min(dim=1).values.mean()


def sampler_kl(a: Tensor, b: Tensor) -> Tensor:
    """``KL(N(b, diag(a^2)) || N(0, I))`` summed over latent features, averaged over all
    ``N nk`` maps (DLow's ``KLD / a.shape[0]``)."""
    var = a.pow(2)
    kl = -0.5 * torch.sum(1.0 + var.clamp_min(KL_VARIANCE_FLOOR).log() - b.pow(2) - var)
    return kl / (a.shape[0] * a.shape[1])


def dlow_loss(
    samples: Tensor,
    y: Tensor,
    a: Tensor,
    b: Tensor,
    d_scale: float = 100.0,
    lambda_kl: float = 1.0,
    lambda_j: float = 25.0,
    lambda_recon: float = 2.0,
) -> dict[str, Tensor]:
    """DLow's sampler loss for decoded ``samples`` (N, nk, F, D), truth ``y`` (N, F, D) and
    the maps ``a``, ``b`` (N, nk, nz):
    ``total = lambda_kl kld + lambda_j diversity + lambda_recon recon`` (defaults: DLow's
    Human3.6M config)."""
    kld = sampler_kl(a, b)
    div = diversity_loss(samples, d_scale)
    recon = best_of_k_loss(samples, y)
    total = lambda_kl * kld + lambda_j * div + lambda_recon * recon
    return {"total": total, "kld": kld, "diversity": div, "recon": recon}

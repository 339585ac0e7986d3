"""Cubic Hermite splines over a chunk's frames (paper section 3.2, Table 2).

"We use cubic Hermite splines where the node positions of the spline are initialized to
temporally evenly spaced frames covering the whole motion (effectively subsampling it by a
factor of 8) and the tangents are initialized according to the rule for Catmull-Rom splines.
To compute the full motion sequence, we simply query the spline at the sampling times of the
original motion sequence. We also optimize the timings Delta t_i between the spline knots but
found its inclusion to have negligible impact." Table 2: "for all of the variables that depend
on time, we are actually optimizing the parameters of their respective splines (including
tangent values)".

* **Knots** (:func:`knot_frames`): frames ``0, k, 2k, ...`` (``k = knot_every``, default 8) and
  a final knot at ``T - 1``, so the spline covers the whole chunk; the last segment is then
  ``(T - 1) mod k`` frames long (when that is not 0). ``min_tail`` can merge a short tail into
  the segment before it.
* **Segment** ``i`` (``t_i <= t <= t_(i+1)``, length ``h_i``, ``s = (t - t_i) / h_i``)::

      p(t) = h00(s) p_i + h10(s) h_i m_i + h01(s) p_(i+1) + h11(s) h_i m_(i+1)
      h00 = 2 s^3 - 3 s^2 + 1    h10 = s^3 - 2 s^2 + s
      h01 = -2 s^3 + 3 s^2       h11 = s^3 - s^2

  Knot values ``p_i`` and tangents ``m_i`` (units per frame) are free; the curve is C1 (value
  and first derivative continuous at the knots; the second derivative jumps).
* **Evaluation**: the per-frame segment index and the four weights are computed once
  (:class:`HermiteBasis`); evaluating is one gather of the two end knots of each frame's
  segment plus a weighted sum, for any trailing shape ``(K, ...)`` -> ``(T, ...)``,
  differentiable in values and tangents (and in the knot times, when they are optimised).
* **Initial tangents** (:func:`catmull_rom_tangents`): Catmull-Rom, ``(p_(i+1) - p_(i-1)) /
  (t_(i+1) - t_(i-1))`` on uniform knots; the three-point (parabola) slope at the non-uniform
  knot before a short tail; one-sided (the chord) at the two ends.
* **Rotations** (SPEC "Method constants"): splines carry *offsets* from the smoothed motion,
  zero at the start -- axis-angle offsets composed on the right, ``q_t = q_init_t exp(o_t)``
  (:func:`compose_rotation_offsets`), the heading as unwrapped yaw
  (:func:`unwrap_yaw`, :func:`root_rotation`).

See docs/splines-and-prior.md.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch

from physmotion.body.rotations import Tensor, quat_exp, quat_from_yaw, quat_mul

KNOT_EVERY = 8
"""Frames between knots (paper 3.2: "subsampling it by a factor of 8")."""

EndCondition = Literal["quadratic", "linear"]
FitMethod = Literal["sample", "lstsq"]


def knot_frames(n_frames: int, knot_every: int = KNOT_EVERY, min_tail: int = 1) -> np.ndarray:
    """Knot frames ``0, k, 2k, ..., n_frames - 1`` (int64, strictly increasing).

    A tail (frames after the last multiple of ``k``) shorter than ``min_tail`` frames is merged
    into the segment before it (the last regular knot moves to ``n_frames - 1``); the default
    ``min_tail = 1`` never merges, so every knot but the last is a multiple of ``k``.

    Raises:
        ValueError: for fewer than 2 frames or ``knot_every < 1``.
    """
    if n_frames < 2:
        raise ValueError(f"splines: need at least 2 frames, got {n_frames}")
    if knot_every < 1:
        raise ValueError(f"splines: knot_every must be >= 1, got {knot_every}")
    last = n_frames - 1
    knots = list(range(0, n_frames, knot_every))
    if knots[-1] != last:
        if last - knots[-1] < min_tail and len(knots) > 1:
            knots[-1] = last
        else:
            knots.append(last)
    return np.asarray(knots, dtype=np.int64)


@dataclass(frozen=True)
class HermiteBasis:
    """Per-sample segment indices and Hermite weights for a fixed set of knots and times.

    Attributes:
        knots: (K,) knot times (frames).
        times: (T,) sample times (frames).
        index: (T, 2) the two end knots ``(i, i + 1)`` of each sample's segment.
        weights: (T, 2, 2) ``[[h00, h_i h10], [h01, h_i h11]]`` (or their ``derivative``-th
            time derivatives): row 0 weighs knot ``i``, row 1 knot ``i + 1``; column 0 the
            value, column 1 the tangent.
        derivative: 0 (values), 1 or 2 (first / second time derivative, per frame^n).
    """

    knots: Tensor
    times: Tensor
    index: Tensor
    weights: Tensor
    derivative: int = 0

    @property
    def n_knots(self) -> int:
        return int(self.knots.shape[0])

    @property
    def n_samples(self) -> int:
        return int(self.times.shape[0])


def hermite_basis(
    knots: Tensor | np.ndarray | Sequence[float],
    times: Tensor | np.ndarray | Sequence[float] | None = None,
    derivative: int = 0,
    dtype: torch.dtype = torch.float64,
) -> HermiteBasis:
    """The :class:`HermiteBasis` of ``knots`` at ``times`` (default: every frame of the knot span).

    A time in ``[t_i, t_(i+1))`` belongs to segment ``i``; the last knot time to the last
    segment (``s = 1``). Times outside the knot span extrapolate the end segment's cubic.
    Differentiable in ``knots`` when it is a tensor that requires grad (the segment search is
    done on detached values).
    """
    kt = knots if isinstance(knots, Tensor) else torch.as_tensor(np.asarray(knots), dtype=dtype)
    kt = kt.to(dtype)
    if kt.ndim != 1 or kt.shape[0] < 2:
        raise ValueError(f"splines: need a 1-D array of at least 2 knot times, got {kt.shape}")
    if times is None:
        times = torch.arange(round(float(kt[-1] - kt[0])) + 1, dtype=dtype) + float(kt[0])
    tt = times if isinstance(times, Tensor) else torch.as_tensor(np.asarray(times), dtype=dtype)
    tt = tt.to(dtype)
    k = kt.shape[0]
    seg = torch.searchsorted(kt.detach().contiguous(), tt.detach().contiguous(), right=True) - 1
    seg = seg.clamp(0, k - 2)
    t0 = kt[seg]
    h = kt[seg + 1] - t0
    s = (tt - t0) / h
    if derivative == 0:
        s2, s3 = s * s, s * s * s
        w = [2 * s3 - 3 * s2 + 1, h * (s3 - 2 * s2 + s), -2 * s3 + 3 * s2, h * (s3 - s2)]
    elif derivative == 1:
        s2 = s * s
        w = [(6 * s2 - 6 * s) / h, 3 * s2 - 4 * s + 1, (6 * s - 6 * s2) / h, 3 * s2 - 2 * s]
    elif derivative == 2:
        w = [(12 * s - 6) / (h * h), (6 * s - 4) / h, (6 - 12 * s) / (h * h), (6 * s - 2) / h]
    else:
        raise ValueError(f"splines: derivative must be 0, 1 or 2, got {derivative}")
    weights = torch.stack(w, dim=-1).reshape(-1, 2, 2)
    return HermiteBasis(kt, tt, torch.stack([seg, seg + 1], dim=-1), weights, derivative)


def evaluate(knot_values: Tensor, tangents: Tensor, basis: HermiteBasis) -> Tensor:
    """(T, ...) spline samples from (K, ...) knot values and tangents (one gather + sum)."""
    if knot_values.shape != tangents.shape:
        raise ValueError(
            f"splines: knot values {tuple(knot_values.shape)} and tangents "
            f"{tuple(tangents.shape)} differ in shape"
        )
    if knot_values.shape[0] != basis.n_knots:
        raise ValueError(
            f"splines: {knot_values.shape[0]} knot values for a basis of {basis.n_knots} knots"
        )
    params = torch.stack([knot_values, tangents], dim=1)  # (K, 2, ...)
    ends = params.index_select(0, basis.index.reshape(-1))  # (2T, 2, ...)
    ends = ends.reshape(basis.n_samples, 2, 2, *knot_values.shape[1:])
    w = basis.weights.to(knot_values.dtype).reshape(
        basis.n_samples, 2, 2, *([1] * (knot_values.ndim - 1))
    )
    return (w * ends).sum(dim=(1, 2))


def catmull_rom_tangents(
    knot_values: Tensor, knots: Tensor | np.ndarray, end: EndCondition = "linear"
) -> Tensor:
    """(K, ...) initial tangents (per frame) of (K, ...) knot values at knot times ``knots``.

    Interior knot ``i`` (``h_i = t_(i+1) - t_i``, ``d_i = (p_(i+1) - p_i) / h_i``): the slope of
    the parabola through knots ``i - 1, i, i + 1``, ``(h_i d_(i-1) + h_(i-1) d_i) / (h_(i-1) +
    h_i)``; on uniform knots that is Catmull-Rom's ``(p_(i+1) - p_(i-1)) / (2 h)``. Ends,
    one-sided: ``"linear"`` (default) the end segment's chord slope ``m_0 = d_0``;
    ``"quadratic"`` the slope at the end knot of the parabola through the first (last) three
    knots, ``m_0 = d_0 - h_0 (d_1 - d_0) / (h_0 + h_1)`` (second order, but it amplifies noise
    more: coefficient norm 2.55 / h against 1.41 / h). Linear ends reproduce straight lines
    exactly and quadratics on every segment between two interior knots; quadratic ends
    reproduce quadratics everywhere. With 2 knots both are the chord.
    """
    kt = torch.as_tensor(np.asarray(knots) if not isinstance(knots, Tensor) else knots)
    kt = kt.to(knot_values.dtype)
    shape = (-1, *([1] * (knot_values.ndim - 1)))
    h = (kt[1:] - kt[:-1]).reshape(shape)
    d = (knot_values[1:] - knot_values[:-1]) / h  # (K-1, ...)
    if knot_values.shape[0] == 2:
        return torch.cat([d, d], dim=0)
    inner = (h[1:] * d[:-1] + h[:-1] * d[1:]) / (h[:-1] + h[1:])
    if end == "quadratic":
        first = d[:1] - h[:1] * (d[1:2] - d[:1]) / (h[:1] + h[1:2])
        last = d[-1:] + h[-1:] * (d[-1:] - d[-2:-1]) / (h[-2:-1] + h[-1:])
    elif end == "linear":
        first, last = d[:1], d[-1:]
    else:
        raise ValueError(f"splines: end must be 'quadratic' or 'linear', got {end!r}")
    return torch.cat([first, inner, last], dim=0)


def fit_knots(
    values: Tensor,
    knot_every: int = KNOT_EVERY,
    *,
    method: FitMethod = "sample",
    end: EndCondition = "linear",
    min_tail: int = 1,
) -> tuple[Tensor, Tensor]:
    """Knot values and tangents (K, ...) of a spline through (T, ...) per-frame ``values``.

    ``method="sample"`` (the paper): the values at the knot frames (:func:`knot_frames`) and
    Catmull-Rom tangents (:func:`catmull_rom_tangents`). ``"lstsq"``: values and tangents
    minimising the squared error over all T frames (a linear least-squares problem, solved by
    SVD with the minimum-norm solution, so a tangent no frame depends on -- the last knot's,
    after a 1-frame tail -- is 0).
    """
    n = values.shape[0]
    knots = knot_frames(n, knot_every, min_tail)
    if method == "sample":
        kv = values[torch.as_tensor(knots)]
        return kv, catmull_rom_tangents(kv, knots, end)
    if method != "lstsq":
        raise ValueError(f"splines: method must be 'sample' or 'lstsq', got {method!r}")
    basis = hermite_basis(knots, torch.arange(n, dtype=torch.float64))
    k = len(knots)
    design = np.zeros((n, 2 * k))
    rows = np.arange(n)
    idx = basis.index.numpy()
    w = basis.weights.numpy()
    for end_i in (0, 1):
        np.add.at(design, (rows, idx[:, end_i]), w[:, end_i, 0])
        np.add.at(design, (rows, k + idx[:, end_i]), w[:, end_i, 1])
    y = values.detach().to(torch.float64).reshape(n, -1).numpy()
    sol, *_ = np.linalg.lstsq(design, y, rcond=None)
    sol = torch.as_tensor(sol, dtype=values.dtype).reshape(2, k, *values.shape[1:])
    return sol[0], sol[1]


def spline_approximation(values: Tensor, knot_every: int = KNOT_EVERY) -> Tensor:
    """(T, ...) the least-squares spline (``fit_knots(method="lstsq")``) of (T, ...) values."""
    kv, tg = fit_knots(values, knot_every, method="lstsq")
    basis = hermite_basis(knot_frames(values.shape[0], knot_every), dtype=values.dtype)
    return evaluate(kv, tg, basis)


def moved_knots(knots: Tensor, interval_log_scale: Tensor) -> Tensor:
    """(K,) knot times with interval ``i`` scaled by ``exp(u_i)``, then all intervals rescaled so
    that the first and last knot stay where they are (the paper's knot timings ``Delta t_i``).

    Strictly increasing for any finite ``u``; ``u = 0`` returns ``knots``; differentiable in
    ``u``.
    """
    h = (knots[1:] - knots[:-1]) * torch.exp(interval_log_scale)
    h = h * ((knots[-1] - knots[0]) / h.sum())
    return torch.cat([knots[:1], knots[0] + torch.cumsum(h, 0)])


class HermiteSpline(torch.nn.Module):
    """A spline over the frames ``0 .. n_frames - 1`` with optimisable knots and tangents.

    Parameters: ``knot_values`` and ``tangents`` (K, ...); with ``time_offsets`` also
    ``interval_log_scale`` (K - 1,), the paper's knot timings ``Delta t_i``: interval ``i``
    becomes ``h_i exp(u_i)``, all rescaled so that the knots still span ``[0, T - 1]`` (the end
    knots stay put and the order is kept for any ``u``); ``u = 0`` is the default placement.
    Without time offsets the basis is computed once (a buffer); with them, at every call.
    Calling the module returns the (T, ...) samples (or their ``derivative``-th time
    derivative, per frame^n).
    """

    knot_values: torch.nn.Parameter
    tangents: torch.nn.Parameter

    def __init__(
        self,
        knot_values: Tensor,
        tangents: Tensor,
        knots: np.ndarray | Sequence[int],
        time_offsets: bool = False,
    ):
        super().__init__()
        knots = np.asarray(knots)
        if knot_values.shape[0] != len(knots):
            raise ValueError(f"splines: {knot_values.shape[0]} knot values for {len(knots)} knots")
        dtype = knot_values.dtype
        self.n_frames = int(knots[-1]) + 1
        self.knot_values = torch.nn.Parameter(knot_values.detach().clone())
        self.tangents = torch.nn.Parameter(tangents.detach().clone().to(dtype))
        self.register_buffer("knots", torch.as_tensor(knots, dtype=dtype))
        self.register_buffer("frames", torch.arange(self.n_frames, dtype=dtype))
        basis = hermite_basis(self.knots, self.frames, dtype=dtype)
        self.register_buffer("index", basis.index)
        self.register_buffer("weights", basis.weights)
        self.interval_log_scale: torch.nn.Parameter | None = None
        if time_offsets:
            self.interval_log_scale = torch.nn.Parameter(torch.zeros(len(knots) - 1, dtype=dtype))

    @classmethod
    def from_samples(
        cls,
        values: Tensor,
        knot_every: int = KNOT_EVERY,
        *,
        method: FitMethod = "sample",
        end: EndCondition = "linear",
        min_tail: int = 1,
        time_offsets: bool = False,
    ) -> HermiteSpline:
        """A spline initialised from (T, ...) per-frame values (:func:`fit_knots`)."""
        kv, tg = fit_knots(values, knot_every, method=method, end=end, min_tail=min_tail)
        knots = knot_frames(values.shape[0], knot_every, min_tail)
        return cls(kv, tg, knots, time_offsets)

    @classmethod
    def zeros(
        cls,
        n_frames: int,
        shape: Sequence[int] = (),
        knot_every: int = KNOT_EVERY,
        *,
        dtype: torch.dtype = torch.float64,
        min_tail: int = 1,
        time_offsets: bool = False,
    ) -> HermiteSpline:
        """A spline that is 0 everywhere: the offsets of an unchanged initial motion."""
        knots = knot_frames(n_frames, knot_every, min_tail)
        z = torch.zeros(len(knots), *shape, dtype=dtype)
        return cls(z, z, knots, time_offsets)

    @property
    def n_knots(self) -> int:
        return int(self.knots.shape[0])

    def knot_times(self) -> Tensor:
        """(K,) knot times in frames (moved by ``interval_log_scale`` when optimised)."""
        if self.interval_log_scale is None:
            return self.knots
        return moved_knots(self.knots, self.interval_log_scale)

    def basis(self, derivative: int = 0) -> HermiteBasis:
        """The basis at every frame (the cached one for fixed knots and ``derivative = 0``)."""
        if self.interval_log_scale is None and derivative == 0:
            return HermiteBasis(self.knots, self.frames, self.index, self.weights)
        return hermite_basis(self.knot_times(), self.frames, derivative, self.knots.dtype)

    def forward(self, derivative: int = 0) -> Tensor:
        return evaluate(self.knot_values, self.tangents, self.basis(derivative))


# --- rotation offsets --------------------------------------------------------------------------


def compose_rotation_offsets(q_init: Tensor, offset_aa: Tensor) -> Tensor:
    """``q_init * exp(offset)``: (..., 4) rotations changed by (..., 3) axis-angle offsets.

    The offset acts in the rotated (child) frame, on the right, so a zero offset (the spline's
    initial state) leaves the smoothed motion exactly as it is, and small offsets are small
    rotations about the joint's own axes. ``quat_exp`` is smooth at 0.
    """
    return quat_mul(q_init, quat_exp(offset_aa.to(q_init.dtype)))


def unwrap_yaw(yaw_delta: Tensor) -> Tensor:
    """(T,) unwrapped heading ``psi_t = sum_(tau <= t) dpsi_tau`` from the smooth stage's
    ``root/yaw_delta`` (section 3.2: ``theta_root_t = (sum_tau dtheta_yaw_tau) * theta_xy_t``)."""
    return torch.cumsum(yaw_delta, dim=0)


def root_rotation(yaw: Tensor, xy_quat: Tensor, xy_offset: Tensor | None = None) -> Tensor:
    """(T, 4) root rotations ``yaw(psi_t) * q_xy_t * exp(o_t)`` (section 3.2's root).

    Args:
        yaw: (T,) unwrapped heading, rad (:func:`unwrap_yaw`; add a yaw-offset spline to it).
        xy_quat: (T, 4) the smoothed tilt (``root/xy_quat``).
        xy_offset: (T, 3) axis-angle offsets of the tilt (right-multiplied), or (T, 2) for
            tilt-only offsets about the root's own x and y axes (z = 0); ``None`` for none.
    """
    q = quat_mul(quat_from_yaw(yaw.to(xy_quat.dtype)), xy_quat)
    if xy_offset is None:
        return q
    if xy_offset.shape[-1] == 2:
        xy_offset = torch.cat([xy_offset, torch.zeros_like(xy_offset[..., :1])], dim=-1)
    return compose_rotation_offsets(q, xy_offset)

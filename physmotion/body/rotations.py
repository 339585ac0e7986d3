"""Quaternion and rotation utilities (torch, batched over any leading dimensions).

Quaternions are (w, x, y, z), unit norm, acting on column vectors: ``v' = q v q*``.
All functions are differentiable and safe at angle 0 (the exp/log maps use series there).
"""

from __future__ import annotations

import numpy as np
import torch

Tensor = torch.Tensor


def as_tensor(x: np.ndarray | Tensor, dtype: torch.dtype = torch.float64) -> Tensor:
    """A torch tensor view of ``x`` in ``dtype`` (float64 by default)."""
    if isinstance(x, Tensor):
        return x.to(dtype)
    return torch.as_tensor(np.asarray(x), dtype=dtype)


def quat_identity(*shape: int, dtype: torch.dtype = torch.float64) -> Tensor:
    q = torch.zeros(*shape, 4, dtype=dtype)
    q[..., 0] = 1.0
    return q


def quat_normalize(q: Tensor, eps: float = 1e-12) -> Tensor:
    return q / torch.sqrt((q * q).sum(-1, keepdim=True) + eps)


def quat_conj(q: Tensor) -> Tensor:
    return torch.cat([q[..., :1], -q[..., 1:]], dim=-1)


def quat_mul(a: Tensor, b: Tensor) -> Tensor:
    """Hamilton product ``a * b`` (apply ``b`` first, then ``a``)."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        dim=-1,
    )


def quat_rotate(q: Tensor, v: Tensor) -> Tensor:
    """Rotate vectors ``v`` (..., 3) by unit quaternions ``q`` (..., 4)."""
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * torch.linalg.cross(u, v, dim=-1)
    return v + w * t + torch.linalg.cross(u, t, dim=-1)


def quat_to_matrix(q: Tensor) -> Tensor:
    """(..., 4) unit quaternions to (..., 3, 3) rotation matrices."""
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(*q.shape[:-1], 3, 3)


def matrix_to_quat(m: Tensor) -> Tensor:
    """(..., 3, 3) rotation matrices to unit quaternions with w >= 0 (Shepperd's method)."""
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    # Four candidate quaternions, each well conditioned when its component is the largest.
    cand = torch.stack(
        [
            torch.stack(
                [
                    1 + m00 + m11 + m22,
                    m[..., 2, 1] - m[..., 1, 2],
                    m[..., 0, 2] - m[..., 2, 0],
                    m[..., 1, 0] - m[..., 0, 1],
                ],
                -1,
            ),
            torch.stack(
                [
                    m[..., 2, 1] - m[..., 1, 2],
                    1 + m00 - m11 - m22,
                    m[..., 0, 1] + m[..., 1, 0],
                    m[..., 0, 2] + m[..., 2, 0],
                ],
                -1,
            ),
            torch.stack(
                [
                    m[..., 0, 2] - m[..., 2, 0],
                    m[..., 0, 1] + m[..., 1, 0],
                    1 - m00 + m11 - m22,
                    m[..., 1, 2] + m[..., 2, 1],
                ],
                -1,
            ),
            torch.stack(
                [
                    m[..., 1, 0] - m[..., 0, 1],
                    m[..., 0, 2] + m[..., 2, 0],
                    m[..., 1, 2] + m[..., 2, 1],
                    1 - m00 - m11 + m22,
                ],
                -1,
            ),
        ],
        dim=-2,
    )
    diag = torch.stack([m00 + m11 + m22, m00, m11, m22], -1)
    best = diag.argmax(-1, keepdim=True)
    q = torch.gather(cand, -2, best[..., None].expand(*best.shape[:-1], 1, 4)).squeeze(-2)
    q = quat_normalize(q)
    return torch.where(q[..., :1] < 0, -q, q)


def quat_exp(axis_angle: Tensor) -> Tensor:
    """Axis-angle vectors (..., 3) to unit quaternions; smooth at zero."""
    theta2 = (axis_angle * axis_angle).sum(-1, keepdim=True)
    theta = torch.sqrt(theta2 + 1e-30)
    small = theta2 < 1e-12
    # sin(theta/2)/theta with its Taylor series near 0.
    k = torch.where(small, 0.5 - theta2 / 48.0, torch.sin(0.5 * theta) / theta)
    w = torch.where(small, 1.0 - theta2 / 8.0, torch.cos(0.5 * theta))
    return torch.cat([w, k * axis_angle], dim=-1)


def quat_log(q: Tensor) -> Tensor:
    """Unit quaternions to axis-angle vectors (..., 3), angle in [0, pi]; smooth at zero."""
    q = torch.where(q[..., :1] < 0, -q, q)
    v = q[..., 1:]
    s2 = (v * v).sum(-1, keepdim=True)
    s = torch.sqrt(s2 + 1e-30)
    w = q[..., :1].clamp(-1.0, 1.0)
    small = s2 < 1e-12
    # angle / sin(angle/2) with its series near 0 (angle = 2 atan2(s, w)).
    k = torch.where(
        small,
        2.0 / w.clamp_min(1e-12) * (1.0 - s2 / (3.0 * w * w).clamp_min(1e-12)),
        2.0 * torch.atan2(s, w) / s,
    )
    return k * v


def quat_between(a: Tensor, b: Tensor, eps: float = 1e-12) -> Tensor:
    """Minimal rotation taking direction ``a`` onto direction ``b`` (both (..., 3)).

    Antiparallel inputs get a rotation by pi about an axis perpendicular to ``a``.
    """
    a = a / torch.linalg.norm(a, dim=-1, keepdim=True).clamp_min(eps)
    b = b / torch.linalg.norm(b, dim=-1, keepdim=True).clamp_min(eps)
    w = 1.0 + (a * b).sum(-1, keepdim=True)
    xyz = torch.linalg.cross(a, b, dim=-1)
    # Antiparallel: pick any axis orthogonal to a.
    helper = torch.where(
        a[..., :1].abs() < 0.9,
        torch.tensor([1.0, 0.0, 0.0], dtype=a.dtype).expand_as(a),
        torch.tensor([0.0, 1.0, 0.0], dtype=a.dtype).expand_as(a),
    )
    ortho = torch.linalg.cross(a, helper, dim=-1)
    anti = w < 1e-9
    q = torch.where(anti, torch.cat([torch.zeros_like(w), ortho], -1), torch.cat([w, xyz], -1))
    return quat_normalize(q)


def quat_make_continuous(q: Tensor, dim: int = 0) -> Tensor:
    """Flip signs along ``dim`` (time) so consecutive quaternions have a positive dot product."""
    q = q.transpose(dim, 0)
    dots = (q[1:] * q[:-1]).sum(-1)
    flips = torch.cumprod(torch.where(dots < 0, -1.0, 1.0).to(q.dtype), dim=0)
    out = torch.cat([q[:1], q[1:] * flips[..., None]], dim=0)
    return out.transpose(0, dim)


def quat_from_yaw(yaw: Tensor) -> Tensor:
    """Rotations by ``yaw`` radians about +z."""
    half = 0.5 * yaw
    zero = torch.zeros_like(half)
    return torch.stack([torch.cos(half), zero, zero, torch.sin(half)], dim=-1)


def heading_yaw(q: Tensor, forward: tuple[float, float, float] = (0.0, -1.0, 0.0)) -> Tensor:
    """Yaw (radians about +z) of the body's forward axis (rest forward is -y).

    Zero for the rest heading; undefined only when the forward axis points straight up/down.
    """
    f = quat_rotate(q, torch.tensor(forward, dtype=q.dtype).expand(*q.shape[:-1], 3))
    return torch.atan2(f[..., 0], -f[..., 1])


def split_yaw(q: Tensor) -> tuple[Tensor, Tensor]:
    """Split ``q = yaw(z) * q_xy`` into its heading yaw angle and the rest (a tilt)."""
    yaw = heading_yaw(q)
    q_xy = quat_mul(quat_conj(quat_from_yaw(yaw)), q)
    return yaw, q_xy


def kabsch(source: Tensor, target: Tensor, weights: Tensor | None = None) -> Tensor:
    """Rotation matrices R (..., 3, 3) minimising sum_i w_i ||R source_i - target_i||^2.

    ``source`` and ``target`` are (..., N, 3) vectors (not re-centred).
    """
    if weights is None:
        weights = torch.ones(source.shape[:-1], dtype=source.dtype)
    h = torch.einsum("...n,...ni,...nj->...ij", weights.expand(source.shape[:-1]), target, source)
    u, _, vt = torch.linalg.svd(h)
    d = torch.sign(torch.linalg.det(u @ vt))
    diag = torch.ones(*d.shape, 3, dtype=source.dtype)
    diag[..., 2] = d
    return u @ torch.diag_embed(diag) @ vt

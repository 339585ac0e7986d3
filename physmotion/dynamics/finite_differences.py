"""Generalised velocities and accelerations from sampled motion (paper supplementary A).

The paper differentiates q(t) with

    qd_t = (q_{t+1} - q_t) / dt,        qdd_t = (qd_{t+1} - qd_t) / dt,

"a finite difference scheme that corresponds to implicit integration". The scheme
``"paper"`` (the default) pairs them with the state at t+1: frame n gets

    v_n = (q_n - q_{n-1}) / dt                          (backward difference, O(dt))
    a_n = (v_{n+1} - v_n) / dt                          (q_{n+1} - 2 q_n + q_{n-1}, O(dt^2))

so ``q_n = q_{n-1} + dt v_n`` (implicit in v) and ``v_{n+1} = v_n + dt a_n``: semi-implicit
(symplectic) Euler. Its error is O(dt), from the velocity. ``"central"`` uses
v_n = (q_{n+1} - q_{n-1}) / (2 dt) with the same a_n, O(dt^2).

On the rotation group, "q_n - q_{n-1}" is the body-frame increment log(R_{n-1}^T R_n) (the
same vector in frame n-1 and frame n), for the root and for every ball joint (local
rotations), which gives the body-frame angular velocities of physmotion.dynamics.rnea. The root's
linear velocity is the position difference expressed in the root frame of frame n,
R_n^T (p_n - p_{n-1}) / dt, and its acceleration the component-wise difference of those
body-frame velocities (pinocchio's free-flyer convention, d/dt of R^T p-dot). For
``"central"``, the linear acceleration is R_n^T (p_{n+1} - 2 p_n + p_{n-1}) / dt^2 - w x v.

End frames: both schemes need a neighbour on each side, so frames 1 .. T-2 get (q, v, a);
the first and the last frame get none (``MotionDerivatives.frames`` lists the frames kept).
Everything is vectorised over frames and differentiable.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch

from physmotion.body.rotations import quat_conj, quat_log, quat_mul, quat_rotate

Tensor = torch.Tensor
Scheme = Literal["paper", "central"]


@dataclass
class MotionDerivatives:
    """The states with their generalised velocities and accelerations.

    Attributes:
        root_pos: (T', 3), root_quat: (T', 4), local_quat: (T', 23, 4): q at the kept frames.
        v: (T', 75) generalised velocities (layout of physmotion.dynamics.rnea).
        a: (T', 75) generalised accelerations.
        frames: (T',) indices of the kept frames in the input (1 .. T-2).
    """

    root_pos: Tensor
    root_quat: Tensor
    local_quat: Tensor
    v: Tensor
    a: Tensor
    frames: Tensor


def log_increments(q: Tensor) -> Tensor:
    """log(R_{n-1}^T R_n) for consecutive quaternions along axis 0: (T-1, ..., 3).

    The body-frame rotation increments of (T, ..., 4) quaternions (w, x, y, z). For the local
    rotations the same tensor is the input of the smoothness loss's angular accelerations
    (``losses.angular_acceleration``): a caller that needs both computes it once and passes it
    to each (``local_increments`` of :func:`finite_differences`).
    """
    return quat_log(quat_mul(quat_conj(q[:-1]), q[1:]))


def finite_differences(
    root_pos: Tensor,
    root_quat: Tensor,
    local_quat: Tensor,
    fps: float,
    *,
    scheme: Scheme = "paper",
    local_increments: Tensor | None = None,
) -> MotionDerivatives:
    """v and a of a sampled motion by supplementary A's finite differences (module docstring).

    Args:
        root_pos: (T, 3) world root positions, metres.
        root_quat: (T, 4) root orientations (w, x, y, z).
        local_quat: (T, 23, 4) joint rotations relative to their parents.
        fps: frames per second (dt = 1 / fps).
        scheme: "paper" (semi-implicit Euler pairing, O(dt)) or "central" (O(dt^2)).
        local_increments: ``log_increments(local_quat)`` (T-1, 23, 3) if the caller already
            has it (it is not recomputed; it must be of this ``local_quat``).

    Returns:
        MotionDerivatives for frames 1 .. T-2.
    """
    t = root_pos.shape[0]
    if t < 3:
        raise ValueError(f"finite differences need at least 3 frames, got {t}")
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps}")
    if scheme not in ("paper", "central"):
        raise ValueError(f"scheme must be 'paper' or 'central', got {scheme!r}")
    dt = 1.0 / fps
    phi0 = log_increments(root_quat)  # (T-1, 3): increment n-1 -> n, index n-1
    if local_increments is None:
        local_increments = log_increments(local_quat)
    elif tuple(local_increments.shape) != (t - 1, *local_quat.shape[1:-1], 3):
        raise ValueError(
            f"local_increments: expected shape {(t - 1, *local_quat.shape[1:-1], 3)}, "
            f"got {tuple(local_increments.shape)}"
        )
    phij = local_increments.reshape(t - 1, -1)  # (T-1, 69)
    dp = root_pos[1:] - root_pos[:-1]  # (T-1, 3)
    rot_n = quat_conj(root_quat[1:-1])  # R_n^T for the kept frames n = 1 .. T-2
    if scheme == "paper":
        # v_n for n = 1 .. T-1, all in the frame of n; a_n = (v_{n+1} - v_n) / dt
        lin = quat_rotate(quat_conj(root_quat[1:]), dp) / dt
        vel = torch.cat((lin, phi0 / dt, phij / dt), dim=1)  # (T-1, 75)
        v = vel[:-1]
        a = (vel[1:] - vel[:-1]) / dt
    else:
        rot_lin = torch.cat((dp[1:] + dp[:-1], dp[1:] - dp[:-1]), dim=0)
        r2 = torch.cat((rot_n, rot_n), dim=0)
        lin = quat_rotate(r2, rot_lin)
        v_lin = lin[: t - 2] / (2 * dt)
        inc_fwd = torch.cat((phi0[1:], phij[1:]), dim=1)  # increment n -> n+1
        inc_bwd = torch.cat((phi0[:-1], phij[:-1]), dim=1)  # increment n-1 -> n
        v_rot = (inc_fwd + inc_bwd) / (2 * dt)
        a_rot = (inc_fwd - inc_bwd) / (dt * dt)
        # d/dt (R^T p') = R^T p'' - w x (R^T p')
        a_lin = lin[t - 2 :] / (dt * dt) - torch.linalg.cross(v_rot[:, :3], v_lin, dim=-1)
        v = torch.cat((v_lin, v_rot), dim=1)
        a = torch.cat((a_lin, a_rot), dim=1)
    return MotionDerivatives(
        root_pos=root_pos[1:-1],
        root_quat=root_quat[1:-1],
        local_quat=local_quat[1:-1],
        v=v,
        a=a,
        frames=torch.arange(1, t - 1),
    )

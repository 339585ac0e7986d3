"""Component-wise 3-vector and 3x3-matrix algebra for the batched dynamics.

The inverse dynamics (physmotion.dynamics.rnea) works on fields of small vectors and matrices over
(bodies, frames). PyTorch on a CPU is slow at tiny trailing dimensions (a cross product or a
3x3 matrix-vector product over a trailing axis of size 3 runs several times slower than the
same flops as plain element-wise ops, and broadcasting over middle axes is slow too), so a
field is kept as its separate components:

* ``Vec``: a tuple of 3 tensors (x, y, z), each of shape ``batch`` (usually (bodies, T)),
* ``Mat``: a tuple of 9 tensors, row-major (m00, m01, m02, m10, ..., m22).

Every product is then a few same-shape element-wise ops on contiguous slabs
(``torch.addcmul`` fuses a multiply and an add), and autograd never has to scatter gradients
back into a stacked tensor. Components broadcast like tensors (a per-body constant is
(bodies, 1)). Featherstone's spatial vectors are kept as pairs of ``Vec`` (angular, linear),
never as 6x6 matrices.
"""

from __future__ import annotations

import torch

Tensor = torch.Tensor
Vec = tuple[Tensor, ...]  # 3 components
Mat = tuple[Tensor, ...]  # 9 components, row-major


def add(a: Vec, b: Vec) -> Vec:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def sub(a: Vec, b: Vec) -> Vec:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def scale(s: Tensor | float, a: Vec) -> Vec:
    return (s * a[0], s * a[1], s * a[2])


def cross(a: Vec, b: Vec) -> Vec:
    """Cross product ``a x b``."""
    a0, a1, a2 = a
    b0, b1, b2 = b
    return (
        torch.addcmul(a1 * b2, a2, b1, value=-1.0),
        torch.addcmul(a2 * b0, a0, b2, value=-1.0),
        torch.addcmul(a0 * b1, a1, b0, value=-1.0),
    )


def matvec(m: Mat, v: Vec) -> Vec:
    """``m @ v``."""
    v0, v1, v2 = v
    return (
        torch.addcmul(torch.addcmul(m[0] * v0, m[1], v1), m[2], v2),
        torch.addcmul(torch.addcmul(m[3] * v0, m[4], v1), m[5], v2),
        torch.addcmul(torch.addcmul(m[6] * v0, m[7], v1), m[8], v2),
    )


def matvec_t(m: Mat, v: Vec) -> Vec:
    """``m^T @ v``."""
    v0, v1, v2 = v
    return (
        torch.addcmul(torch.addcmul(m[0] * v0, m[3], v1), m[6], v2),
        torch.addcmul(torch.addcmul(m[1] * v0, m[4], v1), m[7], v2),
        torch.addcmul(torch.addcmul(m[2] * v0, m[5], v1), m[8], v2),
    )


def matmul(a: Mat, b: Mat) -> Mat:
    """``a @ b``."""
    out = []
    for i in range(3):
        a0, a1, a2 = a[3 * i], a[3 * i + 1], a[3 * i + 2]
        for j in range(3):
            out.append(torch.addcmul(torch.addcmul(a0 * b[j], a1, b[3 + j]), a2, b[6 + j]))
    return tuple(out)


def stack(x: tuple[Tensor, ...]) -> Tensor:
    """Components -> one tensor with the component axis first."""
    return torch.stack(x)


def unstack(x: Tensor) -> tuple[Tensor, ...]:
    """One tensor with the component axis first -> its components (views)."""
    return x.unbind(0)


def quat_to_matrix(w: Tensor, x: Tensor, y: Tensor, z: Tensor) -> Mat:
    """Unit quaternion components (w, x, y, z) to a rotation matrix.

    Same formula as physmotion.body.rotations.quat_to_matrix (``1 - 2 (y^2 + z^2)`` on the
    diagonal).
    """
    x2, y2, z2 = x + x, y + y, z + z
    xx, yy, zz = x * x2, y * y2, z * z2
    xy, xz, yz = x * y2, x * z2, y * z2
    wx, wy, wz = w * x2, w * y2, w * z2
    return (
        1.0 - yy - zz,
        xy - wz,
        xz + wy,
        xy + wz,
        1.0 - xx - zz,
        yz - wx,
        xz - wy,
        yz + wx,
        1.0 - xx - yy,
    )

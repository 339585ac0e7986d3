"""The kinematic tree as arrays, and the per-evaluation state the dynamics algorithms share.

The structure is constant and computed once at import (pinocchio's ``Model``): the tree
levels (all joints of one depth are a contiguous slice of the SMPL order), how each level
reaches its parents (``GATHER``), the (24 x 24) ancestor matrices whose products sum over
ancestors or subtrees (``const``), and which ankle each contact point hangs from. The state
of one evaluation (``Prepared``, from ``prepare``) holds the rotations and the body model as
(angular, linear) components split into levels, frames last (physmotion.dynamics.spatial).

Private to physmotion.dynamics (physmotion.dynamics.rnea, physmotion.dynamics.composite).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from physmotion.body import skeleton
from physmotion.body.contacts import CONTACT_ANKLE
from physmotion.body.mass import BodyParams
from physmotion.dynamics.spatial import Mat, Vec, add, matmul, matvec, matvec_t, quat_to_matrix

Tensor = torch.Tensor

NUM_JOINTS = skeleton.NUM_JOINTS

# --- the tree, precomputed once ---------------------------------------------------------------

_PARENTS_NP = np.asarray(skeleton.PARENTS)
_DEPTHS = skeleton.depths()
if np.any(np.diff(_DEPTHS) < 0):  # pragma: no cover - the SMPL joint order is depth-sorted
    raise RuntimeError("physmotion.dynamics needs the joints sorted by depth (SMPL order)")
# Level k is the contiguous joint slice [start, stop): all joints at depth k.
LEVEL_SLICES: list[tuple[int, int]] = [(int(lv[0]), int(lv[-1]) + 1) for lv in skeleton.levels()]
# For each level k >= 1, the parent of each of its joints as an index into level k - 1.
_LEVEL_PARENT_LOCAL: list[Tensor] = [torch.zeros(0, dtype=torch.int64)] + [
    torch.as_tensor(_PARENTS_NP[s:e] - LEVEL_SLICES[k - 1][0], dtype=torch.int64)
    for k, (s, e) in enumerate(LEVEL_SLICES)
    if k > 0
]


def _ancestor_matrix() -> np.ndarray:
    """(24, 24) A[i, j] = 1 where body j is body i or one of its ancestors (the root too)."""
    anc = np.zeros((NUM_JOINTS, NUM_JOINTS))
    for i in range(NUM_JOINTS):
        j = i
        while j >= 0:
            anc[i, j] = 1.0
            j = int(_PARENTS_NP[j])
    return anc


_ANCESTORS_NP = _ancestor_matrix()
_CONTACT_ANKLE_IDX = torch.as_tensor(CONTACT_ANKLE, dtype=torch.int64)
_ANCESTORS_OF_PARENT_NP = np.zeros_like(_ANCESTORS_NP)  # row i: the ancestors of i's parent
_ANCESTORS_OF_PARENT_NP[1:] = _ANCESTORS_NP[_PARENTS_NP[1:]]
_CONSTANTS_NP = {
    "anc": _ANCESTORS_NP,
    "anc_par": _ANCESTORS_OF_PARENT_NP,
    # (24, 8): body j is contact i's ankle or one of the ankle's ancestors
    "chains": _ANCESTORS_NP[list(CONTACT_ANKLE)].T.copy(),
}
_CONST_CACHE: dict[tuple[str, torch.dtype], Tensor] = {}


def const(name: str, dtype: torch.dtype) -> Tensor:
    key = (name, dtype)
    if key not in _CONST_CACHE:
        _CONST_CACHE[key] = torch.as_tensor(_CONSTANTS_NP[name], dtype=dtype)
    return _CONST_CACHE[key]


# --- levels: gather from parents, scatter onto them -----------------------------------------

# How a level reaches its parents' rows in the level above: every parent is the single root
# ("broadcast": the (1, T) root components broadcast), the parents are the level above in
# order ("identity"), or an index tensor for index_select / index_add.
_BROADCAST, _IDENTITY = "broadcast", "identity"


def _gather_plan(k: int) -> str | Tensor:
    idx = _LEVEL_PARENT_LOCAL[k]
    s, e = LEVEL_SLICES[k - 1]
    if e - s == 1:
        return _BROADCAST
    if len(idx) == e - s and bool((idx == torch.arange(e - s)).all()):
        return _IDENTITY
    return idx


GATHER: list[str | Tensor] = [_IDENTITY] + [_gather_plan(k) for k in range(1, len(LEVEL_SLICES))]
_LEVEL_SIZES = [e - s for s, e in LEVEL_SLICES]


def gather(comps: tuple[Tensor, ...], plan: str | Tensor) -> tuple[Tensor, ...]:
    """The parents' rows of per-level components, one row per child."""
    if isinstance(plan, str):
        return comps
    return tuple(c.index_select(0, plan) for c in comps)


def scatter_add(
    parent: tuple[Tensor, ...], child: tuple[Tensor, ...], plan: str | Tensor
) -> tuple[Tensor, ...]:
    """Add every child's row onto its parent's row (the transpose of ``gather``)."""
    if plan is _IDENTITY:
        return tuple(p + c for p, c in zip(parent, child, strict=True))
    if plan is _BROADCAST:
        return tuple(p + c.sum(0, keepdim=True) for p, c in zip(parent, child, strict=True))
    assert isinstance(plan, Tensor)
    return tuple(p.index_add(0, plan, c) for p, c in zip(parent, child, strict=True))


def levels(comps: tuple[Tensor, ...]) -> list[tuple[Tensor, ...]]:
    """Split (24, ...) per-body components into the tree levels (views)."""
    split = [c.split(_LEVEL_SIZES, dim=0) for c in comps]
    return [tuple(sp[k] for sp in split) for k in range(len(_LEVEL_SIZES))]


@dataclass
class Prepared:
    """Inputs as components (physmotion.dynamics.spatial), split into tree levels, frames last.

    Per-body rows run over the 24 bodies (level 0 = the root). ``rot[k]`` holds the local
    rotations r_j of level k's joints (``rot[0]`` is the root orientation R_0, (1, T)).
    """

    rot: list[Mat]
    mass_all: Tensor  # (24, 1)
    com_all: Vec  # (24, 1)
    inertia_all: Mat  # (24, 1)
    mass: list[Tensor]  # (n, 1)
    com: list[Vec]  # (n, 1) centre of mass in the body frame
    inertia: list[Mat]  # (n, 1) about the centre of mass, body frame
    offsets: list[Vec]  # (n, 1) joint offset in the parent frame


def prepare(root_quat: Tensor, local_quat: Tensor, body: BodyParams) -> Prepared:
    dt = root_quat.dtype
    quats = torch.cat((root_quat[:, None], local_quat), dim=1)  # (T, 24, 4)
    rot = quat_to_matrix(*quats.permute(2, 1, 0).contiguous().unbind(0))
    mass = body.mass.to(dt)[:, None]
    com = body.com.to(dt).T[:, :, None].unbind(0)
    inertia = body.inertia.to(dt).reshape(NUM_JOINTS, 9).T[:, :, None].unbind(0)
    return Prepared(
        rot=levels(rot),
        mass_all=mass,
        com_all=com,
        inertia_all=inertia,
        mass=[m[0] for m in levels((mass,))],
        com=levels(com),
        inertia=levels(inertia),
        offsets=levels(body.offsets.to(dt).T[:, :, None].unbind(0)),
    )


def angular_vecs(x: Tensor) -> Vec:
    """Angular part of a (T, 75) generalised vector as (24, T) components: row 0 the root's
    angular velocity (acceleration), rows 1..23 the ball joints'."""
    t = x.shape[0]
    return x[:, 3:].reshape(t, NUM_JOINTS, 3).permute(2, 1, 0).contiguous().unbind(0)


def linear_vec(x: Tensor) -> Vec:
    """The root's linear part of a (T, 75) generalised vector, components (1, T)."""
    return x[:, :3].T.contiguous()[:, None].unbind(0)


def to_generalised(root_force: Vec, angular: Vec) -> Tensor:
    """(T, 75) from the root force (1, T) and (24, T) angular components (root torque first)."""
    t = angular[0].shape[-1]
    ang = torch.stack(angular).permute(2, 1, 0).reshape(t, 3 * NUM_JOINTS)
    return torch.cat((torch.cat(root_force, dim=0).T, ang), dim=1)


def cat_levels(levels: list[tuple[Tensor, ...]]) -> tuple[Tensor, ...]:
    return tuple(torch.cat(c, dim=0) for c in zip(*levels, strict=True))


def root_frame_kinematics(p: Prepared, t: int) -> tuple[Mat, Vec]:
    """Forward kinematics relative to the root frame, level by level.

    Returns every body's orientation R_0^T R_j (identity for the root) and joint j's offset
    from its parent in root coordinates, e_j = R_0^T R_parent o_j (zero for the root), as
    (24, T) components. Joint positions relative to the root are tree sums of e.
    """
    dt = p.mass[0].dtype
    eye = torch.eye(3, dtype=dt).reshape(9, 1, 1).expand(9, 1, t).unbind(0)
    rot_levels: list[tuple[Tensor, ...]] = [eye]
    e_levels: list[tuple[Tensor, ...]] = [tuple(torch.zeros(3, 1, t, dtype=dt).unbind(0))]
    for k in range(1, len(LEVEL_SLICES)):
        r, o = p.rot[k], p.offsets[k]
        if k == 1:  # children of the root: R_0^T R_j = r_j, offsets unrotated
            rot_levels.append(r)
            e_levels.append(tuple(c.expand(c.shape[0], t) for c in o))
            continue
        rp: Mat = gather(rot_levels[k - 1], GATHER[k])
        rot_levels.append(matmul(rp, r))
        e_levels.append(matvec(rp, o))
    return cat_levels(rot_levels), cat_levels(e_levels)


def tree_sum(matrix: Tensor, x: Vec) -> Vec:
    """``matrix @ x`` per component: sums over ancestors (or subtrees) along the body axis."""
    return (matrix @ x[0], matrix @ x[1], matrix @ x[2])


def contact_points_root(rot: Mat, pos: Vec, contact_offsets: Tensor) -> Vec:
    """Contact points relative to the root joint, root coordinates, components (8, T)."""
    rot_a = tuple(c.index_select(0, _CONTACT_ANKLE_IDX) for c in rot)
    pos_a = tuple(c.index_select(0, _CONTACT_ANKLE_IDX) for c in pos)
    co = contact_offsets.to(pos[0].dtype).T[:, :, None].unbind(0)
    return add(pos_a, matvec(rot_a, co))


def contact_forces_root(rot0: Mat, forces: Tensor) -> Vec:
    """World contact forces (T, 8, 3) as root-frame components (8, T): R_0^T f."""
    return matvec_t(rot0, forces.permute(2, 1, 0).contiguous().unbind(0))


def total(x: Vec) -> Vec:
    """Sum over the body axis, components (1, T)."""
    return (x[0].sum(0, keepdim=True), x[1].sum(0, keepdim=True), x[2].sum(0, keepdim=True))

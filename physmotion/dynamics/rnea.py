"""Differentiable inverse dynamics of the 24-body human (paper section 3.3.1, eq. 2-3).

Model: body 0 (pelvis) is the root with a free-floating 6-DoF joint; bodies 1..23 hang from
their parents (physmotion.body.skeleton.PARENTS) on ball (spherical, 3-DoF) joints. Body ``j`` is
rigidly attached to joint ``j`` (physmotion.body.mass.BodyParams). Everything is batched over the
T frames at once (no loop over frames); ``rnea`` and the forward kinematics walk the tree
level by level (all joints of one depth in one op), the fast ``root_residual`` path sums
over ancestors with (24 x 24) matrix products. Public API:

* ``rnea``: generalised forces of eq. 2 (Featherstone's recursive Newton-Euler algorithm),
* ``contact_jacobian_transpose``: J^T f of the 8 foot contact forces (eq. 3),
* ``root_residual``: eq. 3's residual on the unactuated root, N and N m and per kg (by
  default through a fused C kernel with a hand-derived adjoint, physmotion.dynamics._kernel,
  when a C compiler is available; else in torch),
* ``validate_inputs``, ``kernel_available``, ``tune_malloc``; finite differences:
  physmotion.dynamics.finite_differences.

Conventions (docs/dynamics.md; they are pinocchio's free-flyer + spherical conventions):

* Configuration: ``root_pos`` (T, 3) world, ``root_quat`` (T, 4) root orientation R_0 in the
  world, ``local_quat`` (T, 23, 4) rotation r_j of joint j relative to its parent
  (R_j = R_parent r_j). Quaternions (w, x, y, z).
* Generalised velocity ``v`` and acceleration ``a``, (T, 75) = 6 + 23 x 3:
  ``[v_lin (3), omega (3), u_1 (3), ..., u_23 (3)]`` where ``v_lin = R_0^T d(root_pos)/dt``
  and ``omega`` (R_0^T R_0' = [omega]x) are the root's linear and angular velocity in the
  root (body) frame, and ``u_j`` (r_j^T r_j' = [u_j]x) is joint j's angular velocity relative
  to its parent in joint j's own (child) frame. ``a`` is the component-wise time derivative
  of ``v`` (for the root: d/dt of the body-frame velocities, *not* the classical
  acceleration ``R_0^T d^2(root_pos)/dt^2 = a_lin + omega x v_lin``).
* Generalised force (T, 75) in the same layout: ``[F (3), N (3), tau_1 (3), ..., tau_23]``:
  the root wrench (force, and torque about the root joint) in the root frame, then every
  ball joint's torque (the torque the parent exerts on the child across the joint) in the
  child's frame.
* Gravity ``g`` m/s^2 along world -z.

Featherstone's spatial vectors (RBDA, 2008) are carried as pairs of 3-vectors (angular,
linear) in component-first layout (physmotion.dynamics.spatial); there are no 6x6 matrices.
"""

from __future__ import annotations

import ctypes
import ctypes.util
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch

from physmotion.body import skeleton
from physmotion.body.contacts import CONTACT_ANKLE, NUM_CONTACTS
from physmotion.body.mass import BodyParams
from physmotion.dynamics import _kernel
from physmotion.dynamics.spatial import (
    Mat,
    Vec,
    add,
    cross,
    matmul,
    matvec,
    matvec_t,
    quat_to_matrix,
    scale,
    sub,
)

Tensor = torch.Tensor

GRAVITY = 9.81  # m/s^2, along world -z
NUM_JOINTS = skeleton.NUM_JOINTS
NV = 6 + 3 * (NUM_JOINTS - 1)  # 75 generalised velocity / force coordinates
QUAT_NORM_TOL = 1e-3

# --- the tree, precomputed once ---------------------------------------------------------------

_PARENTS_NP = np.asarray(skeleton.PARENTS)
_DEPTHS = skeleton.depths()
if np.any(np.diff(_DEPTHS) < 0):  # pragma: no cover - the SMPL joint order is depth-sorted
    raise RuntimeError("physmotion.dynamics.rnea needs the joints sorted by depth (SMPL order)")
# Level k is the contiguous joint slice [start, stop): all joints at depth k.
_LEVEL_SLICES: list[tuple[int, int]] = [(int(lv[0]), int(lv[-1]) + 1) for lv in skeleton.levels()]
# For each level k >= 1, the parent of each of its joints as an index into level k - 1.
_LEVEL_PARENT_LOCAL: list[Tensor] = [torch.zeros(0, dtype=torch.int64)] + [
    torch.as_tensor(_PARENTS_NP[s:e] - _LEVEL_SLICES[k - 1][0], dtype=torch.int64)
    for k, (s, e) in enumerate(_LEVEL_SLICES)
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


def _const(name: str, dtype: torch.dtype) -> Tensor:
    key = (name, dtype)
    if key not in _CONST_CACHE:
        _CONST_CACHE[key] = torch.as_tensor(_CONSTANTS_NP[name], dtype=dtype)
    return _CONST_CACHE[key]


# --- input validation -------------------------------------------------------------------------


def _check_tensor(name: str, x: object, shape: tuple[int, ...], dtype: torch.dtype | None) -> None:
    if not isinstance(x, Tensor):
        raise ValueError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if x.dtype not in (torch.float32, torch.float64):
        raise ValueError(f"{name} must be float32 or float64, got {x.dtype}")
    if dtype is not None and x.dtype != dtype:
        raise ValueError(f"{name} is {x.dtype} but root_pos is {dtype}; use one dtype")
    if tuple(x.shape) != shape:
        raise ValueError(f"{name} must have shape {shape}, got {tuple(x.shape)}")
    if not bool(torch.isfinite(x).all()):
        raise ValueError(f"{name} contains NaN or inf")


def _check_quat(name: str, q: Tensor, tol: float) -> None:
    err = float((torch.linalg.vector_norm(q, dim=-1) - 1.0).abs().max()) if q.numel() else 0.0
    if err > tol:
        raise ValueError(f"{name} must hold unit quaternions (|q| - 1 up to {tol}), off by {err}")


def validate_inputs(
    root_pos: Tensor,
    root_quat: Tensor,
    local_quat: Tensor,
    body: BodyParams,
    *,
    v: Tensor | None = None,
    a: Tensor | None = None,
    forces: Tensor | None = None,
    quat_tol: float = QUAT_NORM_TOL,
) -> None:
    """Raise ValueError on wrong shapes or dtypes, NaN/inf values or non-unit quaternions.

    Called by every public function here unless it gets ``validate=False`` (the optimisation
    loop, once its inputs are known good). Runs without autograd; costs a few reductions.
    """
    with torch.no_grad():
        if not isinstance(root_pos, Tensor) or root_pos.ndim != 2:
            raise ValueError("root_pos must be a (T, 3) torch.Tensor")
        t = root_pos.shape[0]
        if t < 1:
            raise ValueError("need at least one frame (T >= 1)")
        _check_tensor("root_pos", root_pos, (t, 3), None)
        dt = root_pos.dtype
        _check_tensor("root_quat", root_quat, (t, 4), dt)
        _check_tensor("local_quat", local_quat, (t, NUM_JOINTS - 1, 4), dt)
        _check_quat("root_quat", root_quat, quat_tol)
        _check_quat("local_quat", local_quat, quat_tol)
        if v is not None:
            _check_tensor("v", v, (t, NV), dt)
        if a is not None:
            _check_tensor("a", a, (t, NV), dt)
        if forces is not None:
            _check_tensor("forces", forces, (t, NUM_CONTACTS, 3), dt)
        if not isinstance(body, BodyParams):
            raise ValueError(f"body must be a BodyParams, got {type(body).__name__}")
        _check_tensor("body.offsets", body.offsets, (NUM_JOINTS, 3), None)
        _check_tensor("body.mass", body.mass, (NUM_JOINTS,), None)
        _check_tensor("body.com", body.com, (NUM_JOINTS, 3), None)
        _check_tensor("body.inertia", body.inertia, (NUM_JOINTS, 3, 3), None)
        _check_tensor("body.contact_offsets", body.contact_offsets, (NUM_CONTACTS, 3), None)
        if not bool((body.mass > 0).all()):
            raise ValueError("body.mass must be positive for every body")


# --- shared pieces ----------------------------------------------------------------------------

# How a level reaches its parents' rows in the level above: every parent is the single root
# ("broadcast": the (1, T) root components broadcast), the parents are the level above in
# order ("identity"), or an index tensor for index_select / index_add.
_BROADCAST, _IDENTITY = "broadcast", "identity"


def _gather_plan(k: int) -> str | Tensor:
    idx = _LEVEL_PARENT_LOCAL[k]
    s, e = _LEVEL_SLICES[k - 1]
    if e - s == 1:
        return _BROADCAST
    if len(idx) == e - s and bool((idx == torch.arange(e - s)).all()):
        return _IDENTITY
    return idx


_GATHER: list[str | Tensor] = [_IDENTITY] + [_gather_plan(k) for k in range(1, len(_LEVEL_SLICES))]
_LEVEL_SIZES = [e - s for s, e in _LEVEL_SLICES]


def _gather(comps: tuple[Tensor, ...], plan: str | Tensor) -> tuple[Tensor, ...]:
    """The parents' rows of per-level components, one row per child."""
    if isinstance(plan, str):
        return comps
    return tuple(c.index_select(0, plan) for c in comps)


def _scatter_add(
    parent: tuple[Tensor, ...], child: tuple[Tensor, ...], plan: str | Tensor
) -> tuple[Tensor, ...]:
    """Add every child's row onto its parent's row (the transpose of ``_gather``)."""
    if plan is _IDENTITY:
        return tuple(p + c for p, c in zip(parent, child, strict=True))
    if plan is _BROADCAST:
        return tuple(p + c.sum(0, keepdim=True) for p, c in zip(parent, child, strict=True))
    assert isinstance(plan, Tensor)
    return tuple(p.index_add(0, plan, c) for p, c in zip(parent, child, strict=True))


def _levels(comps: tuple[Tensor, ...]) -> list[tuple[Tensor, ...]]:
    """Split (24, ...) per-body components into the tree levels (views)."""
    split = [c.split(_LEVEL_SIZES, dim=0) for c in comps]
    return [tuple(sp[k] for sp in split) for k in range(len(_LEVEL_SIZES))]


@dataclass
class _Prepared:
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


def _prepare(root_quat: Tensor, local_quat: Tensor, body: BodyParams) -> _Prepared:
    dt = root_quat.dtype
    quats = torch.cat((root_quat[:, None], local_quat), dim=1)  # (T, 24, 4)
    rot = quat_to_matrix(*quats.permute(2, 1, 0).contiguous().unbind(0))
    mass = body.mass.to(dt)[:, None]
    com = body.com.to(dt).T[:, :, None].unbind(0)
    inertia = body.inertia.to(dt).reshape(NUM_JOINTS, 9).T[:, :, None].unbind(0)
    return _Prepared(
        rot=_levels(rot),
        mass_all=mass,
        com_all=com,
        inertia_all=inertia,
        mass=[m[0] for m in _levels((mass,))],
        com=_levels(com),
        inertia=_levels(inertia),
        offsets=_levels(body.offsets.to(dt).T[:, :, None].unbind(0)),
    )


def _angular_vecs(x: Tensor) -> Vec:
    """Angular part of a (T, 75) generalised vector as (24, T) components: row 0 the root's
    angular velocity (acceleration), rows 1..23 the ball joints'."""
    t = x.shape[0]
    return x[:, 3:].reshape(t, NUM_JOINTS, 3).permute(2, 1, 0).contiguous().unbind(0)


def _linear_vec(x: Tensor) -> Vec:
    """The root's linear part of a (T, 75) generalised vector, components (1, T)."""
    return x[:, :3].T.contiguous()[:, None].unbind(0)


def _to_generalised(root_force: Vec, angular: Vec) -> Tensor:
    """(T, 75) from the root force (1, T) and (24, T) angular components (root torque first)."""
    t = angular[0].shape[-1]
    ang = torch.stack(angular).permute(2, 1, 0).reshape(t, 3 * NUM_JOINTS)
    return torch.cat((torch.cat(root_force, dim=0).T, ang), dim=1)


def _cat_levels(levels: list[tuple[Tensor, ...]]) -> tuple[Tensor, ...]:
    return tuple(torch.cat(c, dim=0) for c in zip(*levels, strict=True))


def _root_frame_kinematics(p: _Prepared, t: int) -> tuple[Mat, Vec]:
    """Forward kinematics relative to the root frame, level by level.

    Returns every body's orientation R_0^T R_j (identity for the root) and joint j's offset
    from its parent in root coordinates, e_j = R_0^T R_parent o_j (zero for the root), as
    (24, T) components. Joint positions relative to the root are tree sums of e.
    """
    dt = p.mass[0].dtype
    eye = torch.eye(3, dtype=dt).reshape(9, 1, 1).expand(9, 1, t).unbind(0)
    rot_levels: list[tuple[Tensor, ...]] = [eye]
    e_levels: list[tuple[Tensor, ...]] = [tuple(torch.zeros(3, 1, t, dtype=dt).unbind(0))]
    for k in range(1, len(_LEVEL_SLICES)):
        r, o = p.rot[k], p.offsets[k]
        if k == 1:  # children of the root: R_0^T R_j = r_j, offsets unrotated
            rot_levels.append(r)
            e_levels.append(tuple(c.expand(c.shape[0], t) for c in o))
            continue
        rp: Mat = _gather(rot_levels[k - 1], _GATHER[k])
        rot_levels.append(matmul(rp, r))
        e_levels.append(matvec(rp, o))
    return _cat_levels(rot_levels), _cat_levels(e_levels)


def _tree_sum(matrix: Tensor, x: Vec) -> Vec:
    """``matrix @ x`` per component: sums over ancestors (or subtrees) along the body axis."""
    return (matrix @ x[0], matrix @ x[1], matrix @ x[2])


def _contact_points_root(rot: Mat, pos: Vec, contact_offsets: Tensor) -> Vec:
    """Contact points relative to the root joint, root coordinates, components (8, T)."""
    rot_a = tuple(c.index_select(0, _CONTACT_ANKLE_IDX) for c in rot)
    pos_a = tuple(c.index_select(0, _CONTACT_ANKLE_IDX) for c in pos)
    co = contact_offsets.to(pos[0].dtype).T[:, :, None].unbind(0)
    return add(pos_a, matvec(rot_a, co))


def _contact_forces_root(rot0: Mat, forces: Tensor) -> Vec:
    """World contact forces (T, 8, 3) as root-frame components (8, T): R_0^T f."""
    return matvec_t(rot0, forces.permute(2, 1, 0).contiguous().unbind(0))


# --- Featherstone's RNEA ----------------------------------------------------------------------


def _body_force(
    mass: Tensor, com: Vec, inertia: Mat, om: Vec, vl: Vec, al: Vec, acc: Vec
) -> tuple[Vec, Vec]:
    """Featherstone's f_i = I_i a_i + v_i x* I_i v_i (RBDA eq. 5.9), in body coordinates.

    v_i = [om; vl] and a_i = [al; acc] (angular; linear). The spatial inertia of a body with
    ``mass`` m, centre of mass c and rotational inertia I_c about it (RBDA eq. 2.63) is
    applied without forming it: I [w; v] = [I_c w + c x m (v + w x c); m (v + w x c)], and
    [w; v] x* [n; f] = [w x n + v x f; w x f]. Returns (n_i, f_i): the moment about the body
    origin and the force.
    """
    h_lin = scale(mass, add(vl, cross(om, com)))  # linear momentum  m (v + w x c)
    ia_lin = scale(mass, add(acc, cross(al, com)))  # linear part of I a
    h_ang = add(matvec(inertia, om), cross(com, h_lin))  # angular momentum about the origin
    f = add(ia_lin, cross(om, h_lin))
    n = add(add(matvec(inertia, al), cross(com, ia_lin)), add(cross(om, h_ang), cross(vl, h_lin)))
    return n, f


def rnea(
    root_pos: Tensor,
    root_quat: Tensor,
    local_quat: Tensor,
    v: Tensor,
    a: Tensor,
    body: BodyParams,
    *,
    gravity: float = GRAVITY,
    validate: bool = True,
) -> Tensor:
    """Generalised forces tau = M(q) a + C(q, v) v + g(q) of paper eq. 2 (no contacts).

    Featherstone's recursive Newton-Euler algorithm (RBDA Table 5.1) in body coordinates,
    batched over frames, one tree level per step. ``root_pos`` does not enter (the dynamics
    are translation invariant) but is validated for a uniform signature.

    Args:
        root_pos, root_quat, local_quat: the configuration q (module docstring).
        v, a: (T, 75) generalised velocities and accelerations (module docstring).
        body: the body model.
        gravity: magnitude of g along world -z, m/s^2.
        validate: check shapes, finiteness and quaternion norms (raise ValueError).

    Returns:
        (T, 75) generalised forces [root force (3), root torque (3), joint torques (69)], N
        and N m, root part in the root frame, joint torques in each child's frame.
    """
    if validate:
        validate_inputs(root_pos, root_quat, local_quat, body, v=v, a=a)
    p = _prepare(root_quat, local_quat, body)
    # angular velocities / accelerations per level: the root's w_0, then qd_j of the joints
    qd, qdd = _levels(_angular_vecs(v)), _levels(_angular_vecs(a))
    vl0, acc0 = _linear_vec(v), _linear_vec(a)

    # ---- forward pass (RBDA Table 5.1, first loop) -----------------------------------------
    # Level 0, the floating root: v_0 = S_0 qd_0 with S_0 = 1 (6x6, body coordinates) and
    # a_0 = X_0,world (-a_g) + S_0 qdd_0: gravity enters as a fictitious upward acceleration
    # of the base, -a_g = R_0^T (0, 0, g), the third row of R_0 times g.
    r0 = p.rot[0]
    om0, al0 = qd[0], qdd[0]
    acc0 = add(acc0, (gravity * r0[6], gravity * r0[7], gravity * r0[8]))
    n0, f0 = _body_force(p.mass[0], p.com[0], p.inertia[0], om0, vl0, al0, acc0)
    states = [om0 + vl0 + al0 + acc0]  # per level: (w, v, alpha, a) components
    forces = [n0 + f0]  # per level: (n, f) components
    for k in range(1, len(_LEVEL_SLICES)):
        r, o = p.rot[k], p.offsets[k]  # r_j (E_j = r_j^T), joint position in parent frame
        par = _gather(states[k - 1], _GATHER[k])
        om_p, vl_p, al_p, acc_p = par[0:3], par[3:6], par[6:9], par[9:12]
        uj, udj = qd[k], qdd[k]
        # v_j = X_j v_parent + S_j qd_j, S_j = [1; 0] (ball joint, child frame), with the
        # motion transform X_j = [E 0; -E [o]x E]:  X [w; v] = [E w; E (v + w x o)]
        om = add(matvec_t(r, om_p), uj)
        vl = matvec_t(r, add(vl_p, cross(om_p, o)))
        # a_j = X_j a_parent + S_j qdd_j + v_j x S_j qd_j  (c_j = v_j x S_j qd_j, S_j const);
        # [w; v] x [u; 0] = [w x u; v x u]
        al = add(add(matvec_t(r, al_p), udj), cross(om, uj))
        acc = add(matvec_t(r, add(acc_p, cross(al_p, o))), cross(vl, uj))
        # f_j = I_j a_j + v_j x* I_j v_j (no external forces: J^T f is applied separately)
        nj, fj = _body_force(p.mass[k], p.com[k], p.inertia[k], om, vl, al, acc)
        states.append(om + vl + al + acc)
        forces.append(nj + fj)

    # ---- backward pass (RBDA Table 5.1, second loop), deepest level first ------------------
    torques: list[tuple[Tensor, ...]] = [()] * len(_LEVEL_SLICES)
    for k in range(len(_LEVEL_SLICES) - 1, 0, -1):
        nk, fk = forces[k][0:3], forces[k][3:6]
        torques[k] = nk  # tau_j = S_j^T f_j: the angular part, child frame
        # f_parent += X_j^* f_j with X^* = [E^T  [o]x E^T; 0  E^T]:  [r n + o x r f; r f]
        r, o = p.rot[k], p.offsets[k]
        rf = matvec(r, fk)
        to_parent = add(matvec(r, nk), cross(o, rf)) + rf
        forces[k - 1] = _scatter_add(forces[k - 1], to_parent, _GATHER[k])
    # tau_0 = S_0^T f_0 = f_0: the root wrench [n_0; f_0], reported as (force, torque)
    torques[0] = forces[0][0:3]
    return _to_generalised(forces[0][3:6], _cat_levels(torques))


# --- contact forces ---------------------------------------------------------------------------


def contact_jacobian_transpose(
    root_pos: Tensor,
    root_quat: Tensor,
    local_quat: Tensor,
    forces: Tensor,
    body: BodyParams,
    *,
    validate: bool = True,
) -> Tensor:
    """J^T f of paper eq. 3: world contact forces mapped onto the generalised forces.

    Contact point i (physmotion.body.contacts; left 4 on the left ankle, right 4 on the right)
    sits at x_i = p_ankle + R_ankle c_i with c_i = ``body.contact_offsets[i]``. Its virtual
    power f_i . x_i' splits over the generalised velocities as

    * root: [R_0^T sum_i f_i ; R_0^T sum_i (x_i - p_0) x f_i] (force, torque about the root),
    * ball joint j: R_j^T sum_{i below j} (x_i - p_j) x f_i, for the joints on the leg
      chains (hip, knee, ankle); zero elsewhere.

    Args:
        forces: (T, 8, 3) world contact forces, N.

    Returns:
        (T, 75) generalised forces in the layout of ``rnea``.
    """
    if validate:
        validate_inputs(root_pos, root_quat, local_quat, body, forces=forces)
    t = root_pos.shape[0]
    dt = root_pos.dtype
    p = _prepare(root_quat, local_quat, body)
    rot, e = _root_frame_kinematics(p, t)
    pos = _tree_sum(_const("anc", dt), e)  # joint positions relative to the root
    x = _contact_points_root(rot, pos, body.contact_offsets)
    f = _contact_forces_root(p.rot[0], forces)
    chains = _const("chains", dt)  # (24, 8): body j is contact i's ankle or above it
    # every body's sum_{i below j} (x_i - p_j) x f_i, then in the body's own frame
    moment = sub(_tree_sum(chains, cross(x, f)), cross(pos, _tree_sum(chains, f)))
    tau = matvec_t(rot, moment)
    return _to_generalised(tuple(c.sum(0, keepdim=True) for c in f), tau)


# --- the root residual of eq. 3 ---------------------------------------------------------------


@dataclass
class RootResidual:
    """The unactuated part of ``tau_rnea - J^T f`` (paper eq. 3), per frame.

    Attributes:
        wrench: (T, 6) [force (N), torque about the root joint (N m)] in the root frame.
        per_kg: (T, 6) the same divided by the total body mass (N/kg = m/s^2, N m/kg).
    """

    wrench: Tensor
    per_kg: Tensor

    @property
    def force(self) -> Tensor:
        return self.wrench[:, :3]

    @property
    def torque(self) -> Tensor:
        return self.wrench[:, 3:]


def _total(x: Vec) -> Vec:
    """Sum over the body axis, components (1, T)."""
    return (x[0].sum(0, keepdim=True), x[1].sum(0, keepdim=True), x[2].sum(0, keepdim=True))


def _root_wrench_composite(
    root_quat: Tensor,
    local_quat: Tensor,
    v: Tensor,
    a: Tensor,
    forces: Tensor | None,
    body: BodyParams,
    gravity: float,
) -> Tensor:
    """Root row of the RNEA (minus J^T f) from the whole body's momentum rate, (T, 6).

    The RNEA's backward pass adds every body's Newton-Euler wrench, transported to the
    root, into the root row. So without a backward recursion, in root coordinates and about
    the root joint: F = sum_k m_k (a_c,k - g) and
    N = sum_k [I_k alpha_k + w_k x I_k w_k + c_k x m_k (a_c,k - g)], the rate of change of
    the whole body's spatial momentum minus gravity. Velocities and accelerations are tree
    sums over ancestors (a (24 x 24) matrix product each), with w_j = R_j qd_j (for the root
    its own angular velocity): w_i = sum_j w_j, alpha_i = sum_j (w_par(j) x w_j + R_j qdd_j),
    and joint origins accelerate as a_i = a_0 + sum_j (alpha_par x e_j + w_par x (w_par x e_j)).

    Why this is the RNEA's root row: Featherstone's f_k = I_k a_k + v_k x* I_k v_k (gravity
    as a base acceleration) is body k's rate of change of spatial momentum minus its weight,
    and the backward pass sums X_0k^* f_k over all bodies into f_0; expressed at the root
    that sum is exactly the F and N above (docs/dynamics.md).
    """
    t = v.shape[0]
    dt = v.dtype
    p = _prepare(root_quat, local_quat, body)
    anc, anc_par = _const("anc", dt), _const("anc_par", dt)
    rot, e = _root_frame_kinematics(p, t)  # R_0^T R_j and offsets e_j, (24, T) each
    qd, qdd = _angular_vecs(v), _angular_vecs(a)  # row 0: the root's w_0, alpha_0
    v0, a0 = _linear_vec(v), _linear_vec(a)
    om0: Vec = v[:, 3:6].T.contiguous()[:, None].unbind(0)
    acc0 = add(a0, cross(om0, v0))  # root classical acceleration: a_lin + w x v_lin
    w = matvec(rot, qd)  # R_j qd_j in root coordinates (row 0: the root's own w_0)
    wd = matvec(rot, qdd)
    om, om_par = _tree_sum(anc, w), _tree_sum(anc_par, w)  # bodies', and their parents'
    t_al = add(cross(om_par, w), wd)
    al, al_par = _tree_sum(anc, t_al), _tree_sum(anc_par, t_al)
    s_acc = add(cross(al_par, e), cross(om_par, cross(om_par, e)))
    acc = add(_tree_sum(anc, s_acc), acc0)  # joint origins' classical accelerations
    pos = _tree_sum(anc, e)  # joint positions relative to the root
    d = matvec(rot, p.com_all)  # COM offsets in root coordinates
    acc_c = add(acc, add(cross(al, d), cross(om, cross(om, d))))  # COM accelerations
    com = add(pos, d)
    # rotational part I_k alpha_k + w_k x I_k w_k, evaluated in body coordinates
    wb, ab = matvec_t(rot, om), matvec_t(rot, al)
    iw = matvec(p.inertia_all, wb)
    nb = add(matvec(p.inertia_all, ab), cross(wb, iw))
    m = p.mass_all
    force = _total(scale(m, acc_c))
    torque = _total(add(matvec(rot, nb), scale(m, cross(com, acc_c))))
    first_moment = _total(scale(m, com))
    r0 = p.rot[0]
    g_r = (-gravity * r0[6], -gravity * r0[7], -gravity * r0[8])  # g in root coordinates
    force = sub(force, scale(m.sum(), g_r))
    torque = sub(torque, cross(first_moment, g_r))
    if forces is not None:
        x = _contact_points_root(rot, pos, body.contact_offsets)
        f = _contact_forces_root(r0, forces)
        force = sub(force, _total(f))
        torque = sub(torque, _total(cross(x, f)))
    return torch.cat(force + torque, dim=0).T


def root_residual(
    root_pos: Tensor,
    root_quat: Tensor,
    local_quat: Tensor,
    v: Tensor,
    a: Tensor,
    forces: Tensor | None,
    body: BodyParams,
    *,
    gravity: float = GRAVITY,
    method: Literal["auto", "kernel", "composite", "rnea"] = "auto",
    validate: bool = True,
) -> RootResidual:
    """The root residual of paper eq. 3: (tau_rnea - J^T f) on the 6 unactuated root DoF.

    The actuated ball joints absorb their rows (the optimal B f_a of eq. 3 equals them), so
    only the root wrench remains. Methods (mathematically identical; tests check 1e-10):

    * ``"kernel"``: the fused C kernel of physmotion.dynamics._kernel (forward and a
      hand-derived adjoint, frame by frame; computes in float64, float32 inputs are cast);
      ``ValueError`` when it is unavailable (no C compiler, or ``PHYSMOTION_NO_KERNEL=1``);
    * ``"composite"``: torch, from the whole body's momentum rate without a backward
      recursion (``_root_wrench_composite``);
    * ``"rnea"``: torch, the root rows of ``rnea - contact_jacobian_transpose``;
    * ``"auto"`` (default): ``"kernel"`` when ``kernel_available()``, else ``"composite"``.

    Args:
        forces: (T, 8, 3) world contact forces (N) or None for no contact.

    Returns:
        RootResidual (wrench (T, 6) in N and N m, root frame; per_kg).
    """
    if validate:
        validate_inputs(root_pos, root_quat, local_quat, body, v=v, a=a, forces=forces)
    if method == "auto":
        method = "kernel" if kernel_available() else "composite"
    if method == "kernel":
        if not kernel_available():
            raise ValueError(
                "root_residual(method='kernel'): the compiled kernel is unavailable "
                f"({_kernel.unavailable_reason()}); use method='composite'"
            )
        wrench = _kernel.root_wrench(
            skeleton.PARENTS, CONTACT_ANKLE, root_quat, local_quat, v, a, forces,
            body.mass, body.com, body.inertia, body.offsets, body.contact_offsets, gravity,
        )  # fmt: skip
    elif method == "composite":
        wrench = _root_wrench_composite(root_quat, local_quat, v, a, forces, body, gravity)
    elif method == "rnea":
        tau = rnea(root_pos, root_quat, local_quat, v, a, body, gravity=gravity, validate=False)
        wrench = tau[:, :6]
        if forces is not None:
            jtf = contact_jacobian_transpose(
                root_pos, root_quat, local_quat, forces, body, validate=False
            )
            wrench = wrench - jtf[:, :6]
    else:
        raise ValueError(f"method must be 'auto', 'kernel', 'composite' or 'rnea', got {method!r}")
    return RootResidual(wrench=wrench, per_kg=wrench / body.mass.to(wrench.dtype).sum())


def root_residual_affine(
    root_pos: Tensor,
    root_quat: Tensor,
    local_quat: Tensor,
    v: Tensor,
    a: Tensor,
    body: BodyParams,
    *,
    gravity: float = GRAVITY,
    method: Literal["auto", "kernel", "composite", "rnea"] = "auto",
) -> tuple[Tensor, Tensor]:
    """``(r0, J)`` with ``root_residual(..., forces).wrench = r0 + J forces`` for one motion.

    The root residual is affine in the contact forces (``tau - J^T f``, with J of the motion
    alone), so a fit that changes only the forces, or a solver for the best forces, needs
    these two once: r0 (T, 6) the wrench without forces, J (T, 6, 24) its derivative in the
    frame's (8, 3) forces flattened point-major (exact; one forward and 6 backward passes of
    ``root_residual``, whose frames are independent). Detached; inputs are not validated.
    """
    shape = (v.shape[0], NUM_CONTACTS, 3)
    zero = torch.zeros(shape, dtype=v.dtype, device=v.device, requires_grad=True)
    with torch.enable_grad():
        wrench = root_residual(
            root_pos, root_quat, local_quat, v, a, zero, body,
            gravity=gravity, method=method, validate=False,
        ).wrench  # fmt: skip
        rows = [
            torch.autograd.grad(wrench[:, c].sum(), zero, retain_graph=c < 5)[0] for c in range(6)
        ]
    jacobian = torch.stack([r.reshape(r.shape[0], -1) for r in rows], dim=1)
    return wrench.detach(), jacobian.detach()


def kernel_available() -> bool:
    """Whether ``root_residual(method="kernel")`` can run: the fused C kernel compiled and
    loaded (it is compiled on the first call, ~1 s, then cached; physmotion.dynamics._kernel).
    """
    return _kernel.available()


# --- allocator tuning (optional) --------------------------------------------------------------


def tune_malloc(threshold_bytes: int = 32 << 20) -> bool:
    """Stop glibc from returning the dynamics' temporaries to the OS after every op.

    Every op here allocates a fresh tensor of ~0.1-1 MB at T = 2000. glibc serves blocks
    above its mmap threshold with fresh pages (page faults on first touch) and trims the heap
    back on free; in small VMs that costs more than the arithmetic. Raising
    M_MMAP_THRESHOLD and M_TRIM_THRESHOLD keeps the pages in the process. Process-wide, so
    it is opt-in (benchmarks/rnea.py calls it; the physics-fit script should). Returns whether
    glibc accepted it (False elsewhere, e.g. macOS).
    """
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    m_trim_threshold, m_mmap_threshold = -1, -3
    ok_trim = mallopt(m_trim_threshold, ctypes.c_int(2 * threshold_bytes))
    ok_mmap = mallopt(m_mmap_threshold, ctypes.c_int(threshold_bytes))
    return bool(ok_trim and ok_mmap)

"""Differentiable inverse dynamics of the 24-body human (paper section 3.3.1, eq. 2-3).

Model: body 0 (pelvis) is the root with a free-floating 6-DoF joint; bodies 1..23 hang from
their parents (physmotion.body.skeleton.PARENTS) on ball (spherical, 3-DoF) joints. Body ``j`` is
rigidly attached to joint ``j`` (physmotion.body.mass.BodyParams). Everything is batched over the
T frames at once (no loop over frames); ``rnea`` and the forward kinematics walk the tree
level by level (all joints of one depth in one op; the tree as arrays:
physmotion.dynamics._tree), the fast ``root_residual`` path sums over ancestors with (24 x 24)
matrix products (physmotion.dynamics.composite). Public API:

* ``rnea``: generalised forces of eq. 2 (Featherstone's recursive Newton-Euler algorithm),
* ``contact_jacobian_transpose``: J^T f of the 8 foot contact forces (eq. 3),
* ``root_residual``: eq. 3's residual on the unactuated root, N and N m and per kg (by
  default through a fused C kernel with a hand-derived adjoint, physmotion.dynamics._kernel,
  when a C compiler is available; else in torch),
* ``root_residual_affine``: that residual as ``r0 + J f``, affine in the contact forces,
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

import torch

from physmotion.body import skeleton
from physmotion.body.contacts import CONTACT_ANKLE, NUM_CONTACTS
from physmotion.body.mass import BodyParams
from physmotion.dynamics import _kernel, composite
from physmotion.dynamics import _tree as tree
from physmotion.dynamics.finite_differences import MotionDerivatives
from physmotion.dynamics.spatial import (
    Mat,
    Vec,
    add,
    cross,
    matvec,
    matvec_t,
    scale,
    sub,
)

Tensor = torch.Tensor

GRAVITY = 9.81  # m/s^2, along world -z
NUM_JOINTS = skeleton.NUM_JOINTS
NV = 6 + 3 * (NUM_JOINTS - 1)  # 75 generalised velocity / force coordinates
QUAT_NORM_TOL = 1e-3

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
    p = tree.prepare(root_quat, local_quat, body)
    # angular velocities / accelerations per level: the root's w_0, then qd_j of the joints
    qd, qdd = tree.levels(tree.angular_vecs(v)), tree.levels(tree.angular_vecs(a))
    vl0, acc0 = tree.linear_vec(v), tree.linear_vec(a)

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
    for k in range(1, len(tree.LEVEL_SLICES)):
        r, o = p.rot[k], p.offsets[k]  # r_j (E_j = r_j^T), joint position in parent frame
        par = tree.gather(states[k - 1], tree.GATHER[k])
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
    torques: list[tuple[Tensor, ...]] = [()] * len(tree.LEVEL_SLICES)
    for k in range(len(tree.LEVEL_SLICES) - 1, 0, -1):
        nk, fk = forces[k][0:3], forces[k][3:6]
        torques[k] = nk  # tau_j = S_j^T f_j: the angular part, child frame
        # f_parent += X_j^* f_j with X^* = [E^T  [o]x E^T; 0  E^T]:  [r n + o x r f; r f]
        r, o = p.rot[k], p.offsets[k]
        rf = matvec(r, fk)
        to_parent = add(matvec(r, nk), cross(o, rf)) + rf
        forces[k - 1] = tree.scatter_add(forces[k - 1], to_parent, tree.GATHER[k])
    # tau_0 = S_0^T f_0 = f_0: the root wrench [n_0; f_0], reported as (force, torque)
    torques[0] = forces[0][0:3]
    return tree.to_generalised(forces[0][3:6], tree.cat_levels(torques))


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
    p = tree.prepare(root_quat, local_quat, body)
    rot, e = tree.root_frame_kinematics(p, t)
    pos = tree.tree_sum(tree.const("anc", dt), e)  # joint positions relative to the root
    x = tree.contact_points_root(rot, pos, body.contact_offsets)
    f = tree.contact_forces_root(p.rot[0], forces)
    chains = tree.const("chains", dt)  # (24, 8): body j is contact i's ankle or above it
    # every body's sum_{i below j} (x_i - p_j) x f_i, then in the body's own frame
    moment = sub(tree.tree_sum(chains, cross(x, f)), cross(pos, tree.tree_sum(chains, f)))
    tau = matvec_t(rot, moment)
    return tree.to_generalised(tuple(c.sum(0, keepdim=True) for c in f), tau)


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
      recursion (physmotion.dynamics.composite);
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
        wrench = composite.root_wrench_composite(
            body, root_quat, local_quat, v, a, forces, gravity=gravity
        )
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
    motion: MotionDerivatives,
    body: BodyParams,
    *,
    gravity: float = GRAVITY,
    method: Literal["auto", "kernel", "composite", "rnea"] = "auto",
) -> tuple[Tensor, Tensor]:
    """``(r0, J)`` with ``root_residual(..., forces).wrench = r0 + J forces`` for one motion
    (its states and derivatives, physmotion.dynamics.finite_differences).

    The root residual is affine in the contact forces (``tau - J^T f``, with J of the motion
    alone), so a fit that changes only the forces, or a solver for the best forces, needs
    these two once: r0 (T, 6) the wrench without forces, J (T, 6, 24) its derivative in the
    frame's (8, 3) forces flattened point-major (exact; one forward and 6 backward passes of
    ``root_residual``, whose frames are independent). Detached; inputs are not validated.
    """
    m = motion
    shape = (m.v.shape[0], NUM_CONTACTS, 3)
    zero = torch.zeros(shape, dtype=m.v.dtype, device=m.v.device, requires_grad=True)
    with torch.enable_grad():
        wrench = root_residual(
            m.root_pos, m.root_quat, m.local_quat, m.v, m.a, zero, body,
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

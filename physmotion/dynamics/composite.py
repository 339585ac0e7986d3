"""The root wrench from the whole body's momentum rate (the fast torch path of eq. 3).

The root row of the RNEA (physmotion.dynamics.rnea), minus the contact forces' part, without
a backward recursion: velocities and accelerations as tree sums over ancestors, then the
whole body's rate of change of spatial momentum minus gravity (docs/dynamics.md).
``physmotion.dynamics.rnea.root_residual(method="composite")`` calls it.
"""

from __future__ import annotations

import torch

from physmotion.body.mass import BodyParams
from physmotion.dynamics import _tree as tree
from physmotion.dynamics.spatial import Vec, add, cross, matvec, matvec_t, scale, sub

Tensor = torch.Tensor


def root_wrench_composite(
    body: BodyParams,
    root_quat: Tensor,
    local_quat: Tensor,
    v: Tensor,
    a: Tensor,
    forces: Tensor | None,
    *,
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
    p = tree.prepare(root_quat, local_quat, body)
    anc, anc_par = tree.const("anc", dt), tree.const("anc_par", dt)
    rot, e = tree.root_frame_kinematics(p, t)  # R_0^T R_j and offsets e_j, (24, T) each
    qd, qdd = tree.angular_vecs(v), tree.angular_vecs(a)  # row 0: the root's w_0, alpha_0
    v0, a0 = tree.linear_vec(v), tree.linear_vec(a)
    om0: Vec = v[:, 3:6].T.contiguous()[:, None].unbind(0)
    acc0 = add(a0, cross(om0, v0))  # root classical acceleration: a_lin + w x v_lin
    w = matvec(rot, qd)  # R_j qd_j in root coordinates (row 0: the root's own w_0)
    wd = matvec(rot, qdd)
    om, om_par = tree.tree_sum(anc, w), tree.tree_sum(anc_par, w)  # bodies', and their parents'
    t_al = add(cross(om_par, w), wd)
    al, al_par = tree.tree_sum(anc, t_al), tree.tree_sum(anc_par, t_al)
    s_acc = add(cross(al_par, e), cross(om_par, cross(om_par, e)))
    acc = add(tree.tree_sum(anc, s_acc), acc0)  # joint origins' classical accelerations
    pos = tree.tree_sum(anc, e)  # joint positions relative to the root
    d = matvec(rot, p.com_all)  # COM offsets in root coordinates
    acc_c = add(acc, add(cross(al, d), cross(om, cross(om, d))))  # COM accelerations
    com = add(pos, d)
    # rotational part I_k alpha_k + w_k x I_k w_k, evaluated in body coordinates
    wb, ab = matvec_t(rot, om), matvec_t(rot, al)
    iw = matvec(p.inertia_all, wb)
    nb = add(matvec(p.inertia_all, ab), cross(wb, iw))
    m = p.mass_all
    force = tree.total(scale(m, acc_c))
    torque = tree.total(add(matvec(rot, nb), scale(m, cross(com, acc_c))))
    first_moment = tree.total(scale(m, com))
    r0 = p.rot[0]
    g_r = (-gravity * r0[6], -gravity * r0[7], -gravity * r0[8])  # g in root coordinates
    force = sub(force, scale(m.sum(), g_r))
    torque = sub(torque, cross(first_moment, g_r))
    if forces is not None:
        x = tree.contact_points_root(rot, pos, body.contact_offsets)
        f = tree.contact_forces_root(r0, forces)
        force = sub(force, tree.total(f))
        torque = sub(torque, tree.total(cross(x, f)))
    return torch.cat(force + torque, dim=0).T

"""Inverse dynamics against independent references (pinocchio, virtual work, statics).

pinocchio is a test-only reference (envs/requirements.txt); its tests skip without it.
"""

from __future__ import annotations

import itertools
import shutil

import numpy as np
import pytest
import torch

from physmotion.body import contacts, kinematics, skeleton
from physmotion.body import mass as body_module
from physmotion.body.contacts import contact_offsets
from physmotion.body.mass import BodyParams
from physmotion.body.rotations import (
    quat_exp,
    quat_mul,
    quat_normalize,
    quat_rotate,
    quat_to_matrix,
)
from physmotion.dynamics import _kernel as _dynamics_kernel
from physmotion.dynamics import rnea as dynamics
from physmotion.dynamics.finite_differences import MotionDerivatives, finite_differences

NJ = skeleton.NUM_JOINTS
NV = dynamics.NV


@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread():
    """Small arrays here; on a busy 2-core machine torch's second thread only waits."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


# --- models and states ------------------------------------------------------------------------


def _t(x: np.ndarray, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    return torch.as_tensor(np.array(x), dtype=dtype)


def random_inertia(rng: np.random.Generator, mass: float) -> np.ndarray:
    """SPD rotational inertia obeying the triangle inequality (from a mass distribution)."""
    second_moments = rng.uniform(0.002, 0.05, 3) * mass  # sum m x^2, sum m y^2, sum m z^2
    principal = second_moments.sum() - second_moments  # I_xx = s_y + s_z, ...
    rot, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return rot @ np.diag(principal) @ rot.T


def random_body(rng: np.random.Generator) -> BodyParams:
    """Random offsets, masses, COMs and inertias on the canonical topology."""
    offsets = np.zeros((NJ, 3))
    offsets[1:] = rng.normal(size=(NJ - 1, 3)) * 0.2
    mass = rng.uniform(0.5, 10.0, NJ)
    inertia = np.stack([random_inertia(rng, m) for m in mass])
    return BodyParams(
        offsets=_t(offsets),
        bone_lengths=_t(np.linalg.norm(offsets[1:], axis=1)),
        mass=_t(mass),
        com=_t(rng.normal(size=(NJ, 3)) * 0.1),
        inertia=_t(inertia),
        contact_offsets=_t(rng.normal(size=(8, 3)) * 0.1),
    )


def template_body() -> BodyParams:
    """A plausible body on the template skeleton (boxes of the bone's size), for statics."""
    rng = np.random.default_rng(3)
    bl = torch.as_tensor(skeleton.TEMPLATE_BONE_LENGTHS)
    offsets = kinematics.rest_offsets(bl)
    mass = torch.full((NJ,), 70.0 / NJ, dtype=torch.float64)
    child_offset = torch.zeros(NJ, 3, dtype=torch.float64)
    for j in range(1, NJ):
        child_offset[skeleton.PARENTS[j]] = offsets[j]
    inertia = torch.stack([_t(random_inertia(rng, float(m))) for m in mass])
    return BodyParams(
        offsets=offsets,
        bone_lengths=bl,
        mass=mass,
        com=0.5 * child_offset,
        inertia=inertia,
        contact_offsets=contact_offsets(bl),
    )


def random_quats(rng: np.random.Generator, *shape: int) -> np.ndarray:
    q = rng.normal(size=(*shape, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def random_state(rng: np.random.Generator, t: int, dtype: torch.dtype = torch.float64):
    return (
        _t(rng.normal(size=(t, 3)), dtype),
        _t(random_quats(rng, t), dtype),
        _t(random_quats(rng, t, NJ - 1), dtype),
        _t(rng.normal(size=(t, NV)), dtype),
        _t(rng.normal(size=(t, NV)), dtype),
    )


# --- pinocchio reference ----------------------------------------------------------------------


def depth_first_order() -> list[int]:
    order: list[int] = []

    def visit(j: int) -> None:
        order.append(j)
        for c in skeleton.children(j):
            visit(c)

    visit(0)
    return order


class PinocchioHuman:
    """The same body as a pinocchio model: free-flyer root, spherical joints, depth-first."""

    def __init__(self, pin, body: BodyParams, gravity: float = dynamics.GRAVITY):
        self.pin = pin
        model = pin.Model()
        ids: dict[int, int] = {}
        for j in depth_first_order():  # breadth-first breaks crba (subtrees must be contiguous)
            if j == 0:
                jid = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "root")
            else:
                place = pin.SE3(np.eye(3), body.offsets[j].detach().numpy().astype(float))
                joint = pin.JointModelSpherical()
                jid = model.addJoint(ids[skeleton.PARENTS[j]], joint, place, f"j{j}")
            ids[j] = jid
            inertia = pin.Inertia(
                float(body.mass[j]),
                body.com[j].detach().numpy().astype(float),
                body.inertia[j].detach().numpy().astype(float),
            )
            model.appendBodyToJoint(jid, inertia, pin.SE3.Identity())
        model.gravity = pin.Motion(np.array([0.0, 0.0, -gravity, 0.0, 0.0, 0.0]))
        self.model, self.data = model, model.createData()
        # our generalised index -> pinocchio's
        self.q_index = np.zeros(7 + 4 * (NJ - 1), dtype=np.int64)
        self.v_index = np.zeros(NV, dtype=np.int64)
        for j, jid in ids.items():
            jm = model.joints[jid]
            if j == 0:
                self.q_index[:7] = jm.idx_q + np.arange(7)
                self.v_index[:6] = jm.idx_v + np.arange(6)
            else:
                self.q_index[7 + 4 * (j - 1) : 11 + 4 * (j - 1)] = jm.idx_q + np.arange(4)
                self.v_index[6 + 3 * (j - 1) : 9 + 3 * (j - 1)] = jm.idx_v + np.arange(3)

    def q(self, root_pos, root_quat, local_quat) -> np.ndarray:
        """pinocchio configuration: [pos, quat (x, y, z, w)] then joint quats (x, y, z, w)."""
        xyzw = lambda q: np.concatenate([q[..., 1:], q[..., :1]], axis=-1)  # noqa: E731
        ours = np.concatenate([root_pos, xyzw(root_quat), xyzw(local_quat).reshape(-1)])
        out = np.zeros(self.model.nq)
        out[self.q_index] = ours
        return out

    def vec(self, x: np.ndarray) -> np.ndarray:
        out = np.zeros(self.model.nv)
        out[self.v_index] = x
        return out

    def unvec(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(x)[self.v_index]

    def rnea(self, root_pos, root_quat, local_quat, v, a) -> np.ndarray:
        q = self.q(root_pos, root_quat, local_quat)
        tau = self.pin.rnea(self.model, self.data, q, self.vec(v), self.vec(a))
        return self.unvec(tau)

    def crba_nle(self, root_pos, root_quat, local_quat, v, a) -> np.ndarray:
        q = self.q(root_pos, root_quat, local_quat)
        m = self.pin.crba(self.model, self.data, q)
        m = np.triu(m) + np.triu(m, 1).T  # pinocchio fills the upper triangle
        nle = self.pin.nonLinearEffects(self.model, self.data, q, self.vec(v))
        return self.unvec(m @ self.vec(a) + nle)


def rel_err(ours: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Per-frame max-norm error relative to the reference's max norm."""
    return np.abs(ours - ref).max(-1) / np.abs(ref).max(-1)


def reference(ref_fn, state) -> np.ndarray:
    arrays = [x.detach().numpy() for x in state]
    return np.stack([ref_fn(*(x[i] for x in arrays)) for i in range(arrays[0].shape[0])])


# --- RNEA against pinocchio ---------------------------------------------------------------------


def test_rnea_matches_pinocchio_on_1000_random_states():
    pin = pytest.importorskip("pinocchio")
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(4):  # 4 random bodies x 250 random states
        body = random_body(rng)
        ref_model = PinocchioHuman(pin, body)
        state = random_state(rng, 250)
        tau = dynamics.rnea(*state, body).numpy()
        ref = reference(ref_model.rnea, state)
        worst = max(worst, float(rel_err(tau, ref).max()))
        # second reference: M(q) a + nonlinear effects (crba + nle), on a subset
        sub = tuple(x[:50] for x in state)
        ref2 = reference(ref_model.crba_nle, sub)
        assert rel_err(tau[:50], ref2).max() < 1e-8
    assert worst < 1e-8, worst


def test_rnea_float32_matches_pinocchio():
    pin = pytest.importorskip("pinocchio")
    rng = np.random.default_rng(1)
    body = random_body(rng)
    state = random_state(rng, 64)
    tau32 = dynamics.rnea(*(x.float() for x in state), body).double().numpy()
    ref = reference(PinocchioHuman(pin, body).rnea, state)
    assert rel_err(tau32, ref).max() < 1e-4


def test_rnea_matches_pinocchio_on_the_real_body_model():
    pin = pytest.importorskip("pinocchio")
    body_params = getattr(body_module, "body_params", None)
    if body_params is None:
        pytest.skip("physmotion.body.mass.body_params (the mass model) does not exist yet")
    rng = np.random.default_rng(2)
    for _ in range(3):
        bl = _t(skeleton.TEMPLATE_BONE_LENGTHS * rng.uniform(0.8, 1.2, NJ - 1))
        body = body_params(bl)
        state = random_state(rng, 100)
        tau = dynamics.rnea(*state, body).detach().numpy()
        ref = reference(PinocchioHuman(pin, body).rnea, state)
        assert rel_err(tau, ref).max() < 1e-8


# --- the fast root path, J^T f, gradients ------------------------------------------------------


def _fast_methods() -> list:
    kernel = pytest.param(
        "kernel",
        marks=pytest.mark.skipif(
            not dynamics.kernel_available(),
            reason=f"no compiled kernel: {_dynamics_kernel.unavailable_reason()}",
        ),
    )
    return ["composite", kernel]


FAST_METHODS = _fast_methods()
ALL_METHODS = ("composite", "rnea", *(("kernel",) if dynamics.kernel_available() else ()))


@pytest.mark.parametrize("method", FAST_METHODS)
def test_fast_root_residual_equals_rnea_root_rows(method):
    rng = np.random.default_rng(4)
    body = random_body(rng)
    state = random_state(rng, 300)
    forces = _t(rng.normal(size=(300, 8, 3)) * 300.0)
    threads = torch.get_num_threads()
    torch.set_num_threads(2)  # the kernel splits the frames over threads: check the seams
    try:
        fast = dynamics.root_residual(*state, forces, body, method=method).wrench
    finally:
        torch.set_num_threads(threads)
    slow = dynamics.root_residual(*state, forces, body, method="rnea").wrench
    scale = slow.abs().max(-1).values
    assert ((fast - slow).abs().max(-1).values / scale).max() < 1e-10
    no_contact = dynamics.root_residual(*state, None, body, method=method).wrench
    tau = dynamics.rnea(*state, body)[:, :6]
    assert ((no_contact - tau).abs().max(-1).values / tau.abs().max(-1).values).max() < 1e-10
    res = dynamics.root_residual(*state, forces, body, method=method)
    torch.testing.assert_close(res.per_kg, res.wrench / body.mass.sum(), rtol=0, atol=0)
    torch.testing.assert_close(res.force, res.wrench[:, :3], rtol=0, atol=0)
    # float32 runs, returns float32 and agrees to single precision
    state32 = (x.float() for x in state)
    res32 = dynamics.root_residual(*state32, forces.float(), body, method=method).wrench
    assert res32.dtype == torch.float32
    assert ((res32.double() - slow).abs().max(-1).values / scale).max() < 1e-4
    # one frame, and the real mass model
    one = dynamics.root_residual(*(x[:1] for x in state), forces[:1], body, method=method)
    torch.testing.assert_close(one.wrench, fast[:1], rtol=1e-12, atol=1e-9)
    real = template_body()
    ref = dynamics.root_residual(*state, forces, real, method="rnea").wrench
    got = dynamics.root_residual(*state, forces, real, method=method).wrench
    assert ((got - ref).abs().max() / ref.abs().max()) < 1e-10


def test_default_method_and_kernel_fallback(monkeypatch):
    rng = np.random.default_rng(13)
    body = random_body(rng)
    state = random_state(rng, 20)
    forces = _t(rng.normal(size=(20, 8, 3)) * 100.0)
    ref = dynamics.root_residual(*state, forces, body, method="composite").wrench
    auto = dynamics.root_residual(*state, forces, body).wrench
    torch.testing.assert_close(auto, ref, rtol=1e-10, atol=1e-9)
    # without a compiler "auto" falls back to torch and "kernel" says why it cannot run
    monkeypatch.setattr(dynamics, "kernel_available", lambda: False)
    fallback = dynamics.root_residual(*state, forces, body).wrench
    torch.testing.assert_close(fallback, ref, rtol=0, atol=0)
    with pytest.raises(ValueError, match="kernel is unavailable"):
        dynamics.root_residual(*state, forces, body, method="kernel")


def test_kernel_compiles_into_its_cache_folder(monkeypatch, tmp_path):
    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler")
    monkeypatch.setenv("PHYSMOTION_KERNEL_CACHE", str(tmp_path / "cache"))
    lib = _dynamics_kernel._compile()
    files = list((tmp_path / "cache").iterdir())
    assert len(files) == 1 and files[0].name.startswith("root_residual_")
    assert files[0].suffix == ".so" and hasattr(lib, "rr_backward")
    _dynamics_kernel._compile()  # the second call loads the cached file
    assert list((tmp_path / "cache").iterdir()) == files


def _perturbed_states(root_pos, root_quat, local_quat, eps: float):
    """Move one configuration along each of the 75 velocity directions by +-eps."""
    k = np.arange(NV)
    delta = torch.zeros(2 * NV, NV, dtype=torch.float64)
    delta[k, k] = eps
    delta[NV + k, k] = -eps
    n = 2 * NV
    rp = root_pos.expand(n, 3) + quat_rotate(root_quat.expand(n, 4), delta[:, :3])
    rq = quat_mul(root_quat.expand(n, 4), quat_exp(delta[:, 3:6]))
    lq = quat_mul(local_quat.expand(n, NJ - 1, 4), quat_exp(delta[:, 6:].reshape(n, NJ - 1, 3)))
    return rp, rq, lq


def test_contact_jacobian_transpose_equals_virtual_work():
    rng = np.random.default_rng(5)
    body = random_body(rng)
    rp, rq, lq, _, _ = random_state(rng, 1)
    eps = 1e-6
    prp, prq, plq = _perturbed_states(rp[0], rq[0], lq[0], eps)
    joints, glob = kinematics.forward_kinematics(prp, prq, plq, body.offsets)
    ankles = list(contacts.CONTACT_ANKLE)
    points = joints[:, ankles] + quat_rotate(
        glob[:, ankles], body.contact_offsets.expand(2 * NV, 8, 3)
    )
    dx = (points[:NV] - points[NV:]) / (2 * eps)  # (75, 8, 3): d x_i / d (velocity dir k)
    for i in (0, 3, 5):  # a single force at one contact point
        f = torch.zeros(1, 8, 3, dtype=torch.float64)
        f[0, i] = _t(rng.normal(size=3) * 100.0)
        ref = (dx[:, i] * f[0, i]).sum(-1)  # virtual work f . dx/dq_k
        jtf = dynamics.contact_jacobian_transpose(rp, rq, lq, f, body)[0]
        torch.testing.assert_close(jtf, ref, rtol=1e-7, atol=1e-6)
        chain = {0, *[j for j in range(1, NJ) if contacts.CONTACT_ANKLE[i] in _subtree(j)]}
        for j in range(1, NJ):
            if j not in chain:
                assert jtf[6 + 3 * (j - 1) : 9 + 3 * (j - 1)].abs().max() == 0


@pytest.mark.parametrize("method", ("composite", "rnea"))
def test_root_residual_affine_reproduces_the_residual_and_has_the_analytic_force_rows(method):
    rng = np.random.default_rng(7)
    body = random_body(rng)
    state = random_state(rng, 20)
    motion = MotionDerivatives(*state, frames=torch.arange(20))
    r0, jac = dynamics.root_residual_affine(motion, body, method=method)
    assert r0.shape == (20, 6) and jac.shape == (20, 6, 24)
    forces = _t(rng.normal(size=(20, 8, 3)) * 200.0)
    ref = dynamics.root_residual(*state, forces, body, method="rnea").wrench
    got = r0 + torch.bmm(jac, forces.reshape(20, 24, 1))[..., 0]
    assert ((got - ref).abs().max(-1).values / ref.abs().max(-1).values).max() < 1e-10
    # force rows: the residual force is F - R_0^T sum_i f_i, so d/df_i = -R_0^T for every i
    rot0 = quat_to_matrix(state[1])
    for i in range(8):
        torch.testing.assert_close(
            jac[:, :3, 3 * i : 3 * i + 3], -rot0.transpose(-1, -2), rtol=0, atol=1e-12
        )


def _subtree(j: int) -> set[int]:
    out = {j}
    for c in skeleton.children(j):
        out |= _subtree(c)
    return out


def test_gradcheck():
    rng = np.random.default_rng(6)
    body = random_body(rng)
    rp, rq, lq, v, a = random_state(rng, 2)
    forces = _t(rng.normal(size=(2, 8, 3)) * 10.0)
    inputs = (rq, lq, v, a, forces, body.mass, body.com, body.inertia)
    inputs = tuple(x.clone().requires_grad_() for x in inputs)

    def with_body(m, c, i) -> BodyParams:
        return BodyParams(body.offsets, body.bone_lengths, m, c, i, body.contact_offsets)

    def f_rnea(rq, lq, v, a, forces, m, c, i):
        return dynamics.rnea(rp, rq, lq, v, a, with_body(m, c, i), validate=False)

    def f_root(rq, lq, v, a, forces, m, c, i, method="composite"):
        b = with_body(m, c, i)
        res = dynamics.root_residual(rp, rq, lq, v, a, forces, b, method=method, validate=False)
        return res.wrench

    def f_kernel(*args):
        return f_root(*args, method="kernel")

    def f_jtf(rq, lq, v, a, forces, m, c, i):
        b = with_body(m, c, i)
        return dynamics.contact_jacobian_transpose(rp, rq, lq, forces, b, validate=False)

    for fn in (f_rnea, f_root, f_jtf):
        assert torch.autograd.gradcheck(fn, inputs, fast_mode=True)
    if dynamics.kernel_available():  # the hand-written adjoint: the full Jacobian
        assert torch.autograd.gradcheck(f_kernel, inputs)
        no_contact = (*inputs[:4], None, *inputs[5:])
        assert torch.autograd.gradcheck(f_kernel, no_contact)
    # the full Jacobian on one frame: root and first joints' rows w.r.t. hips and knees
    legs = lq[:1, :5].detach().clone().requires_grad_()

    def f_one(legs):
        lq1 = torch.cat((legs, lq[:1, 5:].detach()), dim=1)
        tau = dynamics.rnea(rp[:1], rq[:1], lq1, v[:1], a[:1], body, validate=False)
        return tau[:, :21]

    assert torch.autograd.gradcheck(f_one, (legs,))


@pytest.mark.parametrize("method", FAST_METHODS)
def test_fast_gradients_equal_autograd_through_rnea(method):
    """The fast paths' gradients (the kernel's hand-written adjoint; autograd through the
    composite formula) against autograd through the RNEA path, to every input the fit
    optimises, including the body parameters."""
    rng = np.random.default_rng(11)
    body = random_body(rng)
    state = random_state(rng, 200)
    forces = _t(rng.normal(size=(200, 8, 3)) * 100.0)
    upstream = _t(rng.normal(size=(200, 6)))
    grads = {}
    threads = torch.get_num_threads()
    torch.set_num_threads(2)  # the kernel sums the body gradients over its threads
    for m in (method, "rnea"):
        leaves = [x.clone().requires_grad_() for x in (*state[1:], forces)]
        b_leaves = [
            getattr(body, k).clone().requires_grad_()
            for k in ("offsets", "mass", "com", "inertia", "contact_offsets")
        ]
        b = BodyParams(b_leaves[0], body.bone_lengths, *b_leaves[1:])
        rq, lq, v, a, f = leaves
        res = dynamics.root_residual(state[0], rq, lq, v, a, f, b, method=m).wrench
        (res * upstream).sum().backward()
        grads[m] = [x.grad for x in (*leaves, *b_leaves)]
    torch.set_num_threads(threads)
    # the two paths agree on unit quaternions only: compare quaternion gradients in the
    # tangent space of the unit sphere (the radial part depends on the formulas' extension)
    for k, q in ((0, state[1]), (1, state[2])):
        for g in (grads[method], grads["rnea"]):
            g[k] = g[k] - (g[k] * q).sum(-1, keepdim=True) * q
    for g_fast, g_ref in zip(grads[method], grads["rnea"], strict=True):
        torch.testing.assert_close(g_fast, g_ref, rtol=1e-9, atol=1e-9 * g_ref.abs().max())


# --- finite differences on analytic trajectories -----------------------------------------------


def _axis_angle_quat(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions exp(angle * axis) for unit ``axis`` (3,) or (..., 3)."""
    half = 0.5 * np.asarray(angle)[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return quat_mul(_t(a), _t(b)).numpy()


class AnalyticMotion:
    """Root tumbling at a constant world angular velocity about a tilted axis, root position
    ``p(t)`` (still or ballistic), joints flexing as theta_j(t) = A sin(W t + phase) about
    fixed axes (or held still). Returns q(t) and the exact v(t), a(t)."""

    def __init__(self, rng: np.random.Generator, ballistic: bool, flex: bool):
        self.omega_w = np.array([0.3, -0.5, 2.0])  # rad/s, tilted from z
        self.q_init = random_quats(rng)
        self.p0 = np.array([0.1, -0.2, 1.0])
        self.v0 = np.array([1.0, 0.5, 3.0]) if ballistic else np.zeros(3)
        self.g = np.array([0.0, 0.0, -dynamics.GRAVITY]) if ballistic else np.zeros(3)
        axes = rng.normal(size=(NJ - 1, 3))
        self.axes = axes / np.linalg.norm(axes, axis=1, keepdims=True)
        self.amp = rng.uniform(0.3, 1.0, NJ - 1) if flex else np.zeros(NJ - 1)
        self.freq = rng.uniform(2.0, 6.0, NJ - 1)
        self.phase = rng.uniform(0, 2 * np.pi, NJ - 1)
        self.q_rest = random_quats(rng, NJ - 1)

    def q(self, t: np.ndarray):
        t = np.asarray(t, dtype=np.float64)
        w = np.linalg.norm(self.omega_w)
        spin = _axis_angle_quat(self.omega_w / w, w * t)  # exp(t omega_w), world
        root_quat = _qmul(spin, np.broadcast_to(self.q_init, (*t.shape, 4)))
        root_pos = self.p0 + self.v0 * t[..., None] + 0.5 * self.g * t[..., None] ** 2
        theta = self.amp * np.sin(self.freq * t[..., None] + self.phase)
        flex = _axis_angle_quat(self.axes, theta)
        local = _qmul(np.broadcast_to(self.q_rest, flex.shape), flex)
        return root_pos, root_quat, local

    def va(self, t: float):
        _, rq, _ = self.q(np.array([t]))
        rot = quat_rotate  # body frame: R^T x
        rq_inv = _t(rq) * _t([1.0, -1.0, -1.0, -1.0])
        om_b = rot(rq_inv, _t(self.omega_w[None])).numpy()[0]
        pd = self.v0 + self.g * t
        v_lin = rot(rq_inv, _t(pd[None])).numpy()[0]
        a_lin = rot(rq_inv, _t(self.g[None])).numpy()[0] - np.cross(om_b, v_lin)
        arg = self.freq * t + self.phase
        thd = self.amp * self.freq * np.cos(arg)
        thdd = -self.amp * self.freq**2 * np.sin(arg)
        v = np.concatenate([v_lin, om_b, (thd[:, None] * self.axes).reshape(-1)])
        a = np.concatenate([a_lin, np.zeros(3), (thdd[:, None] * self.axes).reshape(-1)])
        return v, a


def _fd_error(motion: AnalyticMotion, body, ref_model, t_star: float, dt: float, scheme: str):
    times = t_star + dt * np.arange(-1, 2)
    rp, rq, lq = (_t(x) for x in motion.q(times))
    d = finite_differences(rp, rq, lq, 1.0 / dt, scheme=scheme)  # keeps the middle frame
    assert d.frames.tolist() == [1]
    tau = dynamics.rnea(d.root_pos, d.root_quat, d.local_quat, d.v, d.a, body).numpy()[0]
    v, a = motion.va(t_star)
    ref = ref_model.rnea(*(x[0].numpy() for x in (d.root_pos, d.root_quat, d.local_quat)), v, a)
    return np.abs(tau - ref).max() / np.abs(ref).max()


@pytest.mark.parametrize("ballistic,flex", [(False, True), (True, False), (True, True)])
def test_finite_differences_converge_to_analytic_derivatives(ballistic, flex):
    pin = pytest.importorskip("pinocchio")
    rng = np.random.default_rng(7)
    body = random_body(rng)
    ref_model = PinocchioHuman(pin, body)
    motion = AnalyticMotion(rng, ballistic=ballistic, flex=flex)
    dts = [1 / 50, 1 / 100, 1 / 200]
    paper = [_fd_error(motion, body, ref_model, 0.37, dt, "paper") for dt in dts]
    central = [_fd_error(motion, body, ref_model, 0.37, dt, "central") for dt in dts]
    assert paper[-1] < 0.05
    for coarse, fine in itertools.pairwise(paper):
        assert 1.8 < coarse / fine < 2.2, paper  # O(dt)
    if not flex:  # quadratic path, constant body rate: central differences are exact
        assert max(central) < 1e-9, central
        return
    for coarse, fine in itertools.pairwise(central):
        assert 3.6 < coarse / fine < 4.4, central  # O(dt^2)


def test_finite_differences_exact_cases_and_end_frames():
    # constant body-frame rates and a quadratic root path: central differences are exact for
    # the rotations and the position; the paper's scheme lags v by half a step
    t = torch.arange(10, dtype=torch.float64) / 50.0
    w = torch.tensor([0.2, -0.4, 1.5], dtype=torch.float64)
    root_quat = quat_exp(t[:, None] * w)  # exp(t [w]x): body rate w
    u = torch.linspace(-1, 1, 69, dtype=torch.float64).reshape(23, 3)
    local = quat_exp(t[:, None, None] * u)
    p = torch.stack([t, 2 * t**2, -t], dim=1)
    for scheme in ("paper", "central"):
        d = finite_differences(p, root_quat, local, 50.0, scheme=scheme)
        assert d.frames.tolist() == list(range(1, 9)) and d.v.shape == (8, NV)
        torch.testing.assert_close(d.v[:, 3:6], w.expand(8, 3))
        torch.testing.assert_close(d.v[:, 6:], u.reshape(-1).expand(8, 69))
        torch.testing.assert_close(d.a[:, 3:], torch.zeros(8, 72, dtype=torch.float64))
    d = finite_differences(p, root_quat, local, 50.0, scheme="central")
    pd = torch.stack([torch.ones_like(t), 4 * t, -torch.ones_like(t)], dim=1)[1:-1]
    inv = root_quat[1:-1] * torch.tensor([1.0, -1, -1, -1], dtype=torch.float64)
    torch.testing.assert_close(d.v[:, :3], quat_rotate(inv, pd))
    # the paper's scheme is (semi-)implicit Euler: q_n = q_{n-1} (+) dt v_n, v_{n+1} = v_n + dt a_n
    rng = np.random.default_rng(12)
    rp, rq, lq, _, _ = random_state(rng, 12)
    rp = torch.cumsum(rp * 0.02, 0)
    d = finite_differences(rp, rq, lq, 50.0)
    dt = 1 / 50.0
    prev = slice(0, -2)
    torch.testing.assert_close(rp[prev] + dt * quat_rotate(d.root_quat, d.v[:, :3]), d.root_pos)
    step = quat_mul(rq[prev], quat_exp(dt * d.v[:, 3:6]))
    torch.testing.assert_close(step * torch.sign((step * d.root_quat).sum(-1, True)), d.root_quat)
    lstep = quat_mul(lq[prev], quat_exp(dt * d.v[:, 6:].reshape(-1, NJ - 1, 3)))
    sign = torch.sign((lstep * d.local_quat).sum(-1, True))
    torch.testing.assert_close(lstep * sign, d.local_quat)
    torch.testing.assert_close(d.v[1:], d.v[:-1] + dt * d.a[:-1])
    with pytest.raises(ValueError, match="at least 3 frames"):
        finite_differences(p[:2], root_quat[:2], local[:2], 50.0)
    with pytest.raises(ValueError, match="scheme"):
        finite_differences(p, root_quat, local, 50.0, scheme="forward")  # type: ignore[arg-type]


# --- statics and free fall ----------------------------------------------------------------------


def _com_and_contacts(body: BodyParams, rp, rq, lq):
    joints, glob = kinematics.forward_kinematics(rp, rq, lq, body.offsets)
    coms = joints + quat_rotate(glob, body.com.expand(rp.shape[0], NJ, 3))
    com = (body.mass[:, None] * coms).sum(1) / body.mass.sum()
    ankles = list(contacts.CONTACT_ANKLE)
    pts = joints[:, ankles] + quat_rotate(
        glob[:, ankles], body.contact_offsets.expand(rp.shape[0], 8, 3)
    )
    return com, pts


@pytest.mark.parametrize("random_pose", [False, True])
def test_standing_still_with_weight_through_the_com_has_zero_residual(random_pose):
    rng = np.random.default_rng(8)
    body = template_body()
    t = 4
    rp = _t(rng.normal(size=(t, 3)) * 0.1 + [0, 0, 0.95])
    if random_pose:
        rq, lq = _t(random_quats(rng, t)), _t(random_quats(rng, t, NJ - 1))
    else:
        rq = _t(np.tile([1.0, 0, 0, 0], (t, 1)))
        lq = _t(np.tile([1.0, 0, 0, 0], (t, NJ - 1, 1)))
    com, pts = _com_and_contacts(body, rp, rq, lq)
    weight = float(body.mass.sum()) * dynamics.GRAVITY
    forces = torch.zeros(t, 8, 3, dtype=torch.float64)
    for i in range(t):  # vertical forces: sum = m g, moment about the COM zero (min-norm)
        lhs = torch.stack([torch.ones(8, dtype=torch.float64), pts[i, :, 0], pts[i, :, 1]])
        rhs = weight * torch.stack([torch.ones((), dtype=torch.float64), com[i, 0], com[i, 1]])
        # min-norm solution lhs^T (lhs lhs^T)^-1 rhs (torch's lstsq is unreliable when m < n)
        forces[i, :, 2] = lhs.T @ torch.linalg.solve(lhs @ lhs.T, rhs)
    zero = torch.zeros(t, NV, dtype=torch.float64)
    for method in ALL_METHODS:
        res = dynamics.root_residual(rp, rq, lq, zero, zero, forces, body, method=method)
        assert res.wrench.abs().max() / weight < 1e-9
    # and without the forces the residual is the weight, upward in the world
    res = dynamics.root_residual(rp, rq, lq, zero, zero, None, body)
    up = quat_rotate(rq * _t([1.0, -1, -1, -1]), _t([[0.0, 0, weight]]).expand(t, 3))
    torch.testing.assert_close(res.force, up)


def test_free_fall_has_zero_residual_and_zero_joint_torques():
    rng = np.random.default_rng(9)
    body = random_body(rng)
    rp, rq, lq, v, _ = random_state(rng, 16)
    v = v.clone()
    v[:, 3:] = 0.0  # no rotation, joints still, any root linear velocity
    a = torch.zeros_like(v)
    g_world = _t([[0.0, 0.0, -dynamics.GRAVITY]]).expand(16, 3)
    a[:, :3] = quat_rotate(rq * _t([1.0, -1, -1, -1]), g_world)  # root accelerates at g
    scale = float(body.mass.sum()) * dynamics.GRAVITY
    assert dynamics.rnea(rp, rq, lq, v, a, body).abs().max() / scale < 1e-12
    for method in ALL_METHODS:
        res = dynamics.root_residual(rp, rq, lq, v, a, None, body, method=method)
        assert res.wrench.abs().max() / scale < 1e-12


# --- input validation ---------------------------------------------------------------------------


def test_bad_inputs_raise():
    rng = np.random.default_rng(10)
    body = random_body(rng)
    rp, rq, lq, v, a = random_state(rng, 5)
    f = torch.zeros(5, 8, 3, dtype=torch.float64)
    with pytest.raises(ValueError, match="local_quat must have shape"):
        dynamics.rnea(rp, rq, lq[:, :22], v, a, body)
    with pytest.raises(ValueError, match="v must have shape"):
        dynamics.rnea(rp, rq, lq, v[:, :74], a, body)
    with pytest.raises(ValueError, match="forces must have shape"):
        dynamics.root_residual(rp, rq, lq, v, a, f[:, :7], body)
    with pytest.raises(ValueError, match="NaN or inf"):
        dynamics.rnea(rp, rq, lq, v, torch.where(a > 1.0, float("nan"), a), body)
    with pytest.raises(ValueError, match="NaN or inf"):
        dynamics.root_residual(rp, rq, lq, v, a, f + float("inf"), body)
    with pytest.raises(ValueError, match="unit quaternions"):
        dynamics.rnea(rp, rq * 1.01, lq, v, a, body)
    with pytest.raises(ValueError, match="unit quaternions"):
        dynamics.contact_jacobian_transpose(rp, rq, lq * 0.99, f, body)
    with pytest.raises(ValueError, match="use one dtype"):
        dynamics.rnea(rp, rq, lq.float(), v, a, body)
    with pytest.raises(ValueError, match=r"body\.inertia"):
        bad = BodyParams(body.offsets, body.bone_lengths, body.mass, body.com,
                         body.inertia[:23], body.contact_offsets)  # fmt: skip
        dynamics.rnea(rp, rq, lq, v, a, bad)
    with pytest.raises(ValueError, match="method"):
        dynamics.root_residual(rp, rq, lq, v, a, f, body, method="fast")  # type: ignore[arg-type]
    # validation within tolerance passes, and validate=False skips it
    dynamics.rnea(rp, quat_normalize(rq * (1 + 1e-4)) * (1 + 5e-4), lq, v, a, body)
    dynamics.rnea(rp, rq * 1.01, lq, v, a, body, validate=False)

"""The rigid-body mass model (supplementary B) against closed forms and numerical integration."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from physmotion.body import contacts, skeleton
from physmotion.body.contacts import contact_points_world
from physmotion.body.kinematics import forward_kinematics, rest_offsets
from physmotion.body.mass import (
    COM_LINES,
    PRIMITIVE_BODY,
    PRIMITIVE_KINDS,
    THIGH_RADIUS,
    BodyParams,
    Primitives,
    body_params,
    body_params_from_beta,
    body_primitives,
    center_of_mass,
    combine_primitives,
    joint_com_fractions,
    joints_center_of_mass,
    primitive_inertia,
)
from physmotion.body.shape import ShapeSpace, fit_shape_space
from tests.test_shape import bundled_train_skeletons

RHO = 1000.0
TEMPLATE = torch.as_tensor(skeleton.TEMPLATE_BONE_LENGTHS, dtype=torch.float64)
LIMB_BODIES = (1, 2, 4, 5, 16, 17, 18, 19)  # thighs, shanks, upper arms, forearms: cylinders
MIRROR = list(skeleton.MIRROR)
REFLECT = np.diag([-1.0, 1.0, 1.0])
DE_LEVA_FRACTIONS = {
    "head_neck": 0.0694,
    "trunk": 0.4346,
    "thigh": 0.1416,
    "shank": 0.0433,
    "foot": 0.0137,
    "upper_arm": 0.0271,
    "forearm": 0.0162,
    "hand": 0.0061,
}
"""de Leva (1996), male segment mass fractions of total body mass (per side for limbs)."""


@pytest.fixture(scope="module")
def mean_bone_lengths() -> torch.Tensor:
    """The mean body of the shape space fitted on the bundled train subjects."""
    vectors, names = bundled_train_skeletons()
    return torch.as_tensor(fit_shape_space(vectors, 4, names).mean)


# --- an independent numerical integrator: quasi-Monte Carlo over a bounding box -------------


def _points(lo, hi, log2_n=18, seed=0):
    engine = torch.quasirandom.SobolEngine(3, scramble=True, seed=seed)
    u = engine.draw(2**log2_n, dtype=torch.float64).numpy()
    return np.asarray(lo) + u * (np.asarray(hi) - np.asarray(lo))


def _integrate(inside, lo, hi, log2_n=18):
    """Mass, centre of mass and inertia about it of a body of density RHO whose points satisfy
    ``inside`` (vectorised indicator), by sampling its bounding box [lo, hi]."""
    p = _points(lo, hi, log2_n)
    keep = inside(p)
    q = p[keep]
    mass = RHO * np.prod(np.asarray(hi) - np.asarray(lo)) * keep.mean()
    com = q.mean(axis=0)
    r = q - com
    inertia = mass * (np.eye(3) * (r * r).sum(1).mean() - r.T @ r / len(r))
    return mass, com, inertia


def _in_box(center, rot, size):
    def inside(p):
        local = (p - center) @ rot  # rot columns = box axes
        return np.all(np.abs(local) <= 0.5 * np.asarray(size), axis=1)

    return inside


def _in_cylinder(center, axis, radius, length):
    axis = np.asarray(axis) / np.linalg.norm(axis)

    def inside(p):
        d = p - center
        along = d @ axis
        radial = np.linalg.norm(d - along[:, None] * axis, axis=1)
        return (np.abs(along) <= 0.5 * length) & (radial <= radius)

    return inside


def _bounds(center, half):
    return np.asarray(center) - half, np.asarray(center) + half


def _rot_z_to(axis):
    """A rotation whose third column is ``axis`` (scipy, independent of physmotion.body.mass)."""
    axis = np.asarray(axis) / np.linalg.norm(axis)
    rot, _ = Rotation.align_vectors([axis], [[0.0, 0.0, 1.0]])
    return rot.as_matrix()


def _one(kind, size, center, rot) -> Primitives:
    return Primitives(
        body=(0,),
        kind=(kind,),
        size=torch.tensor([size], dtype=torch.float64),
        center=torch.tensor(np.asarray(center)[None], dtype=torch.float64),
        rotation=torch.tensor(np.asarray(rot)[None], dtype=torch.float64),
    )


def _assert_inertia_close(actual, expected, rel=0.01):
    scale = np.abs(np.linalg.eigvalsh(expected)).max()
    np.testing.assert_allclose(np.asarray(actual), expected, atol=rel * scale)


# --- primitives -------------------------------------------------------------------------------


def test_box_closed_form_and_numerical_integration():
    a, b, c = 0.30, 0.20, 0.12
    m = RHO * a * b * c
    mass, local = primitive_inertia(("box",), torch.tensor([[a, b, c]], dtype=torch.float64))
    assert mass.item() == pytest.approx(7.2)
    expected_local = m / 12 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])
    np.testing.assert_allclose(local[0].numpy(), expected_local, rtol=1e-12)

    rot = Rotation.from_rotvec([0.3, -0.5, 0.8]).as_matrix()
    center = np.array([0.1, -0.05, 0.2])
    m_, com, inertia = _one("box", (a, b, c), center, rot).mass_properties()
    np.testing.assert_allclose(inertia[0].numpy(), rot @ expected_local @ rot.T, rtol=1e-12)
    ref = _integrate(_in_box(center, rot, (a, b, c)), *_bounds(center, 0.2))
    assert m_.item() == pytest.approx(ref[0], rel=0.01)
    np.testing.assert_allclose(com[0].numpy(), ref[1], atol=1e-3)
    _assert_inertia_close(inertia[0].numpy(), ref[2])


def test_cylinder_closed_form_and_numerical_integration():
    r, h = 0.05, 0.35
    m = RHO * np.pi * r * r * h
    size = torch.tensor([[2 * r, 2 * r, h]], dtype=torch.float64)
    mass, local = primitive_inertia(("cylinder",), size)
    assert mass.item() == pytest.approx(m, rel=1e-12)
    across = m * (3 * r * r + h * h) / 12
    np.testing.assert_allclose(local[0].numpy(), np.diag([across, across, m * r * r / 2]))

    axis = np.array([0.4, -0.3, 0.85])
    rot = _rot_z_to(axis)
    center = np.array([-0.02, 0.1, 0.05])
    m_, com, inertia = _one("cylinder", (2 * r, 2 * r, h), center, rot).mass_properties()
    ref = _integrate(_in_cylinder(center, axis, r, h), *_bounds(center, 0.5 * h + r))
    assert m_.item() == pytest.approx(ref[0], rel=0.01)
    np.testing.assert_allclose(com[0].numpy(), ref[1], atol=1e-3)
    _assert_inertia_close(inertia[0].numpy(), ref[2])


def test_sphere_closed_form_and_numerical_integration():
    r = 0.1
    m = RHO * 4 / 3 * np.pi * r**3
    center = np.array([0.0, 0.02, 0.05])
    m_, _, inertia = _one("sphere", (2 * r,) * 3, center, np.eye(3)).mass_properties()
    assert m_.item() == pytest.approx(m, rel=1e-12)
    np.testing.assert_allclose(inertia[0].numpy(), 0.4 * m * r * r * np.eye(3), rtol=1e-12)
    ref = _integrate(lambda p: np.linalg.norm(p - center, axis=1) <= r, *_bounds(center, r))
    assert m_.item() == pytest.approx(ref[0], rel=0.01)
    _assert_inertia_close(inertia[0].numpy(), ref[2])


def test_parallel_axis_combination_against_integration_of_a_two_primitive_body():
    box_size, box_center = (0.2, 0.1, 0.3), np.array([0.0, 0.0, 0.15])
    box_rot = Rotation.from_rotvec([0.0, 0.0, 0.2]).as_matrix()
    axis, r, h = np.array([1.0, 0.2, 0.3]), 0.04, 0.3
    cyl_center = np.array([0.32, 0.03, 0.1])
    prims = Primitives(
        body=(0, 0),
        kind=("box", "cylinder"),
        size=torch.tensor([box_size, (2 * r, 2 * r, h)], dtype=torch.float64),
        center=torch.tensor(np.stack([box_center, cyl_center]), dtype=torch.float64),
        rotation=torch.tensor(np.stack([box_rot, _rot_z_to(axis)]), dtype=torch.float64),
    )
    mass, com, inertia = combine_primitives(*prims.mass_properties(), prims.body, 1)

    in_box = _in_box(box_center, box_rot, box_size)
    in_cyl = _in_cylinder(cyl_center, axis, r, h)
    lo, hi = np.array([-0.15, -0.15, -0.05]), np.array([0.5, 0.15, 0.35])
    probe = _points(lo, hi, 16)
    assert not np.any(in_box(probe) & in_cyl(probe)), "the test body's primitives overlap"
    ref = _integrate(lambda p: in_box(p) | in_cyl(p), lo, hi, log2_n=19)
    assert mass.item() == pytest.approx(ref[0], rel=0.01)
    np.testing.assert_allclose(com[0].numpy(), ref[1], atol=1e-3)
    _assert_inertia_close(inertia[0].numpy(), ref[2])
    # Off-diagonal products of inertia are present (the offset cylinder) and reproduced.
    assert abs(ref[2][0, 2]) > 0.05 * np.abs(ref[2]).max()


def test_model_foot_and_thigh_bodies_against_their_geometry():
    params = body_params(TEMPLATE)
    foot_len = float(TEMPLATE[contacts.FOOT_BONES[0]])
    lo = foot_len * np.array([contacts.BOX_X[0], contacts.BOX_Y[0], contacts.BOX_Z[0]])
    hi = foot_len * np.array([contacts.BOX_X[1], contacts.BOX_Y[1], contacts.BOX_Z[1]])
    ref = _integrate(lambda p: np.ones(len(p), dtype=bool), lo, hi)
    ankle = contacts.ANKLES[0]
    assert params.mass[ankle].item() == pytest.approx(ref[0], rel=1e-6)
    np.testing.assert_allclose(params.com[ankle].numpy(), ref[1], atol=1e-3)
    _assert_inertia_close(params.inertia[ankle].numpy(), ref[2])

    knee_dir = skeleton.REST_DIRECTIONS[3]  # bone left_hip -> left_knee
    thigh = float(TEMPLATE[3])
    center = 0.5 * thigh * knee_dir
    inside = _in_cylinder(center, knee_dir, THIGH_RADIUS, thigh)
    ref = _integrate(inside, *_bounds(center, 0.5 * thigh + THIGH_RADIUS))
    assert params.mass[1].item() == pytest.approx(ref[0], rel=0.01)
    np.testing.assert_allclose(params.com[1].numpy(), ref[1], atol=1e-3)
    _assert_inertia_close(params.inertia[1].numpy(), ref[2])


# --- the body model --------------------------------------------------------------------------


def test_fields_and_shapes():
    params = body_params(TEMPLATE)
    assert params.mass.shape == (24,) and params.com.shape == (24, 3)
    assert params.inertia.shape == (24, 3, 3) and params.contact_offsets.shape == (8, 3)
    torch.testing.assert_close(params.offsets, rest_offsets(TEMPLATE))
    torch.testing.assert_close(params.bone_lengths, TEMPLATE)
    assert bool((params.mass > 0).all())
    assert sorted(set(PRIMITIVE_BODY)) == list(range(24))


@pytest.mark.parametrize("which", ["template", "fitted_mean"])
def test_mean_body_weighs_like_an_adult_with_anthropometric_fractions(which, mean_bone_lengths):
    bl = TEMPLATE if which == "template" else mean_bone_lengths
    params = body_params(bl)
    assert 60.0 <= params.total_mass.item() <= 85.0
    fractions = {k: v.item() for k, v in params.segment_fractions().items()}
    per_side = 2 * sum(fractions[k] for k in fractions if k not in ("head_neck", "trunk"))
    assert fractions["head_neck"] + fractions["trunk"] + per_side == pytest.approx(1.0)
    for name in ("head_neck", "trunk", "thigh", "shank", "upper_arm", "forearm"):
        assert fractions[name] == pytest.approx(DE_LEVA_FRACTIONS[name], rel=0.25), name
    assert fractions["hand"] == pytest.approx(DE_LEVA_FRACTIONS["hand"], rel=0.4)
    # The foot is the contact box of physmotion.body.contacts, fuller than a real foot.
    assert DE_LEVA_FRACTIONS["foot"] < fractions["foot"] < 2.5 * DE_LEVA_FRACTIONS["foot"]


def test_mass_scales_as_k_cubed_for_uniform_bodies_and_k_for_limbs():
    k = 1.25
    base, scaled = body_params(TEMPLATE), body_params(k * TEMPLATE)
    limbs = list(LIMB_BODIES)
    uniform = [j for j in range(24) if j not in LIMB_BODIES]
    torch.testing.assert_close(scaled.mass[limbs], k * base.mass[limbs])
    torch.testing.assert_close(scaled.mass[uniform], k**3 * base.mass[uniform])
    torch.testing.assert_close(scaled.com, k * base.com)
    torch.testing.assert_close(scaled.inertia[uniform], k**5 * base.inertia[uniform])
    expected = k**3 * base.mass[uniform].sum() + k * base.mass[limbs].sum()
    assert scaled.total_mass.item() == pytest.approx(expected.item(), rel=1e-12)
    assert {PRIMITIVE_KINDS[i] for i, b in enumerate(PRIMITIVE_BODY) if b in limbs} == {"cylinder"}


def test_gradcheck_body_params_wrt_bone_lengths():
    rng = np.random.default_rng(0)
    bl = TEMPLATE * torch.as_tensor(np.exp(rng.normal(scale=0.1, size=23)))
    bl = bl.clone().requires_grad_(True)

    def fn(x):
        p = body_params(x)
        return p.mass, p.com, p.inertia, p.contact_offsets

    assert torch.autograd.gradcheck(fn, (bl,))


def test_gradcheck_body_params_wrt_beta():
    direction = np.zeros(23)
    direction[[3, 4, 6, 7]] = 0.5  # longer legs (symmetric)
    direction -= direction.mean()
    direction /= np.linalg.norm(direction)
    space = ShapeSpace(
        mean=skeleton.TEMPLATE_BONE_LENGTHS,
        basis=np.stack([np.ones(23), direction]),
        prior_std=np.array([0.06, 0.1]),
    )
    beta = torch.tensor([0.05, -0.1], dtype=torch.float64, requires_grad=True)

    def fn(b):
        p = body_params_from_beta(space, b)
        return p.mass, p.com, p.inertia

    assert torch.autograd.gradcheck(fn, (beta,))
    grow = body_params_from_beta(space, torch.tensor([0.1, 0.0], dtype=torch.float64))
    assert grow.total_mass.item() > body_params(TEMPLATE).total_mass.item()


def test_contact_points_sit_on_the_foot_box_bottom_corners():
    bl = TEMPLATE.clone()
    bl[contacts.FOOT_BONES[1]] = 0.15  # left and right feet differ
    params = body_params(bl)
    torch.testing.assert_close(params.contact_offsets, contacts.contact_offsets(bl))
    prims = body_primitives(bl)
    for side, ankle in enumerate(contacts.ANKLES):
        i = next(
            p for p, b in enumerate(PRIMITIVE_BODY) if b == ankle and PRIMITIVE_KINDS[p] == "box"
        )
        center, half = prims.center[i].numpy(), 0.5 * prims.size[i].numpy()
        rot = prims.rotation[i].numpy()
        corners = np.array(
            [center + rot @ (np.array(s) * half) for s in itertools.product((-1, 1), repeat=3)]
        )
        bottom = corners[np.isclose(corners[:, 2], corners[:, 2].min())]
        length = float(bl[contacts.FOOT_BONES[side]])
        own = length * np.array(
            [[x, y, contacts.BOX_Z[0]] for x in contacts.BOX_X for y in contacts.BOX_Y]
        )
        got = params.contact_offsets[4 * side : 4 * side + 4].numpy()
        for ref in (bottom, own):
            assert len(ref) == 4
            np.testing.assert_allclose(
                np.array(sorted(map(tuple, got))), np.array(sorted(map(tuple, ref))), atol=1e-12
            )


def test_contact_points_world_in_a_random_pose():
    rng = np.random.default_rng(1)
    t = 5
    quats = Rotation.random(t * 24, random_state=2).as_quat()  # x, y, z, w
    wxyz = torch.as_tensor(np.roll(quats, 1, axis=-1).reshape(t, 24, 4))
    root = torch.as_tensor(rng.normal(size=(t, 3)))
    params = body_params(TEMPLATE)
    joints, glob = forward_kinematics(root, wxyz[:, 0], wxyz[:, 1:], params.offsets)
    points = contact_points_world(joints, glob, params).numpy()
    assert points.shape == (t, 8, 3)
    for side, ankle in enumerate(contacts.ANKLES):
        rot = Rotation.from_quat(np.roll(glob[:, ankle].numpy(), -1, axis=-1))
        for c in range(4):
            offset = params.contact_offsets[4 * side + c].numpy()
            expected = joints[:, ankle].numpy() + rot.apply(offset)
            np.testing.assert_allclose(points[:, 4 * side + c], expected, atol=1e-12)


def test_contact_model_constants_and_per_foot_grouping():
    assert contacts.NUM_CONTACTS == len(contacts.CONTACT_NAMES) == 8
    assert contacts.FRICTION_MU == 1.0  # SPEC.md, Table 6
    left = [i for i, n in enumerate(contacts.CONTACT_NAMES) if n.startswith("left_")]
    assert left == [0, 1, 2, 3]
    assert list(contacts.FOOT_OF_POINT) == [0, 0, 0, 0, 1, 1, 1, 1]
    assert contacts.CONTACT_ANKLE == (7,) * 4 + (8,) * 4
    assert [skeleton.JOINT_NAMES[a] for a in contacts.ANKLES] == ["left_ankle", "right_ankle"]
    x = np.arange(3 * 8 * 2).reshape(3, 8, 2)
    grouped = contacts.per_foot(x)
    assert grouped.shape == (3, 2, 4, 2)
    for i in range(8):
        np.testing.assert_array_equal(grouped[:, contacts.FOOT_OF_POINT[i], i % 4], x[:, i])


def test_inertia_tensors_are_physical(mean_bone_lengths):
    rng = np.random.default_rng(4)
    cases = [TEMPLATE, mean_bone_lengths]
    cases += [TEMPLATE * torch.as_tensor(np.exp(rng.normal(scale=0.2, size=23))) for _ in range(5)]
    for bl in cases:
        inertia = body_params(bl).inertia.numpy()
        np.testing.assert_allclose(inertia, inertia.transpose(0, 2, 1), atol=1e-14)
        eig = np.linalg.eigvalsh(inertia)  # ascending
        assert np.all(eig > 0)
        assert np.all(eig[:, 0] + eig[:, 1] >= eig[:, 2] * (1 - 1e-12))


def test_left_right_mirror_symmetry_and_leaves_past_their_joint():
    params = body_params(TEMPLATE)
    np.testing.assert_allclose(params.mass[MIRROR].numpy(), params.mass.numpy(), rtol=1e-12)
    np.testing.assert_allclose(params.com[MIRROR].numpy(), params.com.numpy() @ REFLECT, atol=1e-12)
    mirrored = REFLECT @ params.inertia.numpy() @ REFLECT
    np.testing.assert_allclose(params.inertia[MIRROR].numpy(), mirrored, atol=1e-12)
    names = skeleton.JOINT_NAMES
    com = {n: params.com[names.index(n)].numpy() for n in ("head", "left_hand", "left_foot")}
    assert com["head"][2] > 0.03  # above the head joint
    assert com["left_hand"][0] > 0.02  # past the hand joint, along the arm (+x)
    assert com["left_foot"][1] < -0.01  # ahead of the ball of the foot (-y)


def test_batched_and_float32(mean_bone_lengths):
    both = torch.stack([TEMPLATE, mean_bone_lengths])
    batched = body_params(both)
    assert batched.mass.shape == (2, 24) and batched.inertia.shape == (2, 24, 3, 3)
    for i, bl in enumerate((TEMPLATE, mean_bone_lengths)):
        single = body_params(bl)
        torch.testing.assert_close(batched.inertia[i], single.inertia)
        torch.testing.assert_close(batched.com[i], single.com)
    single = body_params(TEMPLATE.float())
    assert single.mass.dtype == torch.float32 and single.inertia.dtype == torch.float32
    torch.testing.assert_close(
        single.inertia.double(), body_params(TEMPLATE).inertia, rtol=1e-5, atol=1e-7
    )


# --- the whole body's centre of mass ----------------------------------------------------------


def _rest_joints(bl: torch.Tensor) -> np.ndarray:
    """(24, 3) rest-pose joint positions, pelvis at 0, summed along the tree by hand."""
    off = skeleton.rest_offsets(bl.numpy())
    pos = np.zeros((24, 3))
    for j in range(1, 24):
        pos[j] = pos[skeleton.PARENTS[j]] + off[j]
    return pos


def _posed(params: BodyParams, t: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    quats = Rotation.random(t * 24, random_state=seed).as_quat()  # x, y, z, w
    wxyz = torch.as_tensor(np.roll(quats, 1, axis=-1).reshape(t, 24, 4))
    root = torch.as_tensor(np.random.default_rng(seed).normal(size=(t, 3)))
    return forward_kinematics(root, wxyz[:, 0], wxyz[:, 1:], params.offsets)


def test_center_of_mass_is_the_primitives_masses_at_their_centres_summed_by_hand():
    bl = TEMPLATE.clone()
    bl[2] = 0.2  # a longer spine1 bone (pelvis -> spine1) than the template
    params = body_params(bl)
    pos = _rest_joints(bl)
    prims = body_primitives(bl)
    mass, centre, _ = prims.mass_properties()
    world = pos[list(prims.body)] + centre.numpy()  # rest pose: body frames are world axes
    expected = (mass.numpy()[:, None] * world).sum(0) / mass.sum().item()
    # a rigid motion of the whole body (root rotation q, translation t) moves it rigidly
    q = Rotation.from_rotvec([0.3, -1.1, 0.7])
    t = np.array([1.0, -2.0, 0.5])
    wxyz = np.roll(q.as_quat(), 1)
    root_quat = torch.as_tensor(np.stack([[1.0, 0, 0, 0], wxyz]))
    local = torch.zeros(2, 23, 4, dtype=torch.float64)
    local[..., 0] = 1.0
    root_pos = torch.as_tensor(np.stack([np.zeros(3), t]))
    joints, glob = forward_kinematics(root_pos, root_quat, local, params.offsets)
    com = center_of_mass(joints, glob, params).numpy()
    np.testing.assert_allclose(com[0], expected, atol=1e-12)
    np.testing.assert_allclose(com[1], t + q.apply(expected), atol=1e-12)
    # the whole body's centre lies between the knees and the neck, on the midline
    assert abs(expected[0]) < 1e-12 and pos[4, 2] < expected[2] < pos[12, 2]


def test_joints_only_form_is_exact_for_centres_on_the_lines_in_any_pose():
    rng = np.random.default_rng(3)
    real = body_params(TEMPLATE)
    s = rng.uniform(-0.2, 1.2, 24)
    com = torch.zeros(24, 3, dtype=torch.float64)
    for j, (a, b) in enumerate(COM_LINES):
        if a == j:  # on the bone to the child b, rigidly in body j's frame
            com[j] = s[j] * real.offsets[b]
        else:  # a leaf: its centre at the joint itself (s = 1)
            s[j] = 1.0
    params = BodyParams(
        offsets=real.offsets,
        bone_lengths=real.bone_lengths,
        mass=torch.as_tensor(rng.uniform(0.5, 10.0, 24)),
        com=com,
        inertia=real.inertia,
        contact_offsets=real.contact_offsets,
    )
    np.testing.assert_allclose(joint_com_fractions(params).numpy(), s, atol=1e-12)
    joints, glob = _posed(params, 6, seed=5)
    full = center_of_mass(joints, glob, params).numpy()
    np.testing.assert_allclose(joints_center_of_mass(joints.numpy(), params), full, atol=1e-12)


def test_joints_only_form_of_the_real_model_and_its_unseen_joints():
    params = body_params(TEMPLATE)
    joints, glob = _posed(params, 4, seed=6)
    full = center_of_mass(joints, glob, params).numpy()
    approx = joints_center_of_mass(joints.numpy(), params)
    assert np.linalg.norm(approx - full, axis=-1).max() < 0.02  # the offsets across the lines
    # limbs are cylinders centred on their bone; the lines are the ones the docs name
    lines = dict(enumerate(COM_LINES))
    assert lines[0] == (0, 3) and lines[9] == (9, 12) and lines[15] == (12, 15)
    np.testing.assert_allclose(joint_com_fractions(params).numpy()[list(LIMB_BODIES)], 0.5)
    # an unseen joint drops the bodies on its lines: the same as those bodies weighing nothing
    seen = np.ones((4, 24), bool)
    # left wrist: the forearm (18 -> 20), the palm (20 -> 22) and the fingers (20 -> 22) go
    seen[1, 20] = False
    seen[2] = False
    got = joints_center_of_mass(joints.numpy(), params, seen)
    np.testing.assert_allclose(got[[0, 3]], approx[[0, 3]], atol=1e-12)
    assert np.isnan(got[2]).all()
    light = BodyParams(**{**vars(params), "mass": params.mass.clone()})
    light.mass[[18, 20, 22]] = 0.0
    np.testing.assert_allclose(got[1], joints_center_of_mass(joints.numpy()[1:2], light)[0])

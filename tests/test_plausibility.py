"""Physical-plausibility metrics, force checks and their evaluation (physmotion.evaluation:
plausibility, force_checks, estimation).

References are independent of the code under test: statics (the feet carry m g, the centre of
pressure sits under the centre of mass, from the mass model's own forward kinematics), free
fall, the friction pyramid's bound on horizontal force, local optimality of the best forces
under physmotion.dynamics.rnea itself, and hand-made points, forces and labels with known answers.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
import torch

from physmotion.body import contacts, kinematics, skeleton
from physmotion.body.rotations import quat_exp, quat_mul, quat_rotate, quat_to_matrix
from physmotion.dynamics import rnea as dynamics
from physmotion.dynamics.finite_differences import finite_differences
from physmotion.evaluation import estimation as evaluation
from physmotion.evaluation import force_checks as fc
from physmotion.evaluation import plausibility as pl
from physmotion.evaluation.metrics import METRIC_NAMES
from physmotion.io.artifacts import Artifact, motion_datasets, write_artifact

G = pl.GRAVITY
FPS = 50.0
BONES = skeleton.TEMPLATE_BONE_LENGTHS


@pytest.fixture(autouse=True)
def _one_torch_thread():
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


def _rest_motion(t: int, lift_m: float = 0.0) -> dict[str, np.ndarray]:
    """The rest pose (legs straight down) held still, foot-box soles ``lift_m`` above z = 0."""
    rp = np.zeros((t, 3))
    rq = np.tile([1.0, 0.0, 0.0, 0.0], (t, 1))
    lq = np.tile([1.0, 0.0, 0.0, 0.0], (t, skeleton.NUM_JOINTS - 1, 1))
    sole = pl.contact_points_from_motion(rp, rq, lq, BONES)[..., 2].min()
    rp[:, 2] = lift_m - sole
    return {"root_pos": rp, "root_quat": rq, "local_quat": lq, "bone_lengths": BONES.copy()}


def _com(m: dict[str, np.ndarray]) -> np.ndarray:
    """(T, 3) centre of mass from the mass model and forward kinematics (independent path)."""
    body = pl.body_of(m["bone_lengths"])
    rp, rq, lq = (torch.as_tensor(m[k]) for k in ("root_pos", "root_quat", "local_quat"))
    joints, glob = kinematics.forward_kinematics(rp, rq, lq, body.offsets)
    coms = joints + quat_rotate(glob, body.com.expand(rp.shape[0], skeleton.NUM_JOINTS, 3))
    return ((body.mass[:, None] * coms).sum(1) / body.mass.sum()).numpy()


def _mass() -> float:
    return float(pl.body_of(BONES).total_mass)


# --- best non-negative forces -----------------------------------------------------------------


def _quat(axis_angle: list[float]) -> np.ndarray:
    return quat_exp(torch.as_tensor(axis_angle, dtype=torch.float64)).numpy()


def _posed(m: dict[str, np.ndarray], pose: str) -> dict[str, np.ndarray]:
    """``rest``; ``yawed`` (the whole body turned 40 degrees about z); ``bent`` (turned, the
    pelvis pitched 20 degrees forward, the hips pitched back so the legs stay vertical), soles
    on the ground."""
    if pose == "rest":
        return m
    m = {k: v.copy() for k, v in m.items()}
    yaw = _quat([0.0, 0.0, math.radians(40)])
    m["root_quat"][:] = yaw
    if pose == "bent":
        pitch = math.radians(20)
        m["root_quat"][:] = quat_mul(torch.as_tensor(yaw), torch.as_tensor(_quat([pitch, 0, 0])))
        for hip in (
            skeleton.JOINT_NAMES.index("left_hip"),
            skeleton.JOINT_NAMES.index("right_hip"),
        ):
            m["local_quat"][:, hip - 1] = _quat([-pitch, 0.0, 0.0])
    m["root_pos"][:, 2] -= pl.contact_points_from_motion(**m)[..., 2].min()  # back on the ground
    return m


@pytest.mark.parametrize("pose", ["rest", "yawed", "bent"])
def test_standing_still_best_forces_carry_the_weight_under_the_com(pose):
    m = _posed(_rest_motion(12), pose)
    # the legs stay vertical: the soles stay flat on the ground
    np.testing.assert_allclose(pl.contact_points_from_motion(**m)[..., 2], 0.0, atol=1e-12)
    best = pl.best_nonnegative_forces(**m, fps=FPS)
    inner = slice(1, -1)
    assert np.isnan(best.residual_per_kg[[0, -1]]).all() and np.isnan(best.forces[[0, -1]]).all()
    assert np.abs(best.residual_per_kg[inner]).max() < 1e-8
    f = best.forces[inner]
    assert (f[..., 2] >= 0).all()
    # the friction pyramid (mu = 1, 4 edges) sits inside the cone
    assert (np.linalg.norm(f[..., :2], axis=-1) <= f[..., 2] + 1e-9).all()
    np.testing.assert_allclose(f[..., 2].sum(-1), _mass() * G, rtol=1e-9)
    np.testing.assert_allclose(f[..., :2].sum(1), 0.0, atol=1e-6)
    cop = fc.center_of_pressure(f, pl.contact_points_from_motion(**m)[inner], 1.0)
    np.testing.assert_allclose(cop, _com(m)[inner, :2], atol=1e-9)
    assert pl.root_residual_N_per_kg(best.residual_per_kg) < 1e-8


def test_static_body_in_the_air_keeps_gravity_as_its_residual():
    m = _rest_motion(10, lift_m=1.0)
    best = pl.best_nonnegative_forces(**m, fps=FPS)
    assert not best.allowed.any()
    np.testing.assert_allclose(best.forces[1:-1], 0.0)
    assert pl.root_residual_N_per_kg(best.residual_per_kg) == pytest.approx(G, rel=1e-9)
    # in the root frame (identity here) the unexplained force points up: the missing support
    np.testing.assert_allclose(best.residual_per_kg[1:-1, :3], [[0.0, 0.0, G]] * 8, atol=1e-9)
    # without the height restriction the feet in the air would "explain" the hovering
    free = pl.best_nonnegative_forces(**m, fps=FPS, max_height_m=None)
    assert pl.root_residual_N_per_kg(free.residual_per_kg) < 1e-8


def test_free_fall_has_zero_residual_without_forces():
    m = _rest_motion(15, lift_m=2.0)
    time = np.arange(15) / FPS
    m["root_pos"][:, 2] -= 0.5 * G * time**2  # falls from 2 m: 0.96 m in 0.28 s, still airborne
    best = pl.best_nonnegative_forces(**m, fps=FPS)
    assert not best.allowed.any()
    assert pl.root_residual_N_per_kg(best.residual_per_kg) < 1e-8
    assert pl.root_residual_torque_Nm_per_kg(best.residual_per_kg) < 1e-8


def test_too_fast_a_horizontal_push_is_bounded_by_friction_and_locally_optimal():
    """Sliding the standing body at 1.5 g: with mu = 1 the feet give at most |F_x| <= F_z, so
    ||residual force|| >= (a - g) / sqrt(2); and no feasible change of the forces lowers the
    residual computed by physmotion.dynamics.rnea itself (checks the NNLS's linear model)."""
    t, acc = 9, 1.5 * G
    m = _rest_motion(t)
    m["root_pos"][:, 0] += 0.5 * acc * (np.arange(t) / FPS) ** 2
    best = pl.best_nonnegative_forces(**m, fps=FPS, max_height_m=None)
    force_norm = np.linalg.norm(best.residual_per_kg[1:-1, :3], axis=-1)
    assert (force_norm >= (acc - G) / math.sqrt(2) - 1e-9).all()

    def objective(forces: np.ndarray) -> np.ndarray:
        r = pl.root_residual_per_kg(**m, fps=FPS, forces=forces)
        return (r[1:-1] ** 2).sum(-1)

    base = objective(np.nan_to_num(best.forces))
    np.testing.assert_allclose(base, (best.residual_per_kg[1:-1] ** 2).sum(-1), rtol=1e-12)
    rng = np.random.default_rng(0)
    edges = contacts.pyramid_edges()
    for _ in range(20):
        delta = np.einsum("tik,kc->tic", rng.random((t, 8, 4)), edges) * 5.0  # adds force
        assert (objective(np.nan_to_num(best.forces) + delta) >= base - 1e-9).all()


def test_the_nnls_columns_are_the_dynamics_affine_map_of_the_forces():
    """The closed-form columns of best_nonnegative_forces against the exact derivative of
    physmotion.dynamics.rnea.root_residual in the forces (autograd: root_residual_affine)."""
    m = _posed(_rest_motion(7), "bent")
    m["root_pos"][:, :2] += 0.3 * (np.arange(7)[:, None] / FPS) ** 2 * [1.0, -2.0]  # accelerates
    rp, rq, lq = (torch.as_tensor(m[k]) for k in ("root_pos", "root_quat", "local_quat"))
    body = pl.body_of(m["bone_lengths"])
    d = finite_differences(rp, rq, lq, FPS, scheme="paper")
    r0, jac = dynamics.root_residual_affine(d, body, method="composite")
    kept = d.frames.numpy()
    points = pl.contact_points_from_motion(**m)[kept]
    edges = contacts.pyramid_edges()
    rot0 = quat_to_matrix(rq).numpy()[kept]
    columns = pl._pyramid_columns(points, m["root_pos"][kept], rot0, edges)
    mass = float(body.total_mass)
    # lambda_ik = 1 is the force m g e_k at point i: the residual per kg falls by the column
    jac_i = jac.numpy().reshape(len(kept), 6, 8, 3)
    expected = -np.einsum("tric,kc->tikr", jac_i, edges) * G  # m g / m
    np.testing.assert_allclose(columns, expected, atol=1e-10)
    r = pl.root_residual_per_kg(**m, fps=FPS)[kept]
    np.testing.assert_allclose(r, r0.numpy() / mass, atol=1e-10)


def test_pyramid_edges_lie_on_the_cone():
    e = contacts.pyramid_edges(mu=0.5, n=4)
    np.testing.assert_allclose(
        e, [[0.5, 0, 1], [0, 0.5, 1], [-0.5, 0, 1], [0, -0.5, 1]], atol=1e-15
    )
    with pytest.raises(ValueError, match="3 edges"):
        contacts.pyramid_edges(n=2)


# --- residual, penetration, labels, skate -----------------------------------------------------


def test_residual_means_skip_the_end_frames():
    r = np.full((4, 6), np.nan)
    r[1] = [3.0, 4.0, 0.0, 0.0, 0.0, 1.0]
    r[2] = [0.0, 0.0, 1.0, 0.0, 2.0, 0.0]
    assert pl.root_residual_N_per_kg(r) == pytest.approx(3.0)
    assert pl.root_residual_torque_Nm_per_kg(r) == pytest.approx(1.5)
    assert math.isnan(pl.root_residual_N_per_kg(np.full((2, 6), np.nan)))


def test_penetration_of_hand_made_points():
    pts = np.zeros((2, 8, 3))
    pts[..., 2] = 0.05
    pts[0, 0, 2] = -0.01
    pts[1, 5, 2] = -0.03
    pts[1, 6, 2] = 0.0  # on the ground is not below it
    assert pl.penetration_mm(pts) == pytest.approx(20.0)
    assert pl.penetration_max_mm(pts) == pytest.approx(30.0)
    assert pl.penetration_frac(pts) == pytest.approx(2 / 16)
    above = np.full((3, 8, 3), 0.01)
    assert pl.penetration_mm(above) == 0.0 and pl.penetration_max_mm(above) == 0.0
    assert pl.penetration_frac(above) == 0.0
    # a raised ground: the same points are 40 mm and 60 mm below z = 0.03
    assert pl.penetration_max_mm(pts, ground_z=0.03) == pytest.approx(60.0)


def test_gt_contact_labels_of_a_hand_made_trajectory():
    t = 6
    pts = np.zeros((t, 8, 3))
    pts[:, 0, 2] = 0.01  # low and still: contact
    pts[:, 1, 2] = 0.05  # still but too high
    pts[:, 2, 2] = 0.01
    pts[:, 2, 0] = np.arange(t) * 0.01  # low but 0.5 m/s
    pts[:, 3, 2] = -0.02  # below the ground, still: contact
    pts[:, 4, 2] = 0.01
    pts[:, 4, 1] = np.arange(t) * 0.002  # low, 0.1 m/s: contact
    pts[:, 5:, 2] = 0.5
    lab = pl.gt_contact_labels(pts, FPS, height_m=0.03, speed_mps=0.2)
    assert lab.shape == (t, 8)
    assert lab[:, [0, 3, 4]].all() and not lab[:, [1, 2, 5, 6, 7]].any()
    assert pl.gt_contact_frac(lab) == pytest.approx(3 / 8)


def test_foot_skate_counts_only_frame_pairs_in_contact():
    t = 5
    pts = np.zeros((t, 8, 3))
    pts[:, 0, 0] = np.arange(t) * 0.002  # 2 mm per frame along x
    pts[:, 1, :2] = np.arange(t)[:, None] * np.array([0.003, 0.004])  # 5 mm per frame
    lab = np.zeros((t, 8), dtype=bool)
    lab[:, 0] = True  # 4 pairs of 2 mm
    lab[:2, 1] = True  # 1 pair of 5 mm
    lab[3, 1] = True  # isolated frame: no pair
    assert pl.foot_skate_mm(pts, lab) == pytest.approx((4 * 2.0 + 5.0) / 5)
    assert math.isnan(pl.foot_skate_mm(pts, np.zeros((t, 8), dtype=bool)))


# --- force checks -----------------------------------------------------------------------------


def test_friction_and_cap_violations_of_hand_made_forces():
    weight = 700.0
    f = np.zeros((2, 8, 3))
    f[..., 2] = 100.0
    f[0, 0] = [60.0, 80.0, 100.0]  # ||f_t|| = 100 = mu f_n: on the cone
    f[0, 1] = [120.0, 160.0, 100.0]  # ||f_t|| = 200: 100 N outside
    f[1, 2] = [0.0, 30.0, 20.0]  # 10 N outside
    f[1, 3] = [0.0, 0.0, 800.0]  # 100 N over the cap
    f[1, 4] = [0.0, 0.0, -5.0]  # pulls
    assert fc.normal_force_min_N(f) == pytest.approx(-5.0)
    # the pulling point is outside the cone too (0 - (-5) = 5 N)
    assert fc.friction_violation_frac(f, mu=1.0, tol_N=1.0) == pytest.approx(3 / 16)
    assert fc.friction_violation_frac(f, mu=1.0, tol_N=20.0) == pytest.approx(1 / 16)
    assert fc.friction_violation_max_N(f, mu=1.0) == pytest.approx(100.0)
    assert fc.friction_violation_max_N(f, mu=2.0) == pytest.approx(10.0)  # 200 - 2 * 100 = 0
    assert fc.force_cap_violation_frac(f, weight, tol_N=1.0) == pytest.approx(1 / 16)
    assert fc.force_cap_violation_max_N(f, weight) == pytest.approx(100.0)
    ok = np.zeros((3, 8, 3))
    ok[..., 2] = 10.0
    assert (
        fc.friction_violation_max_N(ok) == 0.0 and fc.force_cap_violation_max_N(ok, weight) == 0.0
    )
    nan_frames = np.full((3, 8, 3), np.nan)
    assert math.isnan(fc.normal_force_min_N(nan_frames))
    assert math.isnan(fc.friction_violation_frac(nan_frames))


def test_swing_load_fraction():
    weight = 800.0
    t = 4
    lab = np.zeros((t, 8), dtype=bool)
    lab[:, :4] = True  # left foot in contact throughout
    lab[:2, 4] = True  # right foot: one point in contact in frames 0, 1, swing in 2, 3
    f = np.zeros((t, 8, 3))
    f[:, :4, 2] = 150.0  # load on the stance foot does not count
    f[:, 4:, 2] = 20.0  # 80 N on the right foot (10% bw)
    f[3, 5, 2] = -40.0  # pulling does not offset the load: max(f_z, 0)
    np.testing.assert_array_equal(fc.swing_feet(lab), [[0, 0], [0, 0], [0, 1], [0, 1]])
    assert fc.swing_load_frac_bw(f, lab, weight) == pytest.approx((0.1 + 60 / 800) / 4)


def _square_points(t: int) -> np.ndarray:
    """Left foot's 4 points on the unit square at the origin, the right foot's at x in [3, 4]."""
    sq = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    pts = np.zeros((t, 8, 3))
    pts[:, :4, :2] = sq
    pts[:, 4:, :2] = sq + np.array([3.0, 0.0])
    return pts


def test_cop_inside_and_outside_a_known_square():
    weight = 1000.0
    t = 6
    pts = _square_points(t)
    lab = np.zeros((t, 8), dtype=bool)
    lab[:, :4] = True  # support: the left unit square
    f = np.zeros((t, 8, 3))
    f[0, :4, 2] = 250.0  # CoP at (0.5, 0.5): inside
    f[1, 0, 2], f[1, 4, 2] = 500.0, 500.0  # CoP at (1.5, 0): outside by 0.5 m
    f[2, 1, 2], f[2, 4, 2] = 990.0, 10.0  # CoP at (1.02, 0): outside by 2 cm
    f[3, 1, 2], f[3, 4, 2] = 997.0, 3.0  # CoP at (1.006, 0): within the 1 cm margin
    f[4, :4, 2] = 10.0  # 40 N < 5% bw: not scored
    f[5, 2, 2], f[5, 3, 2] = 400.0, 400.0  # CoP at (0.5, 1): on the edge
    cop = fc.center_of_pressure(f, pts, 0.05 * weight)
    np.testing.assert_allclose(cop[0], [0.5, 0.5])
    np.testing.assert_allclose(cop[1], [1.5, 0.0])
    assert np.isnan(cop[4]).all()
    inside = fc.cop_inside_support(f, pts, lab, weight)
    np.testing.assert_array_equal(inside[[0, 1, 2, 3, 5]], [1.0, 0.0, 0.0, 1.0, 1.0])
    assert np.isnan(inside[4])
    assert fc.cop_inside_support_frac(inside) == pytest.approx(3 / 5)
    # frames without GT contact have no support at all; no scored frame at all is n/a
    no_contact = fc.cop_inside_support(f[:1], pts[:1], np.zeros((1, 8), bool), weight)
    assert fc.cop_inside_support_frac(no_contact) == 0.0
    unloaded = fc.cop_inside_support(f[4:5], pts[4:5], lab[4:5], weight)
    assert math.isnan(fc.cop_inside_support_frac(unloaded))


def test_cop_support_is_the_whole_sole_of_a_foot_on_the_ground():
    """A foot with only its heel corners in GT contact supports with its whole sole; a foot in
    swing (no point in contact) supports nothing."""
    weight = 1000.0
    pts = _square_points(2)  # left foot: the unit square, corners 0-3; right foot 3 m away
    lab = np.zeros((2, 8), dtype=bool)
    lab[:, [2, 3]] = True  # only two corners of the left foot touch in the ground truth
    f = np.zeros((2, 8, 3))
    f[0, [0, 1], 2] = 500.0  # the CoP on the two corners the GT has lifted: still on the sole
    f[1, 4:, 2] = 250.0  # all load on the right foot, which is in swing
    inside = fc.cop_inside_support(f, pts, lab, weight)
    np.testing.assert_array_equal(inside, [1.0, 0.0])


def test_convex_hull_and_degenerate_support():
    hull = fc.convex_hull_2d(np.array([[0, 0], [2, 0], [2, 2], [0, 2], [1, 1], [1, 0]]))
    assert len(hull) == 4
    assert fc.distance_to_polygon(np.array([1.0, 1.0]), hull) == 0.0
    assert fc.distance_to_polygon(np.array([3.0, 1.0]), hull) == pytest.approx(1.0)
    assert fc.distance_to_polygon(np.array([3.0, 3.0]), hull) == pytest.approx(math.sqrt(2))
    seg = fc.convex_hull_2d(np.array([[0, 0], [1, 0], [2, 0]]))  # collinear: a segment
    assert len(seg) == 2
    assert fc.distance_to_polygon(np.array([1.0, 0.5]), seg) == pytest.approx(0.5)
    point = fc.convex_hull_2d(np.ones((3, 2)))  # three times the same point
    assert len(point) == 1 and fc.distance_to_polygon(np.array([1.0, 0.0]), point) == 1.0
    assert fc.distance_to_polygon(np.zeros(2), fc.convex_hull_2d(np.zeros((0, 2)))) == math.inf


# --- evaluation -------------------------------------------------------------------------------

META = {"dataset": "toy", "subject": "s1", "sequence": "q1", "split": "val", "chunk": "c00"}


def _write_motion(path, stage, m, action, extra=None, attrs=None, fps=FPS):
    joints, glob = kinematics.forward_kinematics_np(
        m["root_pos"], m["root_quat"], m["local_quat"], m["bone_lengths"]
    )
    motion = {**m, "joints": joints, "global_quat": glob}
    datasets = motion_datasets(motion)
    datasets.update(extra or {})
    write_artifact(
        path,
        stage,
        fps,
        datasets,
        config={"ground_offset_m": 0.0},
        attrs={**META, "action": action, **(attrs or {})},
        float64=list(datasets),
    )


def _chunk(tmp_path, action="standing", stored_residual=None):
    t = 20
    gt = _rest_motion(t)
    _write_motion(tmp_path / "ingest.h5", "ingest", gt, action)
    kin = {k: v.copy() for k, v in gt.items()}
    kin["root_pos"][:, 2] -= 0.004  # sinks 4 mm: every point-frame penetrates
    kin["root_pos"][:, 0] += np.arange(t) * 0.001  # slides 1 mm per frame
    _write_motion(tmp_path / "kinfit.h5", "kinfit", kin, action)
    mass = _mass()
    forces = np.zeros((t, 8, 3))
    forces[:, :, 2] = mass * G / 8  # the weight on 8 points, CoP at the foot-box centres
    forces[:, 0, 0] = 1.5 * forces[:, 0, 2]  # one point outside its friction cone
    extra = {
        "contact/forces": (forces, "N"),
        "contact/points": (pl.contact_points_from_motion(**gt), "m"),
    }
    if stored_residual is not None:
        extra["dynamics/root_residual"] = (stored_residual, "N/kg, N m/kg")
    _write_motion(tmp_path / "physfit.h5", "physfit", gt, action, extra, {"body_mass_kg": mass})
    stages = {s: str(tmp_path / f"{s}.h5") for s in ("kinfit", "physfit")}
    return tmp_path / "ingest.h5", stages


def test_evaluate_chunk_columns_and_nan_pattern(tmp_path):
    gt_path, stages = _chunk(tmp_path)
    table = evaluation.evaluate_chunk(gt_path, stages, {"contact_height_m": 0.03, "extra_fps": []})
    assert list(table["stage"]) == ["gt", "kinfit", "physfit"]
    for col in ("residual_forces", *pl.PLAUSIBILITY_NAMES, "mpjpe_mm"):
        assert col in table
    rows = table.set_index("stage")
    assert list(rows["residual_forces"]) == ["best_nonneg", "best_nonneg", "estimated"]
    assert rows.loc["gt", ["mpjpe_mm", "root_err_mm"]].isna().all()
    assert rows.loc["kinfit", "root_err_mm"] == pytest.approx(np.hypot(4.0, np.arange(20)).mean())
    # ground truth standing still on the ground: supported, no penetration, no skate
    assert rows.loc["gt", "root_residual_N_per_kg"] < 1e-4
    assert rows.loc["gt", "penetration_mm"] == 0.0 and rows.loc["gt", "foot_skate_mm"] < 1e-6
    assert rows.loc["gt", "gt_contact_frac"] == 1.0
    assert rows.loc["kinfit", "penetration_frac"] == 1.0
    assert rows.loc["kinfit", "penetration_mm"] == pytest.approx(4.0, abs=1e-3)
    assert rows.loc["kinfit", "foot_skate_mm"] == pytest.approx(1.0, abs=1e-6)
    force_cols = list(pl.FORCE_CHECK_NAMES[:-1])
    assert rows.loc["kinfit", force_cols].isna().all()
    no_swing = [c for c in force_cols if c != "swing_load_frac_bw"]
    assert rows.loc["gt", no_swing].isna().all()
    # the ground truth's own best forces as the swing reference: standing, nothing in swing
    assert rows.loc["gt", "swing_load_frac_bw"] == 0.0
    phys = rows.loc["physfit"]
    assert phys[force_cols].notna().all()
    assert phys["normal_force_min_N"] == pytest.approx(_mass() * G / 8, rel=1e-6)
    assert phys["friction_violation_frac"] == pytest.approx(1 / 8)
    assert phys["friction_violation_max_N"] == pytest.approx(0.5 * _mass() * G / 8, rel=1e-6)
    assert phys["force_cap_violation_frac"] == 0.0 and phys["swing_load_frac_bw"] == 0.0
    assert phys["cop_inside_support_frac"] == 1.0 and phys["cop_frames"] == 20
    # these forces hold the weight but push sideways: the residual (computed) sees the push
    push = 1.5 * G / 8  # N/kg along -x in the root frame
    assert phys["root_residual_N_per_kg"] == pytest.approx(push, rel=1e-3)


def test_a_stored_residual_is_used_and_non_standing_skips_the_cop(tmp_path):
    stored = np.full((20, 6), np.nan)
    stored[1:-1] = [0.0, 3.0, 4.0, 1.0, 0.0, 0.0]
    gt_path, stages = _chunk(tmp_path, action="walking", stored_residual=stored)
    table = evaluation.evaluate_chunk(gt_path, stages)  # default rates: 50 and 25 fps
    assert list(zip(table["fps"], table["stage"], strict=True)) == [
        (r, s) for r in (50.0, 25.0) for s in ("gt", "kinfit", "physfit")
    ]
    rows = table[table["fps"] == 50].set_index("stage")
    assert rows.loc["physfit", "root_residual_N_per_kg"] == pytest.approx(5.0)
    assert rows.loc["physfit", "root_residual_torque_Nm_per_kg"] == pytest.approx(1.0)
    assert math.isnan(rows.loc["physfit", "cop_inside_support_frac"])
    assert rows.loc["physfit", "cop_frames"] == 0
    # At 25 fps the stored (50 fps) residual is not used: recomputed from the motion and the
    # forces at frames 0, 2, 4, ..., it is the sideways push of the still body's forces.
    half = table[table["fps"] == 25].set_index("stage")
    assert (half["frames"] == 10).all()
    assert half.loc["physfit", "root_residual_N_per_kg"] == pytest.approx(1.5 * G / 8, rel=1e-3)
    # the kinematic fit slides 1 mm per 50 fps frame: 2 mm per 25 fps frame
    assert rows.loc["kinfit", "foot_skate_mm"] == pytest.approx(1.0, abs=1e-6)
    assert half.loc["kinfit", "foot_skate_mm"] == pytest.approx(2.0, abs=1e-6)


def test_summary_is_nan_aware_and_markdown_prints_na(tmp_path):
    gt_path, stages = _chunk(tmp_path)
    per_chunk = evaluation.evaluate_chunk(gt_path, stages)
    other = per_chunk.copy()
    other["chunk"] = "c01"
    other["frames"] = 60
    other.loc[other["stage"] == "physfit", "friction_violation_frac"] = np.nan
    other["penetration_max_mm"] = 99.0
    table = evaluation.summarize(pd.concat([per_chunk, other], ignore_index=True))
    at_50 = table[table["fps"] == 50]
    row = at_50[(at_50["action"] == "all") & (at_50["stage"] == "physfit")].iloc[0]
    assert row["frames"] == 80 and row["chunks"] == 2
    half = table[(table["fps"] == 25) & (table["action"] == "all") & (table["stage"] == "physfit")]
    assert half["frames"].item() == 10 + 60 and half["chunks"].item() == 2
    assert row["friction_violation_frac"] == pytest.approx(1 / 8)  # only the chunk with a value
    assert row["penetration_max_mm"] == 99.0  # a maximum, not a mean
    kin = at_50[(at_50["action"] == "all") & (at_50["stage"] == "kinfit")].iloc[0]
    assert math.isnan(kin["normal_force_min_N"])
    text = evaluation.markdown_tables(table, "toy", FPS, {"friction_mu": 1.0})
    est, phys = text.split("# Physics plausibility")
    assert est.startswith("# Estimation metrics: dataset `toy`, 50 and 25 fps")
    assert "| kinfit |" in est and "| gt |" not in est
    assert "| gt | 80 | best_nonneg |" in phys and "| gt | 70 | best_nonneg |" in phys
    assert "n/a" in phys and "best non-negative forces" in phys
    assert "every 2nd frame: frames 0, 2, 4, ..." in est and "frames 0, 2, 4, ..." in phys
    for part in (est, phys):  # per split and action, the working rate first
        headings = [ln for ln in part.splitlines() if ln.startswith("## ")]
        assert headings == [
            f"## split `val`, action `{a}`, {r} fps" for a in ("all", "standing") for r in (50, 25)
        ]


def test_nan_weighted_mean():
    assert evaluation.nan_weighted_mean(np.array([1.0, np.nan, 3.0]), np.array([1, 5, 3])) == 2.5
    assert math.isnan(evaluation.nan_weighted_mean(np.array([np.nan]), np.array([1.0])))
    assert evaluation.nan_weighted_mean(np.array([0.0, 0.0]), np.array([0.0, 0.0])) == 0.0


def test_swing_uses_height_only_labels_so_a_rolling_stance_foot_is_not_in_swing():
    """Points on the ground that move fast (a rolling foot) are not in contact by the SPEC
    labels (speed > 0.2 m/s) but are on the ground: the swing check must not count their load.
    """
    t, fps = 10, 50.0
    pts = np.zeros((t, 8, 3))
    pts[:, :4, 0] = np.arange(t)[:, None] * 0.01  # left foot's points slide 0.5 m/s on z = 0
    pts[:, 4:, 2] = 0.2  # right foot 20 cm up: a real swing foot
    labels = pl.gt_contact_labels(pts, fps, 0.03, 0.2)
    ground = pl.gt_ground_labels(pts, 0.03)
    assert not labels[:, :4].any() and ground[:, :4].all() and not ground[:, 4:].any()
    forces = np.zeros((t, 8, 3))
    weight = 700.0
    forces[:, :4, 2] = weight / 4  # the rolling left foot carries the body
    forces[:, 4, 2] = 0.1 * weight  # and the swing foot a tenth of it
    assert fc.swing_load_frac_bw(forces, ground, weight) == pytest.approx(0.1)
    assert fc.swing_load_frac_bw(forces, labels, weight) == pytest.approx(1.1)


def test_missing_stage_rows_name_the_chunk_and_stage():
    rows = []
    for chunk, stages in (("c00", ["gt", "kinfit", "physfit"]), ("c01", ["gt", "kinfit"])):
        for stage in stages:
            rows.append(
                {"dataset": "d", "subject": "s1", "sequence": "q", "chunk": chunk, "stage": stage}
            )
    per_chunk = pd.DataFrame(rows)
    assert evaluation.missing_stage_rows(per_chunk, ["kinfit", "physfit"]) == [
        "d/s1/q/c01: physfit"
    ]
    assert evaluation.missing_stage_rows(per_chunk, ["kinfit"]) == []


def test_missing_stage_rows_per_rate():
    rows = []
    have = {"c00": {50.0: ["gt", "kinfit"], 25.0: ["gt", "kinfit"]}, "c01": {50.0: ["kinfit"]}}
    for chunk, by_rate in have.items():
        for fps, stages in by_rate.items():
            rows += [
                {
                    "dataset": "d",
                    "subject": "s",
                    "sequence": "q",
                    "chunk": chunk,
                    "fps": fps,
                    "stage": x,
                }
                for x in stages
            ]
    per_chunk = pd.DataFrame(rows)
    # c01 lacks its 25 fps rows: named per rate (the rates the chunks have, or the ones asked)
    assert evaluation.missing_stage_rows(per_chunk, ["kinfit"]) == ["d/s/q/c01 at 25 fps: kinfit"]
    assert evaluation.missing_stage_rows(per_chunk, ["kinfit"], [50.0, 25.0, 10.0]) == [
        "d/s/q/c00 at 10 fps: kinfit",
        "d/s/q/c01 at 25 fps: kinfit",
        "d/s/q/c01 at 10 fps: kinfit",
    ]
    assert evaluation.missing_stage_rows(per_chunk[per_chunk["fps"] == 50], ["kinfit"]) == []


# --- frame rates ------------------------------------------------------------------------------


def _moving(times: np.ndarray) -> dict[str, dict[str, np.ndarray]]:
    """Motions given analytically at ``times`` (s): the ground truth sways, bobs and swings its
    left leg (its foot leaves the ground and comes back); ``kinfit`` adds a fast wobble of the
    root and a right knee bend; ``physfit`` is the ground truth's motion."""
    t = len(times)
    gt = _rest_motion(t)
    w = 2 * np.pi * times
    gt["root_pos"][:, 0] += 0.02 * np.sin(w)
    gt["root_pos"][:, 2] += 0.01 * (1 - np.cos(2 * w))
    hip = skeleton.JOINT_NAMES.index("left_hip") - 1
    pitch = np.stack([0.8 * np.sin(w) ** 2, 0 * w, 0 * w], axis=1)
    gt["local_quat"][:, hip] = quat_exp(torch.as_tensor(pitch)).numpy()
    kin = {k: v.copy() for k, v in gt.items()}
    kin["root_pos"][:, 1] += 0.005 * np.sin(7 * w)
    knee = skeleton.JOINT_NAMES.index("right_knee") - 1
    bend = np.stack([0.2 * (1 + np.sin(3 * w)), 0 * w, 0 * w], axis=1)
    kin["local_quat"][:, knee] = quat_exp(torch.as_tensor(bend)).numpy()
    return {"gt": gt, "kinfit": kin, "physfit": gt}


def _moving_chunk(folder, fps: float, frames: int, stored_residual: bool):
    folder.mkdir()
    times = np.arange(frames) / fps
    m = _moving(times)
    _write_motion(folder / "ingest.h5", "ingest", m["gt"], "standing", fps=fps)
    _write_motion(folder / "kinfit.h5", "kinfit", m["kinfit"], "standing", fps=fps)
    mass = _mass()
    forces = np.zeros((frames, 8, 3))
    forces[..., 2] = mass * G / 8 * (1 + 0.3 * np.sin(2 * np.pi * times))[:, None]
    forces[..., 0] = 0.2 * forces[..., 2] * np.cos(5 * times)[:, None]
    extra = {"contact/forces": (forces, "N")}
    if stored_residual:  # of the full rate; must not be used at 25 fps
        extra["dynamics/root_residual"] = (np.full((frames, 6), 7.0), "N/kg, N m/kg")
    attrs = {"body_mass_kg": mass}
    _write_motion(folder / "physfit.h5", "physfit", m["physfit"], "standing", extra, attrs, fps)
    return folder / "ingest.h5", {s: str(folder / f"{s}.h5") for s in ("kinfit", "physfit")}


def test_25_fps_rows_are_the_evaluation_of_the_motion_sampled_at_25_fps(tmp_path):
    """The 50 fps chunk scored at 25 fps equals a 25 fps chunk built from the same analytic
    motion (times 0, 1/25, 2/25, ...) scored at its own rate: every metric, estimation and
    plausibility, at frames 0, 2, 4, ... of the 50 fps chunk."""
    gt50, st50 = _moving_chunk(tmp_path / "at50", 50.0, 41, stored_residual=True)
    gt25, st25 = _moving_chunk(tmp_path / "at25", 25.0, 21, stored_residual=False)
    full = evaluation.evaluate_chunk(gt50, st50, {"extra_fps": [25]})
    sub = full[full["fps"] == 25].reset_index(drop=True)
    ref = evaluation.evaluate_chunk(gt25, st25, {"extra_fps": []})
    assert list(sub["stage"]) == list(ref["stage"]) == ["gt", "kinfit", "physfit"]
    assert list(sub["frames"]) == list(ref["frames"]) == [21, 21, 21]
    assert list(sub["residual_forces"]) == list(ref["residual_forces"])
    numeric = [c for c in ref.columns if ref[c].dtype.kind == "f"]
    np.testing.assert_allclose(sub[numeric], ref[numeric], rtol=1e-9, atol=1e-12)
    # not vacuous: the chunk has contact and swing, forces, a CoP, and 25 != 50 fps figures
    at50 = full[full["fps"] == 50].set_index("stage")
    ref = ref.set_index("stage")
    assert 0.2 < ref.loc["gt", "gt_contact_frac"] < 0.9
    assert ref.loc["physfit", "cop_frames"] > 0 and ref.loc["physfit", "swing_load_frac_bw"] > 0
    assert ref.loc["kinfit", "e_smooth_mm"] > 1.0
    assert at50.loc["physfit", "root_residual_N_per_kg"] == pytest.approx(7.0 * math.sqrt(3))
    assert ref.loc["physfit", "root_residual_N_per_kg"] != pytest.approx(7.0 * math.sqrt(3))
    for col in ("e_smooth_mm", "foot_vxy_err_mm", "foot_skate_mm"):
        assert ref.loc["kinfit", col] != pytest.approx(at50.loc["kinfit", col], rel=0.05)


def test_per_frame_metrics_at_25_fps_of_known_drift_and_jitter(tmp_path):
    """The ground truth stands still; each stage moves the whole body along x. Per frame at
    50 fps and at 25 fps (frames 0, 2, 4, ...), e_smooth and foot_vxy are known exactly."""
    t, a = 21, 0.004  # 21 frames: 20 steps at 50 fps, 10 at 25 fps; jitter 4 mm
    gt = _rest_motion(t)
    _write_motion(tmp_path / "ingest.h5", "ingest", gt, "walking")
    k = np.arange(t)
    offsets = {
        "ik": a * (k % 2),  # 0 a 0 a ...: every 50 fps step 4 mm, gone at 25 fps
        "smooth": a * (k % 4 >= 2),  # 0 0 a a ...: every 2nd step at 50 fps, all at 25 fps
        "kinfit": 0.05 * k / 50,  # drift at 0.05 m/s: 1 mm per 50 fps frame, 2 per 25 fps
    }
    for stage, dx in offsets.items():
        m = {key: v.copy() for key, v in gt.items()}
        m["root_pos"][:, 0] += dx
        _write_motion(tmp_path / f"{stage}.h5", stage, m, "walking")
    stages = {s: str(tmp_path / f"{s}.h5") for s in offsets}
    table = evaluation.evaluate_chunk(tmp_path / "ingest.h5", stages, {"extra_fps": [25]})
    got = table.set_index(["fps", "stage"])
    expected = {  # stage: (per-frame value at 50 fps, at 25 fps), mm
        "ik": (4.0, 0.0),
        "smooth": (2.0, 4.0),
        "kinfit": (1.0, 2.0),
    }
    for stage, (v50, v25) in expected.items():
        for fps, v in ((50.0, v50), (25.0, v25)):
            row = got.loc[(fps, stage)]
            assert row["e_smooth_mm"] == pytest.approx(v, abs=1e-6), (stage, fps)
            assert row["foot_vxy_err_mm"] == pytest.approx(v, abs=1e-6), (stage, fps)
            assert row["foot_skate_mm"] == pytest.approx(v, abs=1e-6), (stage, fps)
            assert row["mpjpe_mm"] == pytest.approx(0.0, abs=1e-6)
    assert got.loc[(50.0, "ik"), "root_err_mm"] == pytest.approx(4.0 * 10 / 21)
    assert got.loc[(25.0, "ik"), "root_err_mm"] == pytest.approx(0.0, abs=1e-9)
    assert got.loc[(25.0, "gt"), "frames"] == 11


def test_a_chunk_without_ground_truth_gets_the_plausibility_metrics_only(tmp_path):
    """No ground truth: no gt row, NaN estimation metrics, NaN swing load and CoP; each stage
    is judged on its own contact labels. The physfit stage's motion *is* the ground truth of
    the helper chunk, so its own labels equal the ground truth's and every label-based figure
    must equal the with-ground-truth evaluation's; label-free figures agree for every stage."""
    gt_path, stages = _chunk(tmp_path, action="standing")
    opts = {"extra_fps": [25]}
    with_gt = evaluation.evaluate_chunk(gt_path, stages, opts).set_index(["stage", "fps"])
    alone = evaluation.evaluate_chunk(None, stages, opts).set_index(["stage", "fps"])
    assert set(alone.index) == {(s, r) for s in stages for r in (50.0, 25.0)}
    assert alone[list(METRIC_NAMES)].isna().all().all()
    assert alone["swing_load_frac_bw"].isna().all()
    assert alone["cop_inside_support_frac"].isna().all() and (alone["cop_frames"] == 0).all()
    label_free = [
        "root_residual_N_per_kg",
        "penetration_mm",
        "penetration_max_mm",
        "penetration_frac",
        "friction_violation_frac",
    ]
    for key in alone.index:
        for col in label_free:
            a, b = alone.loc[key, col], with_gt.loc[key, col]
            assert (np.isnan(a) and np.isnan(b)) or a == pytest.approx(b, abs=1e-9), (key, col)
    for rate in (50.0, 25.0):
        for col in ("foot_skate_mm", "gt_contact_frac"):
            assert alone.loc[("physfit", rate), col] == pytest.approx(
                with_gt.loc[("physfit", rate), col], abs=1e-12
            )
    # the sinking, sliding kinfit: below ground everywhere, so in contact by its own labels,
    # sliding 1 mm per frame (2 mm per frame at 25 fps)
    assert alone.loc[("kinfit", 50.0), "gt_contact_frac"] == 1.0
    assert alone.loc[("kinfit", 50.0), "foot_skate_mm"] == pytest.approx(1.0, abs=1e-6)
    assert alone.loc[("kinfit", 25.0), "foot_skate_mm"] == pytest.approx(2.0, abs=1e-6)


def test_the_tables_of_a_dataset_without_ground_truth_say_so(tmp_path):
    _, stages = _chunk(tmp_path)
    summary = evaluation.summarize(evaluation.evaluate_chunk(None, stages, {"extra_fps": []}))
    text = evaluation.estimation_markdown(summary, "video", 50.0)
    assert "No ground truth" in text and "| kinfit |" not in text


def test_a_stage_in_another_floor_frame_is_aligned_on_the_floor_before_scoring(tmp_path):
    """Detections whose camera was estimated from the floor: the fits live in a frame turned
    about z and shifted on the floor; `align` undoes that (heights kept) before the metrics."""
    gt_path, _ = _chunk(tmp_path)
    gt = Artifact(gt_path).read("joints").astype(np.float64)
    walk = gt.copy()
    walk[..., 0] += np.linspace(0.0, 1.0, gt.shape[0])[:, None]  # a path, so yaw is defined
    yaw = np.deg2rad(35.0)
    turn = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    moved = walk @ turn.T + [2.0, -1.5, 0.0]
    aligned = evaluation.align_horizontally(moved, walk)
    np.testing.assert_allclose(aligned, walk, atol=1e-9)
    lifted = moved + np.array([0.0, 0.0, 0.05])  # a floor estimated 5 cm off: that stays
    np.testing.assert_allclose(
        evaluation.align_horizontally(lifted, walk)[..., 2] - walk[..., 2], 0.05, atol=1e-9
    )
    # in the chunk's table: flagged, and a stage's horizontal offset is no root error any more
    _, stages = _chunk(tmp_path)
    opts = {"contact_height_m": 0.03, "extra_fps": []}
    plain = evaluation.evaluate_chunk(gt_path, stages, opts).set_index("stage")
    table = evaluation.evaluate_chunk(gt_path, stages, opts, align=True).set_index("stage")
    assert table["aligned"].all() and not plain["aligned"].any()
    assert table.loc["kinfit", "root_err_mm"] < plain.loc["kinfit", "root_err_mm"]

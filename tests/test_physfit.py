"""The physics fit's stage (physmotion/fitting/physfit.py; paper 3.3.1-3.3.3): the force
warm-up, the artifact and what it reads from kinfit.h5, the ``init: smooth`` ablation, the
config, bad detections. The model and loss are tested in test_physics_model.py."""

from __future__ import annotations

import logging
import os
import shutil

import h5py
import numpy as np
import pytest
import torch
import yaml
from conftest import REPO
from test_kinfit import FPS, _base_motion, _detections, _ground_truth, _shape_space, _write_inputs
from test_physics_model import (
    F64,
    _one_thread,  # noqa: F401 (the autouse fixture: imported, it applies here too)
    _prior,
)

from physmotion.body.contacts import contact_points
from physmotion.body.kinematics import forward_kinematics_np
from physmotion.dynamics.rnea import GRAVITY
from physmotion.errors import InputError
from physmotion.fitting import kinematic_settings, physics_model, starting_point
from physmotion.fitting import kinfit as kf
from physmotion.fitting import physfit as pf
from physmotion.fitting import physics_losses as pl
from physmotion.fitting.splines import knot_frames
from physmotion.io.artifacts import Artifact


def test_fit_physics_warms_up_with_the_held_motion_loss(monkeypatch):
    """fit_physics runs its force warm-up on ``PhysfitLoss.held_motion`` (the cached loss)."""
    calls = []
    original = physics_model.PhysfitLoss.held_motion

    def spy(self, model):
        calls.append(model)
        return original(self, model)

    monkeypatch.setattr(physics_model.PhysfitLoss, "held_motion", spy)
    ss = _shape_space()
    base = _base_motion(12, 0)
    gt = _ground_truth(base, ss, np.array([0.02, 0.05]), seed=1)
    det = _detections(gt.joints, confidence=0.9)
    beta0 = torch.tensor([0.01, -0.02], dtype=F64)
    cfg = {"iterations": 2, "force_warmup_iterations": 3, "progress": False}
    kin_cfg = kinematic_settings.resolve_config({"progress": False})
    choices = starting_point.KinfitChoices(beta0, 1.0, beta0.clone(), kin_cfg)
    res = pf.fit_physics(base, det, ss, _prior(), FPS, cfg, kinfit=choices)
    assert len(calls) == 1
    assert res.info["warmup_iterations"] == 3


# --- 5. the stage --------------------------------------------------------------------------

PHYSFIT_FAST = {"iterations": 10, "force_warmup_iterations": 5, "progress": False}
KINFIT_FAST = {"iterations": 10, "progress": False}
N_FRAMES = 40


@pytest.fixture(scope="module")
def stage(tmp_path_factory):
    """A synthetic chunk's inputs, its kinfit.h5 and physfit.h5 (few iterations)."""
    tmp = tmp_path_factory.mktemp("stage")
    paths, _ = _write_inputs(tmp, n=N_FRAMES)
    paths["kinfit"] = tmp / "kinfit.h5"
    kf.make_kinfit_artifact(
        paths["smooth"], paths["keypoints"], paths["ss"], paths["prior"], paths["kinfit"],
        KINFIT_FAST,
    )  # fmt: skip
    paths["physfit"] = tmp / "physfit.h5"
    res = pf.make_physfit_artifact(
        paths["kinfit"], paths["keypoints"], paths["ss"], paths["prior"], paths["physfit"],
        PHYSFIT_FAST, KINFIT_FAST,
    )  # fmt: skip
    return paths, res


def _physfit(paths, start, out, physfit_config=None, keypoints=None):
    return pf.make_physfit_artifact(
        start, keypoints or paths["keypoints"], paths["ss"], paths["prior"], out,
        {**PHYSFIT_FAST, **(physfit_config or {})}, KINFIT_FAST,
    )  # fmt: skip


DOCUMENTED = (
    "joints", "root_pos", "root_quat", "local_quat", "global_quat", "bone_lengths",
    "root/yaw_delta", "root/xy_quat", "shape/beta", "scale", "contact/forces",
    "contact/points", "contact/c", "contact/initial_forces", "dynamics/root_residual",
    "spline/knots", "spline/forces/knot_values", "spline/forces/tangents",
    "camera/K", "camera/R", "camera/t", "camera/image_size",
)  # fmt: skip


def _check_physfit_artifact(path, n: int, init: str):
    art = Artifact(path)
    assert art.attrs["stage"] == "physfit" and art.attrs["init"] == init
    for name in DOCUMENTED:
        assert name in art, name
    assert art.read("joints").shape == (n, 24, 3)
    for name in ("contact/forces", "contact/points", "contact/initial_forces"):
        assert art.read(name).shape == (n, 8, 3), name
    assert art.read("contact/c").shape == (n, 8)
    res = art.read("dynamics/root_residual")
    assert res.shape == (n, 6)
    assert np.isnan(res[[0, -1]]).all() and np.isfinite(res[1:-1]).all()
    forces = art.read("contact/forces")
    assert (forces[..., 2] >= 0).all()
    it = int(art.attrs["iterations"])
    assert 0 < it <= PHYSFIT_FAST["iterations"]
    assert int(art.attrs["evaluations"]) >= it
    assert int(art.attrs["warmup_iterations"]) == PHYSFIT_FAST["force_warmup_iterations"]
    mass = float(art.attrs["body_mass_kg"])
    assert 40 < mass < 150
    for term in (*pf.TERMS, "total"):
        assert art.read(f"loss/{term}").shape == (it + 1,), term
    total = art.read("loss/total")
    assert total[-1] < total[0]
    assert np.isclose(total[int(art.attrs["best_iteration"])], total.min())
    # The dynamics and contact terms were on: their histories are not all zero (friction,
    # penetration and cap may be inside their feasible sets).
    for term in ("dynamics", "e", "edot"):
        assert np.abs(art.read(f"loss/{term}")).max() > 0, term
    # The joints are the forward kinematics of the stored motion; points and c follow.
    joints, glob = forward_kinematics_np(
        art.read("root_pos"), art.read("root_quat"), art.read("local_quat"),
        art.read("bone_lengths"),
    )  # fmt: skip
    assert np.abs(joints - art.read("joints")).max() < 1e-5
    pts = contact_points(
        torch.as_tensor(joints), torch.as_tensor(glob), torch.as_tensor(art.read("bone_lengths"))
    ).numpy()
    assert np.abs(pts - art.read("contact/points")).max() < 1e-5
    scaled = torch.as_tensor(forces / (mass * GRAVITY / 8))
    c = pl.contact_variable(scaled).numpy()
    assert np.abs(c - art.read("contact/c")).max() < 1e-5
    return art


def test_stage_writes_forces_contacts_residual_and_loss_history(stage):
    paths, res = stage
    art = _check_physfit_artifact(paths["physfit"], N_FRAMES, "kinfit")
    assert art.attrs["iterations"] == res.optim.iterations
    assert art.attrs["evaluations"] == res.optim.evaluations
    assert art.attrs["stop_reason"] == res.optim.stop_reason
    assert art.attrs["subject"] == "s1"
    n_knots = len(knot_frames(N_FRAMES, pf.DEFAULT_CONFIG["force_knot_every"]))
    assert art.read("spline/forces/knot_values").shape == (n_knots, 8, 3)
    # It started where kinfit stopped: after the force warm-up (motion held) the kinematic
    # terms whose weights this stage keeps are kinfit's at its kept iterate (the shape
    # prior's centre included).
    kin = Artifact(paths["kinfit"])
    kept = int(kin.attrs["best_iteration"])
    for term in ("2d", "3d", "scale", "beta", "gmm"):
        start, end = art.read(f"loss/{term}")[0], kin.read(f"loss/{term}")[kept]
        assert start == pytest.approx(end, rel=1e-5, abs=1e-9), term
    # The motion itself was fitted (not only the forces: the warm-up released it).
    moved = np.linalg.norm(art.read("joints") - kin.read("joints"), axis=-1)
    assert moved.max() > 1e-4 and moved.mean() < 0.05
    # Initial forces: the body weight on the lowest points where a frame has support.
    init = art.read("contact/initial_forces")
    supported = init[..., 2].sum(-1) > 0
    assert np.isfinite(init).all()
    if supported.any():
        total = init[supported, :, 2].sum(-1) / (float(art.attrs["body_mass_kg"]) * GRAVITY)
        assert np.median(total) == pytest.approx(1.0, abs=0.2)


def _beta_term(kinfit_path, ss_path, center, w_beta):
    """The weighted shape prior at physfit's start, in closed form: kinfit's beta against
    ``center`` in units of the shape space's prior standard deviations."""
    beta = Artifact(kinfit_path).read("shape/beta")
    std = Artifact(ss_path).read("shape/prior_std")
    return w_beta * float((((beta - center) / std) ** 2).sum())


def _kinfit_copy(paths, tmp_path, **datasets):
    """A copy of the stage's kinfit.h5 with ``datasets`` replaced (None: deleted)."""
    copy = tmp_path / "kinfit.h5"
    shutil.copy(paths["kinfit"], copy)
    with h5py.File(copy, "r+") as f:
        for name, value in datasets.items():
            if value is None:
                del f[name]
            else:
                f[name][...] = value
    return copy


def test_physfit_takes_the_shape_prior_centre_from_kinfit_h5(stage, tmp_path):
    """The start's beta term is measured from the stored centre, not recomputed: a planted
    centre moves it exactly as the closed form says."""
    paths, _ = stage
    w_beta = kinematic_settings.DEFAULT_CONFIG["weights"]["w_beta"]
    stored = Artifact(paths["kinfit"]).read("shape/beta_prior_center")
    start = Artifact(paths["physfit"]).read("loss/beta")[0]
    assert start == pytest.approx(_beta_term(paths["kinfit"], paths["ss"], stored, w_beta), 1e-9)
    planted = stored + np.array([0.05, -0.1])
    out = tmp_path / "physfit.h5"
    _physfit(paths, _kinfit_copy(paths, tmp_path, **{"shape/beta_prior_center": planted}), out)
    start = Artifact(out).read("loss/beta")[0]
    assert start == pytest.approx(_beta_term(paths["kinfit"], paths["ss"], planted, w_beta), 1e-9)


def test_physfit_uses_kinfit_h5s_settings_and_warns_about_other_ones(stage, tmp_path, caplog):
    paths, _ = stage
    out = tmp_path / "physfit.h5"
    other = {**KINFIT_FAST, "weights": {"w_beta": 7.0}}
    with caplog.at_level(logging.WARNING):
        pf.make_physfit_artifact(
            paths["kinfit"], paths["keypoints"], paths["ss"], paths["prior"], out, PHYSFIT_FAST,
            other, log=logging.getLogger("test_physfit"),
        )  # fmt: skip
    assert "kinfit.weights differ" in caplog.text
    art = Artifact(out)
    assert art.config["kinfit"] == Artifact(paths["kinfit"]).config  # the settings it used
    w_beta = kinematic_settings.DEFAULT_CONFIG["weights"]["w_beta"]
    stored = Artifact(paths["kinfit"]).read("shape/beta_prior_center")
    assert art.read("loss/beta")[0] == pytest.approx(
        _beta_term(paths["kinfit"], paths["ss"], stored, w_beta), rel=1e-9
    )


def test_a_kinfit_h5_without_the_prior_centre_asks_for_a_kinfit_rerun(stage, tmp_path):
    paths, _ = stage
    old = _kinfit_copy(paths, tmp_path, **{"shape/beta_prior_center": None})
    out = tmp_path / "physfit.h5"
    with pytest.raises(InputError, match=r"shape/beta_prior_center.*re-run the kinfit stage"):
        _physfit(paths, old, out)
    assert not out.exists()


# --- 6. the ablation init: smooth and mismatched inputs -------------------------------------


def _leftovers(folder) -> list[str]:
    return [f for f in os.listdir(folder) if "tmp" in f]


def test_init_smooth_starts_from_the_smoothed_motion(stage, tmp_path):
    paths, _ = stage
    out = tmp_path / "physfit.h5"
    _physfit(paths, paths["smooth"], out, {"init": "smooth"})
    _check_physfit_artifact(out, N_FRAMES, "smooth")


@pytest.mark.parametrize(
    "start, init, needs", [("kinfit", "smooth", "smooth"), ("smooth", "kinfit", "kinfit")]
)
def test_a_start_of_the_wrong_stage_is_an_input_error(stage, tmp_path, start, init, needs):
    paths, _ = stage
    out = tmp_path / "physfit.h5"
    with pytest.raises(InputError) as err:
        _physfit(paths, paths[start], out, {"init": init})
    msg = str(err.value)
    assert str(paths[start]) in msg and "physfit.init" in msg and f"{needs}.h5" in msg, msg
    assert not out.exists() and not _leftovers(tmp_path)


# --- 7. configuration ----------------------------------------------------------------------


def test_config_errors_name_the_key():
    bad = [
        ({"iterationz": 3}, r"physfit: unknown config key\(s\) iterationz"),
        ({"weights": {"w_foo": 1.0}}, r"physfit\.weights: unknown config key\(s\) w_foo"),
        ({"weights": {"w_2d": 1.0}}, r"physfit\.weights: unknown .* w_2d"),
        (
            {"kinematic_weights": {"w_dynamics": 1.0}},
            r"physfit\.kinematic_weights: unknown .* w_dynamics",
        ),
        ({"weights": {"w_e": -1.0}}, r"physfit\.weights\.w_e must be >= 0"),
        ({"weights": {"w_mu": float("nan")}}, r"physfit\.weights\.w_mu must be >= 0"),
        ({"kinematic_weights": {"w_pacc": -0.1}}, r"physfit\.kinematic_weights\.w_pacc"),
        ({"init": "smoothed"}, r"physfit\.init: invalid value 'smoothed'"),
        ({"fd_scheme": "forward"}, r"physfit\.fd_scheme: invalid value"),
        ({"iterations": -1}, r"physfit\.iterations: invalid value"),
        ({"force_param_scale": 0.0}, r"physfit\.force_param_scale: invalid value"),
    ]
    for config, pattern in bad:
        with pytest.raises(InputError, match=pattern):
            pf.resolve_config(config)
    before = {k: dict(v) if isinstance(v, dict) else v for k, v in pf.DEFAULT_CONFIG.items()}
    cfg = pf.resolve_config({"weights": {"w_e": 3.0}, "kinematic_weights": {"w_2d": 0.5}})
    assert cfg["weights"] == {**pf.DEFAULT_PHYSICS_WEIGHTS, "w_e": 3.0}
    assert cfg["kinematic_weights"] == {**pf.DEFAULT_KINEMATIC_WEIGHTS, "w_2d": 0.5}
    assert pf.DEFAULT_CONFIG == before  # merging does not write into the defaults


@pytest.mark.parametrize("config", [{"iterations": "ten"}, {"lr": None}])
def test_a_value_of_the_wrong_type_is_an_input_error_naming_the_key(config):
    (key,) = config
    with pytest.raises(InputError, match=rf"physfit\.{key}"):
        pf.resolve_config(config)


def test_config_yaml_schema_and_defaults_have_the_same_physfit_keys():
    config = yaml.safe_load((REPO / "config.yaml").read_text())["physfit"]
    schema = yaml.safe_load((REPO / "workflow/schemas/config.schema.yaml").read_text())
    props = schema["properties"]["physfit"]["properties"]
    assert set(config) == set(pf.DEFAULT_CONFIG) == set(props)
    assert (
        set(config["weights"])
        == set(pf.DEFAULT_CONFIG["weights"])
        == set(props["weights"]["properties"])
        == set(pf.PHYSFIT_WEIGHT_KEYS)
    )
    assert set(config["kinematic_weights"]) == set(pf.DEFAULT_CONFIG["kinematic_weights"])
    # The schema allows overriding any kinfit weight.
    assert set(props["kinematic_weights"]["properties"]) == set(
        kinematic_settings.KINFIT_WEIGHT_KEYS
    )
    assert set(props["init"]["enum"]) == {"kinfit", "smooth"}
    assert set(props["fd_scheme"]["enum"]) == {"paper", "central"}
    assert pf.resolve_config(config) == pf.resolve_config({})


# --- 8. bad detections ---------------------------------------------------------------------


def test_partly_nan_detections_give_a_finite_physfit(tmp_path):
    def holes(kp2d, kp3d, conf):
        kp2d, kp3d, conf = kp2d.copy(), kp3d.copy(), conf.copy()
        kp2d[::3, :10] = np.nan
        kp3d[5:20, 4:] = np.nan
        conf[30:] = np.nan
        conf[:, 23] = 0.0
        return kp2d, kp3d, conf

    paths, _ = _write_inputs(tmp_path, n=N_FRAMES, kp_mutate=holes)
    kinfit = tmp_path / "kinfit.h5"
    kf.make_kinfit_artifact(
        paths["smooth"], paths["keypoints"], paths["ss"], paths["prior"], kinfit, KINFIT_FAST
    )
    out = tmp_path / "physfit.h5"
    _physfit(paths, kinfit, out)
    with h5py.File(out) as f:
        names = []
        f.visititems(lambda n, o: names.append(n) if isinstance(o, h5py.Dataset) else None)
        for name in names:
            values = f[name][()]
            if values.dtype.kind != "f":
                continue
            if name == "dynamics/root_residual":
                values = values[1:-1]
            assert np.isfinite(values).all(), name
    assert (h5py.File(out)["contact/forces"][..., 2] >= 0).all()


@pytest.mark.parametrize("init", ["kinfit", "smooth"])
def test_all_low_confidence_detections_are_a_clear_error_and_write_nothing(stage, tmp_path, init):
    def low(kp2d, kp3d, conf):
        return kp2d, kp3d, np.full_like(conf, 0.1)

    paths, _ = stage
    low_paths, _ = _write_inputs(tmp_path, n=N_FRAMES, kp_mutate=low)
    out = tmp_path / "physfit.h5"
    start = paths["kinfit"] if init == "kinfit" else low_paths["smooth"]
    with pytest.raises(InputError, match=r"no keypoint has confidence >= 0\.3"):
        _physfit(paths, start, out, {"init": init}, keypoints=low_paths["keypoints"])
    assert not out.exists() and not _leftovers(tmp_path)


def test_too_few_or_mismatched_frames_are_input_errors(stage, tmp_path):
    paths, _ = stage
    short, _ = _write_inputs(tmp_path / "short", n=2)
    other, _ = _write_inputs(tmp_path / "other", n=N_FRAMES - 1)
    out = tmp_path / "physfit.h5"
    with pytest.raises(InputError, match="at least 3 frames, got 2"):
        _physfit(short, short["smooth"], out, {"init": "smooth"})
    with pytest.raises(InputError, match=f"{N_FRAMES - 1} detection frames for a {N_FRAMES}-frame"):
        _physfit(paths, paths["kinfit"], out, keypoints=other["keypoints"])
    assert not out.exists() and not _leftovers(tmp_path)

"""The shape space of bone lengths: span recovery, symmetry, determinism, artifact round trip."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from physmotion.body import skeleton
from physmotion.body.shape import (
    ShapeSpace,
    dedupe_skeletons,
    fit_shape_space,
    read_training_skeletons,
)
from physmotion.datasets.retarget import RetargetOptions, retarget
from physmotion.io.artifacts import Artifact, ArtifactError, write_artifact
from physmotion.io.bvh import read_bvh
from physmotion.io.sheet import read_sheet
from physmotion.workflow.config import (
    ConfigError,
    dataset_skeleton_options,
    load_schema,
    validate_config,
)
from tests.conftest import REPO, default_config

MIRROR_BONES = np.array(skeleton.MIRROR[1:]) - 1


def _symmetric_directions(n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` orthonormal, left/right-symmetric directions orthogonal to the all-ones vector."""
    raw = rng.normal(size=(n, skeleton.NUM_BONES))
    raw = 0.5 * (raw + raw[:, MIRROR_BONES])
    basis = np.concatenate([np.ones((1, skeleton.NUM_BONES)), raw])
    q, _ = np.linalg.qr(basis.T)
    return q[:, 1:].T


def _synthetic(n_skeletons: int = 9, n_dirs: int = 2, seed: int = 0):
    """Skeletons exp(log mean + size + coef @ dirs) with zero-mean size and coefficients."""
    rng = np.random.default_rng(seed)
    mean = skeleton.TEMPLATE_BONE_LENGTHS.copy()
    dirs = _symmetric_directions(n_dirs, rng)
    coef = rng.normal(size=(n_skeletons, n_dirs)) * np.array([0.15, 0.05, 0.02][:n_dirs])
    coef -= coef.mean(axis=0)
    size = rng.normal(size=n_skeletons) * 0.03
    size -= size.mean()
    logs = np.log(mean) + size[:, None] + coef @ dirs
    return np.exp(logs), mean, dirs, size, coef


def bundled_train_skeletons() -> tuple[np.ndarray, list[str]]:
    """Bone lengths of every bundled train sequence (retargeted as ingest does) and subjects."""
    cfg = default_config()
    ds = cfg["datasets"]["cmu"]
    sheet = read_sheet(REPO / ds["sheet"], REPO / ds["root"])
    vectors, names = [], []
    for _, row in sheet[sheet["split"] == "train"].iterrows():
        options = dataset_skeleton_options(ds, row["skeleton"])
        ret = retarget(read_bvh(row["path"]), RetargetOptions.from_config(options, cfg["ingest"]))
        vectors.append(ret.bone_lengths)
        names.append(f"cmu/{row['subject']}")
    return np.array(vectors), names


@pytest.fixture(scope="module")
def bundled_train():
    return bundled_train_skeletons()


def test_fit_recovers_the_span_of_known_directions():
    lengths, mean, dirs, size, coef = _synthetic()
    space = fit_shape_space(lengths, n_components=4)
    # 9 skeletons from 2 directions: size + 2 principal directions (the 4th is unsupported).
    assert space.n_components == 3
    np.testing.assert_allclose(space.mean, mean, rtol=1e-12)
    np.testing.assert_array_equal(space.basis[0], np.ones(skeleton.NUM_BONES))
    pcs = space.basis[1:]
    np.testing.assert_allclose(pcs @ pcs.T, np.eye(2), atol=1e-12)
    np.testing.assert_allclose(pcs @ np.ones(skeleton.NUM_BONES), 0.0, atol=1e-12)
    # Every known direction lies in the fitted span and vice versa.
    np.testing.assert_allclose(dirs @ pcs.T @ pcs, dirs, atol=1e-10)
    np.testing.assert_allclose(pcs @ dirs.T @ dirs, pcs, atol=1e-10)
    # Total variance is preserved (the principal axes rotate the known ones).
    np.testing.assert_allclose(
        (space.prior_std[1:] ** 2).sum(), coef.var(axis=0, ddof=1).sum(), rtol=1e-10
    )
    # Every training skeleton is reproduced exactly by its coefficients.
    beta = space.beta_from_bone_lengths(torch.as_tensor(lengths))
    np.testing.assert_allclose(space.bone_lengths(beta).numpy(), lengths, rtol=1e-10)
    np.testing.assert_allclose(beta[:, 0].numpy(), size, atol=1e-12)
    np.testing.assert_allclose(space.coefficients, beta.numpy(), atol=1e-12)


def test_size_prior_is_anthropometric_or_from_the_data():
    lengths, *_, size, _ = _synthetic()
    assert fit_shape_space(lengths, 3).prior_std[0] == pytest.approx(0.06)
    small = fit_shape_space(lengths, 3, size_prior_std=0.001)
    assert small.prior_std[0] == pytest.approx(np.std(size, ddof=1), rel=1e-10)


def test_beta_zero_is_the_mean_and_size_is_a_uniform_scale():
    lengths, *_ = _synthetic()
    space = fit_shape_space(lengths, 3)
    for dtype in (torch.float32, torch.float64):
        out = space.bone_lengths(torch.zeros(3, dtype=dtype))
        assert out.dtype == dtype
        np.testing.assert_allclose(out.numpy(), space.mean, rtol=1e-6)
    scaled = space.bone_lengths(torch.tensor([np.log(1.1), 0.0, 0.0], dtype=torch.float64))
    np.testing.assert_allclose(scaled.numpy(), 1.1 * space.mean, rtol=1e-12)
    # Batched, and positive however large beta is.
    beta = torch.tensor([[5.0, -30.0, 30.0], [-5.0, 30.0, -30.0]], dtype=torch.float64)
    assert space.bone_lengths(beta).shape == (2, skeleton.NUM_BONES)
    assert bool((space.bone_lengths(beta) > 0).all())


def test_the_space_is_left_right_symmetric_for_asymmetric_input():
    lengths, *_ = _synthetic()
    rng = np.random.default_rng(3)
    lopsided = lengths * np.exp(rng.normal(scale=0.05, size=lengths.shape))
    space = fit_shape_space(lopsided, 4)
    assert space.n_components == 4
    np.testing.assert_allclose(space.mean, space.mean[MIRROR_BONES], rtol=1e-12)
    np.testing.assert_allclose(space.basis, space.basis[:, MIRROR_BONES], atol=1e-12)
    beta = torch.as_tensor(rng.normal(size=(5, 4)) * space.prior_std)
    out = space.bone_lengths(beta).numpy()
    np.testing.assert_allclose(out, out[:, MIRROR_BONES], rtol=1e-12)


def test_fit_is_deterministic_and_order_independent():
    lengths, *_ = _synthetic(seed=5)
    a, b = fit_shape_space(lengths, 3), fit_shape_space(lengths.copy(), 3)
    np.testing.assert_array_equal(a.basis, b.basis)
    np.testing.assert_array_equal(a.prior_std, b.prior_std)
    shuffled = fit_shape_space(lengths[::-1], 3)
    np.testing.assert_allclose(shuffled.mean, a.mean, rtol=1e-12)
    np.testing.assert_allclose(shuffled.basis, a.basis, atol=1e-10)
    np.testing.assert_allclose(shuffled.prior_std, a.prior_std, rtol=1e-10)


def test_save_load_round_trip(tmp_path):
    lengths, *_ = _synthetic()
    space = fit_shape_space(lengths, 3, names=[f"d/s{i}" for i in range(len(lengths))])
    path = tmp_path / "shape_space.h5"
    space.save(path, config={"components": 3}, inputs=["a.h5"], fps=50.0)
    back = ShapeSpace.load(path)
    for field in ("mean", "basis", "prior_std", "coefficients"):
        np.testing.assert_array_equal(getattr(back, field), getattr(space, field))
    assert back.names == space.names
    art = Artifact(path)
    assert art.attrs["stage"] == "shape_space"
    assert art.units("shape/mean") == "m"
    for name in ("shape/basis", "shape/prior_std", "shape/coefficients", "shape/skeletons"):
        assert art.units(name)
    np.testing.assert_allclose(art.read("shape/skeletons"), lengths, rtol=1e-10)
    beta = torch.tensor([0.02, -0.1, 0.05], dtype=torch.float64)
    torch.testing.assert_close(back.bone_lengths(beta), space.bone_lengths(beta))


def test_load_rejects_another_stage(tmp_path):
    path = tmp_path / "other.h5"
    write_artifact(path, "ingest", 50.0, {"bone_lengths": (np.ones(23), "m")})
    with pytest.raises(ArtifactError, match="not 'shape_space'"):
        ShapeSpace.load(path)


def test_dedupe_counts_the_avatar_once(bundled_train):
    vectors, names = bundled_train
    assert len(vectors) == 8  # s16 x4, s113 x2 (the Daz avatar), s07, s131
    distinct, merged = dedupe_skeletons(vectors, names)
    assert len(distinct) == 3
    assert "cmu/s113+cmu/s16" in merged and "cmu/s07" in merged and "cmu/s131" in merged
    # A CMU skeleton perturbed by more than the tolerance is a different skeleton.
    assert len(dedupe_skeletons(np.stack([vectors[4], vectors[4] + 2e-4]))[0]) == 2
    assert len(dedupe_skeletons(np.stack([vectors[4], vectors[4] + 5e-5]))[0]) == 1
    space = fit_shape_space(vectors, 4, names)
    weighted = fit_shape_space(distinct, 4)
    np.testing.assert_allclose(space.mean, weighted.mean, rtol=1e-12)
    assert space.n_components == 3  # three distinct skeletons: size + 2 directions
    assert space.prior_std[0] >= 0.06
    assert space.names == tuple(merged)
    # The mean body is a plausible adult: legs 0.75-0.9 m, positive bones within +-3 std.
    leg = space.mean[3] + space.mean[6]
    assert 0.75 < leg < 0.9
    extreme = torch.as_tensor(3 * space.prior_std)
    assert bool((space.bone_lengths(extreme) > 0).all())


def test_read_training_skeletons_names_and_split(tmp_path):
    paths = []
    for i, (subject, split) in enumerate([("s1", "train"), ("s2", "train"), ("s3", "val")]):
        path = tmp_path / f"{i}.h5"
        attrs = {"dataset": "d", "subject": subject, "split": split}
        write_artifact(
            path, "ingest", 50.0, {"bone_lengths": (np.full(23, 0.1 + i), "m")}, attrs=attrs
        )
        paths.append(path)
    vectors, names = read_training_skeletons(paths[:2])
    assert names == ["d/s1", "d/s2"]
    np.testing.assert_allclose(vectors[:, 0], [0.1, 1.1], rtol=1e-6)
    with pytest.raises(ArtifactError, match="split 'val'"):
        read_training_skeletons(paths)


def test_bad_inputs_raise():
    lengths, *_ = _synthetic()
    with pytest.raises(ValueError, match="n_components"):
        fit_shape_space(lengths, 0)
    bad = lengths.copy()
    bad[0, 3] = -0.1
    with pytest.raises(ValueError, match="positive"):
        fit_shape_space(bad, 2)
    one = fit_shape_space(lengths[:1], 4)  # a single skeleton: the size direction only
    assert one.n_components == 1 and one.prior_std[0] == pytest.approx(0.06)


def test_gradcheck_bone_lengths_wrt_beta():
    lengths, *_ = _synthetic()
    space = fit_shape_space(lengths, 3)
    beta = torch.tensor([0.03, -0.2, 0.1], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(space.bone_lengths, (beta,))


def test_config_section_is_schema_checked():
    schema = load_schema(REPO / "workflow/schemas/config.schema.yaml")
    cfg = default_config()
    validate_config(cfg, schema)
    bad = copy.deepcopy(cfg)
    bad["shape_space"]["componentz"] = 3
    with pytest.raises(ConfigError, match=r"shape_space\.componentz"):
        validate_config(bad, schema)
    bad = copy.deepcopy(cfg)
    bad["shape_space"]["components"] = 0
    with pytest.raises(ConfigError, match=r"shape_space\.components"):
        validate_config(bad, schema)


def test_personal_shape_space_is_the_given_body_with_a_free_size():
    from physmotion.body.shape import ShapeSpace, personal_shape_space

    rng = np.random.default_rng(3)
    shared = ShapeSpace(
        mean=skeleton.TEMPLATE_BONE_LENGTHS.copy(),
        basis=np.vstack([np.ones(23), rng.normal(size=(2, 23))]),
        prior_std=np.array([0.06, 0.1, 0.1]),
    )
    body = skeleton.TEMPLATE_BONE_LENGTHS * rng.uniform(0.8, 1.2, 23)
    own = personal_shape_space(shared, body)
    beta = torch.tensor([[0.0], [np.log(1.1)]], dtype=torch.float64)
    lengths = own.bone_lengths(beta).numpy()
    np.testing.assert_allclose(lengths[0], body)  # beta = 0: the measured body
    np.testing.assert_allclose(lengths[1], 1.1 * body)  # the one direction: uniform size
    np.testing.assert_allclose(own.prior_std, [0.06])
    np.testing.assert_allclose(
        own.beta_from_bone_lengths(torch.as_tensor(1.1 * body)), [np.log(1.1)]
    )

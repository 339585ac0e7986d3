"""The GMM pose prior (physmotion/fitting/pose_prior.py; paper supplementary A, ``L_prior``): EM,
likelihood against scipy, gradients, mirroring, the artifact, and held-out real poses."""

import json
import math
import runpy
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
import torch
from conftest import REPO, RESOURCES, bundled_skeleton_options, default_config
from scipy import stats
from scipy.special import logsumexp

from physmotion.body import skeleton
from physmotion.body.kinematics import forward_kinematics, rest_offsets
from physmotion.body.rotations import quat_exp, quat_log, quat_mul, quat_normalize
from physmotion.datasets.ingest import ingest_sequence, write_ingest_chunk
from physmotion.errors import InputError
from physmotion.fitting.pose_prior import (
    LEAF_JOINTS,
    PRIOR_JOINTS,
    REG_COVAR,
    PosePrior,
    fit_pose_prior,
    kmeans,
    mirror_features,
)
from physmotion.io.artifacts import Artifact, ArtifactError, write_artifact

F64 = torch.float64
TWO_JOINTS = (1, 2)  # a 6-D feature space for the synthetic mixtures


def _known_mixture(n=3000, seed=0):
    rng = np.random.default_rng(seed)
    means = np.array([[0.0] * 6, [3.0, 0, 0, 1, 0, 0], [0, -3.0, 2, 0, 0, 1]])
    weights = np.array([0.5, 0.3, 0.2])
    covs = []
    for k in range(3):
        a = rng.normal(size=(6, 6)) * 0.25
        covs.append(a @ a.T + 0.05 * (k + 1) * np.eye(6))
    labels = rng.choice(3, size=n, p=weights)
    x = np.stack([rng.multivariate_normal(means[c], covs[c]) for c in labels])
    return x, means, np.stack(covs), weights, labels


def _random_prior(k=3, d=6, seed=1):
    rng = np.random.default_rng(seed)
    means = rng.normal(size=(k, d))
    a = rng.normal(size=(k, d, d)) * 0.4
    cov = a @ a.transpose(0, 2, 1) + 0.1 * np.eye(d)
    w = rng.dirichlet(np.ones(k))
    return PosePrior(means, cov, w, joints=TWO_JOINTS[: d // 3] if d == 6 else PRIOR_JOINTS)


def _scipy_nll(prior, x):
    comp = np.stack(
        [
            np.log(prior.weights[k])
            + stats.multivariate_normal(prior.means[k], prior.covariances[k]).logpdf(x)
            for k in range(prior.n_components)
        ],
        axis=-1,
    )
    return -logsumexp(comp, axis=-1), -comp.max(-1)


def _match(est, ref):
    """Index of the nearest estimated mean for every reference mean (must be a permutation)."""
    order = [int(np.argmin(np.linalg.norm(est - m, axis=1))) for m in ref]
    assert sorted(order) == list(range(len(ref)))
    return order


# --- EM on known mixtures ----------------------------------------------------------------------


def test_em_recovers_a_known_mixture():
    x, means, covs, weights, labels = _known_mixture()
    prior = fit_pose_prior(x, 3, reg_covar=1e-6, mirror=False, joints=TWO_JOINTS)
    order = _match(prior.means, means)
    # The generating parameters, within sampling error (3000 samples).
    assert np.abs(prior.means[order] - means).max() < 0.08
    assert np.abs(prior.weights[order] - weights).max() < 0.02
    assert np.abs(prior.covariances[order] - covs).max() < 0.12
    # The statistics of each component's own samples, closely (they overlap little).
    for k in range(3):
        own = x[labels == k]
        assert np.abs(prior.means[order[k]] - own.mean(0)).max() < 0.02
        assert np.abs(prior.covariances[order[k]] - np.cov(own.T, bias=True)).max() < 0.03
    assert prior.fit is not None and prior.fit.converged


@pytest.mark.parametrize("reg", [0.0, 1e-6, 1e-2])
def test_em_log_likelihood_increases_monotonically(reg):
    x, *_ = _known_mixture(n=1500, seed=3)
    # Four components for a three-component mixture: a slow, many-iteration EM.
    prior = fit_pose_prior(
        x, 4, reg_covar=reg, mirror=False, joints=TWO_JOINTS, tol=1e-9, max_iter=150
    )
    hist = np.array(prior.fit.log_likelihood)
    assert len(hist) > 20
    assert np.diff(hist).min() >= -1e-12
    # The returned parameters are the last (best) iterate: their likelihood is the history's max.
    assert abs(prior.log_likelihood_np(x).mean() - hist.max()) < 1e-9


def test_fit_is_deterministic_for_a_seed():
    x, *_ = _known_mixture(n=800, seed=4)
    a = fit_pose_prior(x, 3, mirror=False, joints=TWO_JOINTS, seed=7)
    b = fit_pose_prior(x, 3, mirror=False, joints=TWO_JOINTS, seed=7)
    np.testing.assert_array_equal(a.means, b.means)
    np.testing.assert_array_equal(a.covariances, b.covariances)
    rng1, rng2 = np.random.default_rng(5), np.random.default_rng(5)
    np.testing.assert_array_equal(kmeans(x, 3, rng1)[1], kmeans(x, 3, rng2)[1])


# --- evaluation --------------------------------------------------------------------------------


def test_nll_matches_scipy_mixture_logpdf():
    prior = _random_prior()
    x = np.random.default_rng(2).normal(size=(50, 6)) * 1.5
    exact_ref, max_ref = _scipy_nll(prior, x)
    xt = torch.as_tensor(x)
    exact = prior.negative_log_likelihood(xt).numpy()
    np.testing.assert_allclose(exact, exact_ref, rtol=0, atol=1e-9)
    approx = prior.negative_log_likelihood(xt, approximation="max").numpy()
    np.testing.assert_allclose(approx, max_ref, rtol=0, atol=1e-9)
    # SMPLify's best-component approximation bounds the exact value from above, within log K.
    assert (approx >= exact - 1e-12).all()
    assert (approx <= exact + math.log(prior.n_components) + 1e-12).all()
    # float32 in, float32 out, close to the float64 value; any leading shape.
    e32 = prior.negative_log_likelihood(xt.float().reshape(5, 10, 6))
    assert e32.dtype == torch.float32
    assert e32.shape == (5, 10)
    np.testing.assert_allclose(e32.reshape(-1).numpy(), exact_ref, rtol=1e-5, atol=1e-4)
    # precision Cholesky factors: P P^T = Sigma^-1
    p = prior.precision_cholesky
    np.testing.assert_allclose(
        p @ p.transpose(0, 2, 1), np.linalg.inv(prior.covariances), rtol=1e-9, atol=1e-9
    )
    np.testing.assert_allclose(np.exp(prior.log_weights), prior.weights)


def test_nll_gradcheck():
    prior = _random_prior()
    x = torch.as_tensor(np.random.default_rng(3).normal(size=(7, 6)), dtype=F64)
    x.requires_grad_(True)
    assert torch.autograd.gradcheck(prior.negative_log_likelihood, (x,))
    assert torch.autograd.gradcheck(lambda v: prior.negative_log_likelihood(v, "max"), (x,))


def test_features_select_the_prior_joints():
    prior = _random_prior(k=2, d=3 * len(PRIOR_JOINTS))
    aa = 0.5 * torch.randn(4, 23, 3, dtype=F64)  # angles below pi: quat_log inverts quat_exp
    f = prior.features(aa)
    assert f.shape == (4, 3 * len(PRIOR_JOINTS))
    for i, j in enumerate(PRIOR_JOINTS):
        torch.testing.assert_close(f[:, 3 * i : 3 * i + 3], aa[:, j - 1])
    q = quat_exp(aa)
    torch.testing.assert_close(prior.features_from_quat(q), f)
    assert set(LEAF_JOINTS) == {10, 11, 15, 22, 23}
    assert len(PRIOR_JOINTS) == 18


def test_mirroring_reflects_the_posed_skeleton():
    """Mirrored local rotations + a mirrored root pose the mirror image of the joints."""
    joints = tuple(range(1, 24))
    gen = torch.Generator().manual_seed(6)
    aa = 0.6 * torch.randn(5, 23, 3, generator=gen, dtype=F64)
    root_aa = 0.4 * torch.randn(5, 3, generator=gen, dtype=F64)
    root_pos = torch.randn(5, 3, generator=gen, dtype=F64)
    flip = torch.tensor([-1.0, 1.0, 1.0], dtype=F64)
    axial = torch.tensor([1.0, -1.0, -1.0], dtype=F64)
    bl = torch.as_tensor(skeleton.symmetric_bone_lengths(skeleton.TEMPLATE_BONE_LENGTHS))
    off = rest_offsets(bl)
    pos, _ = forward_kinematics(root_pos, quat_exp(root_aa), quat_exp(aa), off)
    maa = torch.as_tensor(mirror_features(aa.reshape(5, -1).numpy(), joints)).reshape(5, 23, 3)
    mpos, _ = forward_kinematics(root_pos * flip, quat_exp(root_aa * axial), quat_exp(maa), off)
    torch.testing.assert_close(mpos, pos[:, list(skeleton.MIRROR)] * flip)
    # An involution; the default joint set is closed under mirroring, a one-sided one is not.
    x = np.random.default_rng(0).normal(size=(3, 54))
    np.testing.assert_array_equal(mirror_features(mirror_features(x)), x)
    with pytest.raises(InputError, match="closed under mirroring"):
        mirror_features(np.zeros((1, 3)), (1,))


def test_save_and_load_round_trip(tmp_path):
    x, *_ = _known_mixture(n=600, seed=8)
    prior = fit_pose_prior(x, 3, mirror=False, joints=TWO_JOINTS)
    path = tmp_path / "pose_prior.h5"
    prior.save(path, config={"components": 3}, inputs=["a.h5"], fps=50.0)
    art = Artifact(path)
    assert art.attrs["stage"] == "pose_prior"
    assert art.attrs["n_components"] == 3
    assert art.attrs["reg_covar"] == REG_COVAR
    assert json.loads(art.attrs["prior_joints"]) == list(TWO_JOINTS)
    assert json.loads(art.attrs["prior_joint_names"]) == ["left_hip", "right_hip"]
    for name, units in (
        ("prior/means", "rad: axis-angle, joint-major"),
        ("prior/covariances", "rad^2"),
        ("prior/weights", "1"),
    ):
        assert art.units(name) == units
    loaded = PosePrior.load(path)
    np.testing.assert_array_equal(loaded.means, prior.means)  # float64 kept
    np.testing.assert_array_equal(loaded.covariances, prior.covariances)
    xt = torch.as_tensor(x[:20])
    torch.testing.assert_close(
        loaded.negative_log_likelihood(xt), prior.negative_log_likelihood(xt)
    )
    other = tmp_path / "other.h5"
    write_artifact(other, "smooth", 50.0, {"x": (np.zeros(2), "1")})
    with pytest.raises(ArtifactError, match="not 'pose_prior'"):
        PosePrior.load(other)


def test_input_errors():
    with pytest.raises(InputError, match=r"\(N, 6\)"):
        fit_pose_prior(np.zeros((20, 5)), 2, joints=TWO_JOINTS)
    with pytest.raises(InputError, match="at least 8"):
        fit_pose_prior(np.zeros((5, 54)))


# --- real poses: the bundled ground truth -------------------------------------------------------


@pytest.fixture(scope="module")
def bundled_gt():
    """Prior features of the bundled GT local rotations, by split (ingested here, < 1 s)."""
    sheet = pd.read_csv(RESOURCES / "samples.tsv", sep="\t")
    skeletons = bundled_skeleton_options()
    cfg = default_config()
    out = {"train": [], "val": []}
    for row in sheet.itertuples():
        seq = ingest_sequence(
            RESOURCES / row.file,
            dict(skeletons[row.skeleton], name=row.skeleton),
            cfg["ingest"],
            float(cfg["fps"]),
        )
        q = torch.as_tensor(seq["local_quat"][:, [j - 1 for j in PRIOR_JOINTS]])
        out[row.split].append(quat_log(q).reshape(q.shape[0], -1).numpy())
    return {k: np.concatenate(v) for k, v in out.items()}


def _perturb(x, lo_deg, hi_deg, seed):
    """Each joint rotated by a random axis and a uniform angle in [lo, hi] degrees."""
    rng = np.random.default_rng(seed)
    aa = torch.as_tensor(x.reshape(x.shape[0], -1, 3))
    axis = rng.normal(size=aa.shape)
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = np.radians(rng.uniform(lo_deg, hi_deg, size=aa.shape[:-1]))[..., None]
    q = quat_normalize(quat_mul(quat_exp(aa), quat_exp(torch.as_tensor(axis * angle))))
    return quat_log(q).reshape(x.shape).numpy()


def test_prior_prefers_held_out_real_poses(bundled_gt):
    """Fitted on train GT: val GT beats perturbed val poses and a single Gaussian."""
    train, val = bundled_gt["train"][::2], bundled_gt["val"]
    assert train.shape[1] == val.shape[1] == 54
    prior = fit_pose_prior(train)
    gauss = fit_pose_prior(train, n_components=1)
    ll_val = prior.log_likelihood_np(val)
    ll_noisy = prior.log_likelihood_np(_perturb(val, 15.0, 20.0, seed=0))
    assert ll_val.mean() > ll_noisy.mean() + 10.0
    assert (ll_val > ll_noisy).mean() > 0.99  # frame by frame
    assert ll_val.mean() > gauss.log_likelihood_np(val).mean()
    # EM on real data: at most tiny decreases with the floor, and the best iterate is kept.
    hist = np.array(prior.fit.log_likelihood)
    assert np.diff(hist).min() > -1e-4
    assert prior.fit.converged
    # Float32 evaluation agrees; SMPLify's approximation stays within log K.
    v = torch.as_tensor(val[:200])
    e64 = prior.negative_log_likelihood(v)
    e32 = prior.negative_log_likelihood(v.float())
    torch.testing.assert_close(e32.double(), e64, rtol=1e-4, atol=1e-3)
    gap = prior.negative_log_likelihood(v, "max") - e64
    assert float(gap.min()) >= 0.0
    assert float(gap.max()) <= math.log(8) + 1e-9


# --- the stage script ---------------------------------------------------------------------------


def _ingest(tmp_path, seq, file, kind, split):
    meta = {"dataset": "cmu", "subject": "s" + seq, "sequence": seq, "action": "x"}
    meta.update(split=split, chunk="c00")
    opts = dict(bundled_skeleton_options()[kind], name=kind)
    path = tmp_path / f"{seq}.h5"
    n = len(ingest_sequence(RESOURCES / file, opts, default_config()["ingest"], 50.0)["joints"])
    write_ingest_chunk(
        path, RESOURCES / file, opts, default_config()["ingest"], 50.0, 0.0, 0, n, 50, meta
    )
    return str(path)


def test_snakemake_script(tmp_path):
    inputs = [
        _ingest(tmp_path, "16_15", "daz_retarget_24fps/16_15.bvh.gz", "daz", "train"),
        _ingest(tmp_path, "07_01", "mb_120fps/07_01.bvh.gz", "cmu_mb", "train"),
    ]
    out = tmp_path / "priors" / "pose_prior.h5"
    smk = SimpleNamespace(
        rule="pose_prior",
        threads=1,
        input=inputs,
        output=[str(out)],
        log=[str(tmp_path / "pose_prior.log")],
        params=SimpleNamespace(options={"pose_prior": {"reg_covar": 0.05}, "datasets": ["cmu"]}),
    )
    runpy.run_path(str(REPO / "scripts" / "pose_prior.py"), init_globals={"snakemake": smk})
    prior = PosePrior.load(out)
    assert prior.n_components == 8
    assert prior.joints == PRIOR_JOINTS
    art = Artifact(out)
    assert json.loads(art.attrs["inputs"]) == inputs
    assert art.config["fitted_on"] == ["cmu"]
    assert art.attrs["train_frames"] == 194 + 132
    assert art.attrs["mirrored"]
    assert "EM" in (tmp_path / "pose_prior.log").read_text()
    # A val chunk is refused (the prior is fitted on train subjects only), nothing is written.
    bad = _ingest(tmp_path, "02_01", "daz_retarget_24fps/02_01.bvh.gz", "daz", "val")
    smk.input = [*inputs, bad]
    smk.output = [str(tmp_path / "bad.h5")]
    with pytest.raises(ArtifactError, match="split 'val'"):
        runpy.run_path(str(REPO / "scripts" / "pose_prior.py"), init_globals={"snakemake": smk})
    assert not (tmp_path / "bad.h5").exists()
    smk.input = inputs
    smk.params.options = {"pose_prior": {"n_components": 8}}
    with pytest.raises(InputError, match="unknown config key"):
        runpy.run_path(str(REPO / "scripts" / "pose_prior.py"), init_globals={"snakemake": smk})


def test_component_density_by_one_matrix_product_equals_the_centred_formula():
    """``x P - mu P`` (one GEMM, ``mu_k P_k`` precomputed) against the centred
    ``(x - mu_k) P_k`` of the definition, float64, random priors and inputs (features up to
    and beyond the axis-angle range, D = 54 and 6): 1e-10."""
    for k, d, seed in ((8, 3 * len(PRIOR_JOINTS), 0), (3, 6, 1)):
        prior = _random_prior(k=k, d=d, seed=seed)
        rng = np.random.default_rng(seed + 20)
        x = torch.as_tensor(rng.uniform(-4.0, 4.0, size=(200, d)), dtype=F64)
        prec = torch.as_tensor(prior.precision_cholesky)
        means = torch.as_tensor(prior.means)
        log_det = torch.log(torch.diagonal(prec, dim1=-2, dim2=-1)).sum(-1)
        const = torch.as_tensor(prior.log_weights) + log_det - 0.5 * d * math.log(2 * math.pi)
        y = torch.einsum("nkd,kde->nke", x[:, None, :] - means, prec)
        ref = const - 0.5 * (y * y).sum(-1)
        comp = prior.component_log_density(x)
        assert comp.shape == (200, k)
        torch.testing.assert_close(comp, ref, rtol=0, atol=1e-10)
        # the gradient too, and any leading shape
        xg = x.clone().requires_grad_(True)
        (g,) = torch.autograd.grad(prior.negative_log_likelihood(xg).sum(), xg)
        xr = x.clone().requires_grad_(True)
        yr = torch.einsum("nkd,kde->nke", xr[:, None, :] - means, prec)
        nll = -torch.logsumexp(const - 0.5 * (yr * yr).sum(-1), -1)
        (g_ref,) = torch.autograd.grad(nll.sum(), xr)
        torch.testing.assert_close(g, g_ref, rtol=0, atol=1e-10)
        batched = prior.component_log_density(x.reshape(4, 50, d))
        torch.testing.assert_close(batched.reshape(200, k), comp, rtol=0, atol=1e-12)

"""Gaussian mixture pose prior over joint rotations (paper supplementary A, ``L_prior``).

"``L_prior`` is the per-frame SMPL prior and is the log prob. of a Gaussian Mixture Model over
pose" (supplementary A, weight ``w_GMM`` = 2.5e-3 in Table 6), as in SMPLify (Bogo et al.
2016), whose prior is an 8-component full-covariance mixture over SMPL's 23 x 3 axis-angle
joint rotations fitted to CMU motion capture. Here (SPEC "Method constants": 8 components,
full covariance with a covariance floor ``reg_covar``, axis-angle):

* **Features.** ``x = concat_j log(q_j)`` over :data:`PRIOR_JOINTS`, the local rotations
  (relative to the parent, ``local_quat[:, j - 1]``) as axis-angle vectors
  (``rotations.quat_log``: angle in [0, pi], the hemisphere ``w >= 0``). The default drops
  the five leaf joints (head, balls of the feet, hands): no joint position depends on their
  rotation, so no data term sees it; the IK gives them their parent's rotation (identity
  local) while the ground truth holds whatever the source skeleton had -- constant per source
  skeleton for the hands (4, 24 or 86 degrees) and the Daz feet. A prior over them would learn
  which source skeleton a clip came from. 18 joints, ``D = 54``.
* **Fitting.** :func:`fit_pose_prior`: EM (torch, float64) from a seeded k-means++ + Lloyd
  initialisation, deterministic for a seed, on the ground truth of the ``train`` subjects and
  its left/right mirror image (:func:`mirror_features`). The M-step adds ``reg_covar``
  (rad^2) to every covariance's diagonal (scikit-learn's ``reg_covar``).
* **Evaluation.** :meth:`PosePrior.negative_log_likelihood`: ``-log sum_k w_k N(x; mu_k,
  Sigma_k)`` per frame (torch, differentiable, float32 or float64, a logsumexp over
  components), or SMPLify's approximation ``min_k -log(w_k N(x; mu_k, Sigma_k))`` (the best
  single component; an upper bound within ``log K`` of the exact value).

See docs/splines-and-prior.md for the measured held-out likelihoods.
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import torch

from physmotion.body import skeleton
from physmotion.body.rotations import Tensor, quat_log
from physmotion.errors import InputError, reject_unknown_keys
from physmotion.io.artifacts import Artifact, ArtifactError, check_split, write_artifact

_LOG = logging.getLogger(__name__)

STAGE = "pose_prior"
N_COMPONENTS = 8
"""SPEC / SMPLify: 8 mixture components."""
REG_COVAR = 0.05
"""Covariance floor (rad^2; a 12.8 degree standard deviation) added to each component's diagonal;
chosen by leave-one-subject-out cross-validation on the bundled train subjects
(docs/splines-and-prior.md)."""
LEAF_JOINTS: tuple[int, ...] = tuple(
    j for j in range(1, skeleton.NUM_JOINTS) if not skeleton.children(j)
)
"""Joints without children (head, balls of the feet, hands): 10, 11, 15, 22, 23."""
PRIOR_JOINTS: tuple[int, ...] = tuple(
    j for j in range(1, skeleton.NUM_JOINTS) if j not in LEAF_JOINTS
)
"""Joints (canonical indices 1..23) whose local rotation the prior covers by default."""

Approximation = Literal["exact", "max"]


@dataclass(frozen=True)
class EMResult:
    """Diagnostics of one EM fit.

    Attributes:
        log_likelihood: mean log-likelihood per row (nats) of the parameters at each E-step;
            entry 0 is the k-means initialisation.
        n_iter: E-steps run (``len(log_likelihood)``).
        converged: whether the change fell below ``tol`` before ``max_iter``.
        kmeans_iter: Lloyd iterations of the initialisation.
        n_rows: rows fitted (mirrored rows included).
        mirrored: whether the mirrored rows were added.
    """

    log_likelihood: tuple[float, ...]
    n_iter: int
    converged: bool
    kmeans_iter: int
    n_rows: int = 0
    mirrored: bool = False


@dataclass(eq=False)
class PosePrior:
    """An axis-angle Gaussian mixture over the local rotations of ``joints``.

    Treat as immutable: the torch copies of the parameters (per dtype and device) are cached
    on first use.

    Attributes:
        means: (K, D) component means, rad (axis-angle, joint-major: ``x[3 i : 3 i + 3]`` is
            joint ``joints[i]``).
        covariances: (K, D, D) full covariances (floor included), rad^2.
        weights: (K,) mixture weights (sum 1).
        joints: canonical joint indices (1..23), ``D = 3 len(joints)``.
        reg_covar: the covariance floor the fit used, rad^2.
        fit: EM diagnostics, when fitted in this process.
    """

    means: np.ndarray
    covariances: np.ndarray
    weights: np.ndarray
    joints: tuple[int, ...] = PRIOR_JOINTS
    reg_covar: float = REG_COVAR
    fit: EMResult | None = None
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.means = np.asarray(self.means, dtype=np.float64)
        self.covariances = np.asarray(self.covariances, dtype=np.float64)
        self.weights = np.asarray(self.weights, dtype=np.float64)
        self.joints = tuple(int(j) for j in self.joints)
        k, d = self.means.shape
        if self.covariances.shape != (k, d, d) or self.weights.shape != (k,):
            raise ValueError(
                f"pose prior: means {self.means.shape}, covariances {self.covariances.shape}, "
                f"weights {self.weights.shape} do not fit together"
            )
        if d != 3 * len(self.joints):
            raise ValueError(f"pose prior: D = {d} but {len(self.joints)} joints (3 each)")

    @property
    def n_components(self) -> int:
        return int(self.means.shape[0])

    @property
    def dim(self) -> int:
        return int(self.means.shape[1])

    @property
    def log_weights(self) -> np.ndarray:
        return np.log(self.weights)

    @property
    def precision_cholesky(self) -> np.ndarray:
        """(K, D, D) upper-triangular ``P_k`` with ``Sigma_k^-1 = P_k P_k^T``."""
        return _precision_cholesky(self.covariances)

    def features(self, local_aa: Tensor) -> Tensor:
        """(..., D) prior features from (..., 23, 3) local axis-angle rotations (joints 1..23)."""
        idx = torch.as_tensor([j - 1 for j in self.joints], device=local_aa.device)
        return local_aa.index_select(-2, idx).flatten(-2)

    def features_from_quat(self, local_quat: Tensor) -> Tensor:
        """(..., D) prior features from (..., 23, 4) local quaternions (``quat_log``)."""
        return self.features(quat_log(local_quat))

    def _torch_params(self, dtype: torch.dtype, device: torch.device) -> tuple[Tensor, ...]:
        """``(P, mu P, const)`` in ``dtype`` (computed in float64, cached): ``P`` (D, K D) the
        precision factors side by side (``P[:, k D:(k + 1) D] = P_k``), ``mu P`` (K, D) the
        rows ``mu_k P_k``, ``const`` (K,) ``log w_k + log det P_k - D/2 log(2 pi)``."""
        key = (dtype, str(device))
        if key not in self._cache:
            prec = _precision_cholesky(self.covariances)
            k, d = self.means.shape
            log_det = np.log(np.diagonal(prec, axis1=-2, axis2=-1)).sum(-1)
            const = np.log(self.weights) + log_det - 0.5 * d * math.log(2.0 * math.pi)
            prec_cat = prec.transpose(1, 0, 2).reshape(d, k * d)
            mu_prec = np.einsum("kd,kde->ke", self.means, prec)
            self._cache[key] = tuple(
                torch.as_tensor(np.ascontiguousarray(a), dtype=dtype, device=device)
                for a in (prec_cat, mu_prec, const)
            )
        return self._cache[key]

    def component_log_density(self, x: Tensor) -> Tensor:
        """(..., K) ``log(w_k N(x; mu_k, Sigma_k))`` of (..., D) features (differentiable)."""
        if x.shape[-1] != self.dim:
            raise ValueError(f"pose prior: features have {x.shape[-1]} dims, the prior {self.dim}")
        prec_cat, mu_prec, const = self._torch_params(x.dtype, x.device)
        # y_k = (x - mu_k) P_k = x P_k - mu_k P_k: one (..., D) x (D, K D) matrix product for
        # all components, so ||y_k||^2 is the Mahalanobis term.
        y = (x @ prec_cat).unflatten(-1, mu_prec.shape) - mu_prec
        return const - 0.5 * (y * y).sum(-1)

    def negative_log_likelihood(self, x: Tensor, approximation: Approximation = "exact") -> Tensor:
        """(...,) negative log density of (..., D) features ``x`` (nats; differentiable).

        ``approximation="exact"``: ``-logsumexp_k log(w_k N_k(x))``. ``"max"``: SMPLify's
        ``min_k -log(w_k N_k(x))``, the best single component (>= the exact value, by at most
        ``log K``); its gradient is the best component's alone.
        """
        comp = self.component_log_density(x)
        if approximation == "exact":
            return -torch.logsumexp(comp, dim=-1)
        if approximation == "max":
            return -comp.max(dim=-1).values
        raise ValueError(
            f"pose prior: approximation must be 'exact' or 'max', got {approximation!r}"
        )

    def log_likelihood_np(self, x: np.ndarray) -> np.ndarray:
        """(N,) log density of (N, D) features, float64 numpy (diagnostics)."""
        with torch.no_grad():
            return -self.negative_log_likelihood(torch.as_tensor(x, dtype=torch.float64)).numpy()

    def save(
        self,
        path: str | os.PathLike,
        config: dict | None = None,
        inputs: Sequence[str] = (),
        fps: float = 0.0,
        attrs: dict | None = None,
    ) -> None:
        """Write the ``pose_prior`` artifact (float64 datasets under ``prior/``)."""
        datasets = {
            "prior/means": (self.means, "rad: axis-angle, joint-major"),
            "prior/covariances": (self.covariances, "rad^2"),
            "prior/weights": (self.weights, "1"),
        }
        extra = {
            "n_components": self.n_components,
            "reg_covar": float(self.reg_covar),
            "prior_joints": [int(j) for j in self.joints],
            "prior_joint_names": [skeleton.JOINT_NAMES[j] for j in self.joints],
            "features": "local axis-angle (quat_log) of prior_joints, joint-major",
        }
        if self.fit is not None:
            extra.update(
                em_iterations=self.fit.n_iter,
                em_converged=bool(self.fit.converged),
                em_log_likelihood=float(max(self.fit.log_likelihood)),
                em_rows=self.fit.n_rows,
                mirrored=bool(self.fit.mirrored),
            )
        write_artifact(
            path,
            STAGE,
            fps,
            datasets,
            config=config,
            inputs=inputs,
            attrs={**extra, **(attrs or {})},
            float64=list(datasets),
        )

    @classmethod
    def load(cls, path: str | os.PathLike) -> PosePrior:
        """Read a ``pose_prior`` artifact written by :meth:`save`."""
        art = Artifact(path)
        if art.attrs.get("stage") != STAGE:
            raise ArtifactError(f"{art.path}: stage '{art.attrs.get('stage')}', not '{STAGE}'")
        if "prior_joints" not in art.attrs:
            raise ArtifactError(f"{art.path}: no attribute 'prior_joints'")
        return cls(
            means=art.read("prior/means"),
            covariances=art.read("prior/covariances"),
            weights=art.read("prior/weights"),
            joints=tuple(json.loads(art.attrs["prior_joints"])),
            reg_covar=float(art.attrs.get("reg_covar", REG_COVAR)),
        )


# --- fitting ---------------------------------------------------------------------------------


def _precision_cholesky(cov: np.ndarray) -> np.ndarray:
    """(K, D, D) ``P_k = L_k^-T`` for ``Sigma_k = L_k L_k^T``: ``Sigma_k^-1 = P_k P_k^T``."""
    c = torch.as_tensor(cov, dtype=torch.float64)
    chol = torch.linalg.cholesky(c)
    eye = torch.eye(c.shape[-1], dtype=torch.float64).expand_as(c)
    return torch.linalg.solve_triangular(chol, eye, upper=False).transpose(-1, -2).numpy()


def _log_density(x: Tensor, means: Tensor, cov: Tensor, weights: Tensor) -> Tensor:
    """(N, K) ``log(w_k N(x_n; mu_k, Sigma_k))`` (torch float64; EM's E-step)."""
    chol = torch.linalg.cholesky(cov)
    # Whitened residuals L_k^-1 (x_n - mu_k): (K, D, N).
    y = torch.linalg.solve_triangular(chol, (x[None] - means[:, None]).transpose(1, 2), upper=False)
    log_det = torch.log(torch.diagonal(chol, dim1=-2, dim2=-1)).sum(-1)
    const = torch.log(weights) - log_det - 0.5 * x.shape[1] * math.log(2.0 * math.pi)
    return const - 0.5 * (y * y).sum(1).T


def _m_step(x: Tensor, resp: Tensor, reg_covar: float) -> tuple[Tensor, Tensor, Tensor]:
    """Weighted means, covariances (+ ``reg_covar`` on the diagonal) and weights."""
    nk = resp.sum(0) + 10.0 * torch.finfo(torch.float64).eps
    means = (resp.T @ x) / nk[:, None]
    cov = torch.stack(
        [((resp[:, k, None] * (x - means[k])).T @ (x - means[k])) / nk[k] for k in range(len(nk))]
    )
    cov = cov + reg_covar * torch.eye(x.shape[1], dtype=x.dtype)
    return means, cov, nk / nk.sum()


def kmeans_plus_plus(x: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """(k, D) initial centres by k-means++ (Arthur & Vassilvitskii 2007), greedy variant.

    Each new centre is the best (lowest total squared distance) of ``2 + floor(ln k)``
    candidates drawn with probability proportional to the squared distance to the nearest
    centre chosen so far (as scikit-learn does). Deterministic for a seeded ``rng``.
    """
    xt = torch.as_tensor(x, dtype=torch.float64)
    n = xt.shape[0]
    trials = 2 + int(math.log(k))
    chosen = [int(rng.integers(n))]
    d2 = ((xt - xt[chosen[0]]) ** 2).sum(-1)
    for _ in range(1, k):
        total = float(d2.sum())
        if total <= 0.0:  # fewer distinct points than centres
            chosen.append(int(rng.integers(n)))
            continue
        cum = np.cumsum(d2.numpy())
        cand = np.minimum(np.searchsorted(cum, rng.random(trials) * cum[-1]), n - 1)
        cand_d2 = torch.minimum(d2[None], torch.cdist(xt[cand], xt) ** 2)
        best = int(torch.argmin(cand_d2.sum(-1)))
        chosen.append(int(cand[best]))
        d2 = cand_d2[best]
    return x[np.array(chosen)].astype(np.float64)


def kmeans(
    x: np.ndarray, k: int, rng: np.random.Generator, max_iter: int = 100
) -> tuple[np.ndarray, np.ndarray, int]:
    """Lloyd's k-means from :func:`kmeans_plus_plus`: (centres, labels, iterations)."""
    xt = torch.as_tensor(x, dtype=torch.float64)
    centres = torch.as_tensor(kmeans_plus_plus(x, k, rng))
    labels = torch.full((xt.shape[0],), -1, dtype=torch.long)
    n_iter = 0
    while n_iter < max_iter:
        n_iter += 1
        new = torch.cdist(xt, centres).argmin(1)
        if torch.equal(new, labels):
            break
        labels = new
        for c in range(k):
            members = xt[labels == c]
            if len(members):  # an empty cluster keeps its centre
                centres[c] = members.mean(0)
    return centres.numpy(), labels.numpy(), n_iter


def mirror_features(x: np.ndarray, joints: Sequence[int] = PRIOR_JOINTS) -> np.ndarray:
    """(N, D) features of the left/right mirrored poses (``skeleton.MIRROR``).

    Mirroring the world in the sagittal plane (x -> -x: the rest frames are world-aligned and
    the rest skeleton is symmetric) maps a local rotation ``R`` of joint ``j`` to ``M R M``
    (``M = diag(-1, 1, 1)``) on joint ``MIRROR[j]``; for axis-angle, ``(x, y, z) -> (x, -y,
    -z)``. ``joints`` must be closed under mirroring.
    """
    joints = [int(j) for j in joints]
    try:
        perm = [joints.index(skeleton.MIRROR[j]) for j in joints]
    except ValueError as exc:
        raise InputError(f"pose_prior: joints {joints} are not closed under mirroring") from exc
    x = np.asarray(x, dtype=np.float64)
    y = x.reshape(x.shape[0], len(joints), 3)[:, perm] * np.array([1.0, -1.0, -1.0])
    return y.reshape(x.shape)


def fit_pose_prior(
    rotations_aa: np.ndarray,
    n_components: int = N_COMPONENTS,
    reg_covar: float = REG_COVAR,
    seed: int = 0,
    *,
    mirror: bool = True,
    joints: Sequence[int] = PRIOR_JOINTS,
    max_iter: int = 500,
    tol: float = 1e-5,
    num_threads: int | None = 1,
) -> PosePrior:
    """Fit the mixture to (N, D) axis-angle feature rows by EM (Dempster et al. 1977).

    * ``mirror``: also fit the left/right mirrored rows (:func:`mirror_features`), so the prior
      is symmetric (the bundled train set has a left turn but no right turn, one-handed waves).
    * Initialisation: k-means++ and Lloyd iterations (seeded ``numpy`` generator, so the fit is
      deterministic for a seed), responsibilities one-hot on the clusters.
    * EM in float64 (torch). The M-step adds ``reg_covar`` (rad^2) to every covariance's
      diagonal (scikit-learn's ``reg_covar``). That step is not the exact maximiser of the
      expected likelihood, so with ``reg_covar > 0`` EM's monotone increase is no longer
      guaranteed (on the bundled data, with ``reg_covar`` 0.01-0.1, the mean log-likelihood fell
      by at most 5e-4 nats/row near convergence); the iterate with the highest likelihood is
      returned.
    * Stops when the mean log-likelihood per row changes by less than ``tol`` (nats), or after
      ``max_iter`` iterations.
    * ``num_threads``: torch intra-op threads during the fit (restored afterwards; ``None``
      leaves the setting alone). The operations are small, and one thread is the fastest on
      a shared machine: the bundled fit takes about 0.5 s on one thread and 5-10x longer on
      two busy cores.

    Args:
        rotations_aa: (N, D) features (:meth:`PosePrior.features`), rad.
        joints: the canonical joints the columns belong to (``D = 3 len(joints)``).
    """
    x_np = np.asarray(rotations_aa, dtype=np.float64)
    if x_np.ndim != 2 or x_np.shape[1] != 3 * len(joints):
        raise InputError(
            f"pose_prior: features must be (N, {3 * len(joints)}) for {len(joints)} joints, "
            f"got shape {x_np.shape}"
        )
    if x_np.shape[0] < n_components or not np.isfinite(x_np).all():
        raise InputError(
            f"pose_prior: need at least {n_components} finite rows to fit {n_components} "
            f"components, got {x_np.shape[0]}"
        )
    if mirror:
        x_np = np.concatenate([x_np, mirror_features(x_np, joints)])
    previous = torch.get_num_threads()
    if num_threads is not None:
        torch.set_num_threads(int(num_threads))
    try:
        return _fit(x_np, n_components, reg_covar, seed, mirror, tuple(joints), max_iter, tol)
    finally:
        torch.set_num_threads(previous)


def _fit(
    x_np: np.ndarray,
    n_components: int,
    reg_covar: float,
    seed: int,
    mirror: bool,
    joints: tuple[int, ...],
    max_iter: int,
    tol: float,
) -> PosePrior:
    """EM proper (see :func:`fit_pose_prior`)."""
    rng = np.random.default_rng(seed)
    _, labels, k_iter = kmeans(x_np, n_components, rng)
    x = torch.as_tensor(x_np)
    resp = torch.zeros(x.shape[0], n_components, dtype=torch.float64)
    resp[torch.arange(x.shape[0]), torch.as_tensor(labels)] = 1.0
    params = _m_step(x, resp, reg_covar)
    history: list[float] = []
    best = (-math.inf, params)
    converged = False
    for _ in range(max_iter):
        comp = _log_density(x, *params)
        norm = torch.logsumexp(comp, dim=1)
        history.append(float(norm.mean()))
        if history[-1] > best[0]:
            best = (history[-1], params)
        if len(history) > 1 and abs(history[-1] - history[-2]) < tol:
            converged = True
            break
        params = _m_step(x, torch.exp(comp - norm[:, None]), reg_covar)
    means, cov, weights = (p.numpy() for p in best[1])
    fit = EMResult(tuple(history), len(history), converged, k_iter, x.shape[0], mirror)
    return PosePrior(means, cov, weights, joints, reg_covar, fit)


def read_training_rotations(
    paths: Sequence[str | os.PathLike],
    joints: Sequence[int] = PRIOR_JOINTS,
    require_split: str | None = "train",
    every: int = 1,
) -> tuple[np.ndarray, list[str]]:
    """(N, D) prior features of the ``local_quat`` of motion artifacts, and their names.

    With ``require_split`` set, an artifact of another split is an error: the prior is fitted
    on train subjects only (SPEC). ``every`` keeps every ``every``-th frame.
    """
    if not paths:
        raise InputError("pose_prior: no input artifacts to fit the prior on")
    idx = np.array([j - 1 for j in joints])
    rows, names = [], []
    for path in paths:
        art = Artifact(path)
        check_split(art, require_split, "the pose prior")
        q = torch.as_tensor(art.read("local_quat")[::every, idx])
        rows.append(quat_log(q).reshape(q.shape[0], -1).numpy())
        names.append(
            "/".join(
                str(art.attrs.get(k, "?")) for k in ("dataset", "subject", "sequence", "chunk")
            )
        )
    return np.concatenate(rows), names


# --- the stage ---------------------------------------------------------------------------------

DEFAULT_CONFIG: dict[str, Any] = {
    "components": N_COMPONENTS,
    "reg_covar": REG_COVAR,
    "seed": 0,
    "mirror": True,
    "joints": None,
    "every": 1,
    "max_iter": 500,
    "tol": 1e-5,
}
"""Settings of the ``pose_prior`` stage (``joints: null`` = :data:`PRIOR_JOINTS`)."""


def make_pose_prior_artifact(
    paths: Sequence[str | os.PathLike],
    out_path: str | os.PathLike,
    config: Mapping[str, Any] | None = None,
    log: logging.Logger | None = None,
    fitted_on: Sequence[str] = (),
) -> PosePrior:
    """The ``pose_prior`` stage: train ``ingest.h5`` artifacts -> the prior artifact.

    Config keys (section ``pose_prior``, defaults :data:`DEFAULT_CONFIG`): ``components``,
    ``reg_covar`` (rad^2), ``seed``, ``mirror``, ``joints`` (canonical indices 1..23 or
    ``null``), ``every`` (frame subsampling), ``max_iter``, ``tol``. An input of another split
    than ``train`` is an error (SPEC: the prior is fitted on train subjects only).
    """
    log = log or _LOG
    cfg = dict(DEFAULT_CONFIG)
    reject_unknown_keys(config or {}, cfg, "pose_prior")
    cfg.update({k: v for k, v in (config or {}).items() if v is not None or k == "joints"})
    joints = tuple(PRIOR_JOINTS if cfg["joints"] is None else (int(j) for j in cfg["joints"]))
    if not joints or any(not 1 <= j < skeleton.NUM_JOINTS for j in joints):
        raise InputError(f"pose_prior.joints must be joint indices in 1..23, got {cfg['joints']}")
    x, names = read_training_rotations(paths, joints, "train", int(cfg["every"]))
    prior = fit_pose_prior(
        x,
        int(cfg["components"]),
        float(cfg["reg_covar"]),
        int(cfg["seed"]),
        mirror=bool(cfg["mirror"]),
        joints=joints,
        max_iter=int(cfg["max_iter"]),
        tol=float(cfg["tol"]),
    )
    assert prior.fit is not None
    ll = prior.fit.log_likelihood
    log.info(
        "pose prior: %d frames of %d train chunks (%s), %d rows%s, D = %d; EM %d iterations "
        "(%s), mean log-likelihood %.3f -> %.3f nats/row; weights %s",
        x.shape[0],
        len(names),
        ", ".join(names),
        prior.fit.n_rows,
        " with mirrored poses" if prior.fit.mirrored else "",
        prior.dim,
        prior.fit.n_iter,
        "converged" if prior.fit.converged else "max_iter reached",
        ll[0],
        max(ll),
        np.array2string(prior.weights, precision=3),
    )
    fps = Artifact(paths[0]).fps
    prior.save(
        out_path,
        config={**cfg, "joints": list(joints), "fitted_on": list(fitted_on)},
        inputs=[str(p) for p in paths],
        fps=fps,
        attrs={"train_frames": int(x.shape[0]), "train_chunks": names},
    )
    return prior

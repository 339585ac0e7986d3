"""A learned, left/right-symmetric linear shape space of bone lengths (SPEC "Skeleton and body").

The paper optimises SMPL's shape coefficients ``beta`` jointly with the motion (section 3.3,
Table 2; "deviation of the SMPL body shape from the mean body shape" is penalised, 3.3.2)
and scales every primitive of its rigid-body model with the resulting skeleton
(supplementary B). SMPL is not used here, so ``beta`` parametrises the bone lengths of the
canonical skeleton directly, in a space fitted on the distinct skeletons of the train
subjects.

The model lives in **log bone-length space**, so lengths stay positive for any ``beta``::

    bone_lengths(beta) = mean * exp(beta @ basis)

- ``mean`` (23,): the geometric mean of the distinct, symmetrised training skeletons (m);
  ``beta = 0`` is this mean body.
- ``basis[0]`` is all ones: ``beta[0]`` is the natural log of a uniform scale of the whole
  body (``beta[0] = 0.06`` is about 6 % taller). It always exists, however few skeletons
  there are. Its prior std is the larger of an anthropometric value (``size_prior_std``,
  default 0.06: the coefficient of variation of adult stature is about 4 % within a sex and
  about 6 % across both) and the spread of the training skeletons' log sizes.
- ``basis[1:]`` are principal directions (unit norm, orthogonal to each other and to the
  size row) of the size-normalised residuals ``log l_i - log mean - s_i``, with the sample
  std of each training skeleton's coefficient as prior std. ``K`` distinct skeletons support
  at most ``K - 1`` such directions (fewer if the residuals are degenerate), so the fitted
  number of components is ``min(n_components, 1 + rank)``: 3 on the bundled train subjects
  (three distinct skeletons) for the default request of 4.

Left/right symmetry: every input vector is symmetrised (``skeleton.symmetric_bone_lengths``)
before the logs are taken, so the fitted directions lie in the symmetric subspace; they are
symmetrised once more to remove round-off. The retargeted Daz avatar, shared by many
subjects, counts once: vectors that agree within ``dedupe_tol`` (1e-4 m) are one skeleton.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from physmotion.body import skeleton
from physmotion.body.rotations import Tensor
from physmotion.io.artifacts import Artifact, ArtifactError, check_split, write_artifact

STAGE = "shape_space"
SIZE_PRIOR_STD = 0.06
"""Default prior std of the log overall scale (about 6 % of stature, adults of both sexes)."""
DEDUPE_TOL_M = 1e-4
_MIN_STD = 1e-6  # principal directions with a smaller coefficient std are not supported
_MIRROR_BONES = np.array(skeleton.MIRROR[1:]) - 1


@dataclass
class ShapeSpace:
    """A linear shape space in log bone-length space (module docstring).

    Attributes:
        mean: (23,) bone lengths of the mean body, metres.
        basis: (B, 23) directions in log bone length; row 0 is the uniform size direction
            (all ones), rows 1.. unit-norm principal directions.
        prior_std: (B,) prior standard deviation of each coefficient of ``beta``.
        names: one name per distinct source skeleton (the subjects that share it, joined
            with ``+``).
        coefficients: (K, B) least-squares ``beta`` of each source skeleton (diagnostics).
    """

    mean: np.ndarray
    basis: np.ndarray
    prior_std: np.ndarray
    names: tuple[str, ...] = ()
    coefficients: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))

    @property
    def n_components(self) -> int:
        return int(self.basis.shape[0])

    def component_names(self) -> list[str]:
        return ["size", *(f"pc{k}" for k in range(1, self.n_components))]

    def bone_lengths(self, beta: Tensor) -> Tensor:
        """(..., 23) bone lengths (m) from (..., B) coefficients; differentiable in ``beta``.

        Computed in ``beta``'s dtype (float32 or float64).
        """
        mean = torch.as_tensor(self.mean, dtype=beta.dtype, device=beta.device)
        basis = torch.as_tensor(self.basis, dtype=beta.dtype, device=beta.device)
        return mean * torch.exp(beta @ basis)

    def beta_from_bone_lengths(self, bone_lengths: Tensor) -> Tensor:
        """Least-squares ``beta`` (..., B) of (..., 23) bone lengths (projection in log space)."""
        basis = torch.as_tensor(self.basis, dtype=bone_lengths.dtype)
        mean = torch.as_tensor(self.mean, dtype=bone_lengths.dtype)
        resid = torch.log(bone_lengths) - torch.log(mean)
        gram = basis @ basis.T
        return torch.linalg.solve(gram, (resid @ basis.T).unsqueeze(-1)).squeeze(-1)

    def prior_energy(self, beta: Tensor) -> Tensor:
        """``0.5 * sum((beta / prior_std)^2)``: the Gaussian prior's negative log density."""
        std = torch.as_tensor(self.prior_std, dtype=beta.dtype, device=beta.device)
        return 0.5 * ((beta / std) ** 2).sum(-1)

    def save(
        self,
        path: str | os.PathLike,
        config: Mapping[str, Any] | None = None,
        inputs: Sequence[str] = (),
        fps: float = 0.0,
    ) -> None:
        """Write the ``shape_space`` artifact (float64 datasets under ``shape/``)."""
        datasets = {
            "shape/mean": (self.mean, "m"),
            "shape/basis": (self.basis, "1: natural log of bone length per unit beta"),
            "shape/prior_std": (self.prior_std, "1: beta units"),
            "shape/coefficients": (self.coefficients, "1: beta of each source skeleton"),
            "shape/skeletons": (self.skeletons(), "m: the symmetrised source skeletons"),
        }
        write_artifact(
            path,
            STAGE,
            fps,
            datasets,
            config=config,
            inputs=inputs,
            attrs={
                "shape_sources": list(self.names),
                "shape_components": self.component_names(),
                "shape_space": "log bone length",
            },
            float64=list(datasets),
        )

    def skeletons(self) -> np.ndarray:
        """(K, 23) the source skeletons as the space reproduces them (from ``coefficients``)."""
        if self.coefficients.size == 0:
            return np.zeros((0, skeleton.NUM_BONES))
        return self.mean * np.exp(self.coefficients @ self.basis)

    @classmethod
    def load(cls, path: str | os.PathLike) -> ShapeSpace:
        """Read a ``shape_space`` artifact written by ``save``."""
        art = Artifact(path)
        if art.attrs.get("stage") != STAGE:
            raise ArtifactError(f"{art.path}: stage '{art.attrs.get('stage')}', not '{STAGE}'")
        names = json.loads(art.attrs.get("shape_sources", "[]"))
        coef = art.read("shape/coefficients") if "shape/coefficients" in art else None
        return cls(
            mean=art.read("shape/mean"),
            basis=art.read("shape/basis"),
            prior_std=art.read("shape/prior_std"),
            names=tuple(names),
            coefficients=np.zeros((0, 0)) if coef is None else coef,
        )


def dedupe_skeletons(
    bone_length_vectors: np.ndarray, names: Sequence[str] | None = None, tol: float = DEDUPE_TOL_M
) -> tuple[np.ndarray, list[str]]:
    """Distinct skeletons: vectors within ``tol`` (max abs difference, m) of an earlier one merge.

    Returns (K, 23) distinct vectors (first occurrence kept, input order) and one name per
    distinct skeleton: the sorted unique names of the vectors merged into it, joined with ``+``.
    """
    vecs = np.asarray(bone_length_vectors, dtype=np.float64).reshape(-1, skeleton.NUM_BONES)
    names = [f"skeleton{i}" for i in range(len(vecs))] if names is None else list(names)
    if len(names) != len(vecs):
        raise ValueError(f"{len(names)} names for {len(vecs)} bone-length vectors")
    keep: list[int] = []
    groups: list[list[str]] = []
    for i, v in enumerate(vecs):
        for k, j in enumerate(keep):
            if np.max(np.abs(vecs[j] - v)) <= tol:
                groups[k].append(names[i])
                break
        else:
            keep.append(i)
            groups.append([names[i]])
    return vecs[keep], ["+".join(sorted(set(g))) for g in groups]


def _symmetrise_direction(d: np.ndarray) -> np.ndarray:
    return 0.5 * (d + d[..., _MIRROR_BONES])


def fit_shape_space(
    bone_length_vectors: np.ndarray,
    n_components: int = 4,
    names: Sequence[str] | None = None,
    size_prior_std: float = SIZE_PRIOR_STD,
    dedupe_tol: float = DEDUPE_TOL_M,
) -> ShapeSpace:
    """Fit the shape space (module docstring) on training skeletons.

    Args:
        bone_length_vectors: (N, 23) bone lengths (m), e.g. one per train sequence; repeated
            skeletons (within ``dedupe_tol``) count once.
        n_components: components requested, >= 1 (the size direction plus principal
            directions); capped at ``1 + rank`` of the size-normalised residuals.
        names: one name per input vector (subject ids); merged per distinct skeleton.
        size_prior_std: anthropometric floor of the size coefficient's prior std.

    The result is deterministic: each principal direction's sign is fixed so that its
    largest-magnitude entry is positive.
    """
    if n_components < 1:
        raise ValueError(f"n_components must be >= 1, got {n_components}")
    distinct, merged = dedupe_skeletons(bone_length_vectors, names, dedupe_tol)
    if len(distinct) == 0:
        raise ValueError("fit_shape_space: no bone-length vectors")
    if not np.all(np.isfinite(distinct)) or np.any(distinct <= 0):
        raise ValueError("fit_shape_space: bone lengths must be finite and positive")
    x = np.log(skeleton.symmetric_bone_lengths(distinct))
    k = len(x)
    mean_log = x.mean(axis=0)
    centred = x - mean_log
    size = centred.mean(axis=1)  # coefficient on the all-ones row
    resid = centred - size[:, None]
    size_std = float(np.std(size, ddof=1)) if k > 1 else 0.0
    rows = [np.ones(skeleton.NUM_BONES)]
    stds = [max(float(size_prior_std), size_std)]
    if k > 1 and n_components > 1:
        _, sing, vt = np.linalg.svd(resid, full_matrices=False)
        pc_std = sing / np.sqrt(k - 1)
        for s, d in zip(pc_std, vt, strict=True):
            if len(rows) >= n_components or s <= _MIN_STD:
                break
            d = _symmetrise_direction(d)
            d = d - d.mean()  # orthogonal to the size row
            for r in rows[1:]:
                d = d - (d @ r) * r
            d = d / np.linalg.norm(d)
            if d[np.argmax(np.abs(d))] < 0:
                d = -d
            rows.append(d)
            stds.append(float(np.std(resid @ d, ddof=1)))
    basis = np.stack(rows)
    gram = basis @ basis.T
    coefficients = np.linalg.solve(gram, basis @ centred.T).T
    return ShapeSpace(
        mean=np.exp(mean_log),
        basis=basis,
        prior_std=np.asarray(stds),
        names=tuple(merged),
        coefficients=coefficients,
    )


def read_training_skeletons(
    paths: Sequence[str | os.PathLike], require_split: str | None = "train"
) -> tuple[np.ndarray, list[str]]:
    """``bone_lengths`` (N, 23) of motion artifacts and their names ``dataset/subject``.

    With ``require_split`` set, an artifact of another split is an error: the shape space is
    fitted on train subjects only (SPEC "Datasets and the sample sheet").
    """
    vectors, names = [], []
    for path in paths:
        art = Artifact(path)
        check_split(art, require_split, "the shape space")
        vectors.append(art.read("bone_lengths"))
        names.append(f"{art.attrs.get('dataset', '?')}/{art.attrs.get('subject', art.path.stem)}")
    return np.asarray(vectors).reshape(-1, skeleton.NUM_BONES), names


def make_shape_space_artifact(
    ingest_paths: Sequence[str | os.PathLike],
    out_path: str | os.PathLike,
    config: Mapping[str, Any],
    fitted_on: Sequence[str],
    fps: float,
) -> ShapeSpace:
    """The ``shape_space`` stage: the train sequences' ``ingest.h5`` (one chunk each) ->
    ``shape_space.h5``, with the ``shape_space`` config section's ``components``,
    ``size_prior_std`` and ``dedupe_tol_m``; ``fitted_on`` names the datasets."""
    vectors, names = read_training_skeletons(list(ingest_paths))
    space = fit_shape_space(
        vectors,
        n_components=int(config["components"]),
        names=names,
        size_prior_std=float(config.get("size_prior_std", SIZE_PRIOR_STD)),
        dedupe_tol=float(config.get("dedupe_tol_m", DEDUPE_TOL_M)),
    )
    space.save(
        out_path,
        config={**config, "fitted_on": list(fitted_on)},
        inputs=[str(p) for p in ingest_paths],
        fps=float(fps),
    )
    return space


def personal_shape_space(shared: ShapeSpace, bone_lengths: np.ndarray) -> ShapeSpace:
    """A one-component space around one measured body (``kinfit.body: detected``).

    The mean is ``bone_lengths`` (the detections' own proportions, e.g. a TRC's metric joint
    centres, which a shape space learned from a few other people cannot reproduce) and the
    only direction is the uniform size, with the shared space's size prior.
    """
    lengths = np.asarray(bone_lengths, dtype=np.float64).reshape(-1)
    if lengths.shape != shared.mean.shape or not (
        np.isfinite(lengths).all() and (lengths > 0).all()
    ):
        raise ValueError(f"personal shape space: bad bone lengths {lengths}")
    return ShapeSpace(
        mean=lengths,
        basis=np.ones((1, lengths.size)),
        prior_std=np.asarray(shared.prior_std, dtype=np.float64)[:1].copy(),
        names=("detected",),
        coefficients=np.zeros((0, 1)),
    )

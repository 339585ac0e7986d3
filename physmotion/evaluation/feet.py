"""Per-foot views of the 8 foot contact points' arrays, and a physics fit's forces and weight.

Foot 0 (left) is contact points 0-3, foot 1 (right) points 4-7 (physmotion.body.contacts); a
foot is in contact where any of its points is. Shared by the force-plate comparison
(evaluation.force_plates), the per-chunk plots (report.plots), the renders (report.render) and
the video reference table (scripts/video_reference_table.py).
"""

from __future__ import annotations

import numpy as np

from physmotion.body import contacts
from physmotion.evaluation import plausibility as pl
from physmotion.io.artifacts import Artifact, ArtifactError


def foot_contact(point_labels: np.ndarray) -> np.ndarray:
    """(T, 2) bool: a foot is in contact when any of its 4 points is ((T, 8) point labels)."""
    lab = np.asarray(point_labels, dtype=bool)
    if lab.ndim != 2 or lab.shape[1] != contacts.NUM_CONTACTS:
        raise ValueError(f"contact labels {lab.shape}, expected (T, {contacts.NUM_CONTACTS})")
    return lab.reshape(lab.shape[0], 2, 4).any(axis=2)


def foot_vertical_forces(forces: np.ndarray) -> np.ndarray:
    """(T, 2) vertical force (N) per foot: the sum of f_z over its 4 contact points."""
    f = np.asarray(forces, dtype=float)
    if f.ndim != 3 or f.shape[1:] != (contacts.NUM_CONTACTS, 3):
        raise ValueError(f"contact forces {f.shape}, expected (T, {contacts.NUM_CONTACTS}, 3)")
    return f[..., 2].reshape(f.shape[0], 2, 4).sum(axis=2)


def lowest_point_heights(points: np.ndarray) -> np.ndarray:
    """(T, 2) height (m, world z) of each foot's lowest contact point ((T, 8, 3) points)."""
    p = np.asarray(points, dtype=float)
    if p.ndim != 3 or p.shape[1:] != (contacts.NUM_CONTACTS, 3):
        raise ValueError(f"contact points {p.shape}, expected (T, {contacts.NUM_CONTACTS}, 3)")
    return p[..., 2].reshape(p.shape[0], 2, 4).min(axis=2)


def fit_mass_and_gravity(art: Artifact) -> tuple[float, float]:
    """A physics fit's body mass (kg: its ``body_mass_kg`` attribute, else the mass model of
    its bones) and gravity (m/s^2: ``gravity_mps2``, else plausibility.GRAVITY)."""
    if "body_mass_kg" in art.attrs:
        mass = float(art.attrs["body_mass_kg"])
    else:
        mass = float(pl.body_of(art.read("bone_lengths")).total_mass)
    return mass, float(art.attrs.get("gravity_mps2", pl.GRAVITY))


def contact_forces_and_weight(art: Artifact, frames: int) -> tuple[np.ndarray, float, float]:
    """A physics fit's ``contact/forces`` (checked against ``frames``), its body mass and
    gravity (``fit_mass_and_gravity``)."""
    forces = art.read("contact/forces")
    if forces.shape != (frames, contacts.NUM_CONTACTS, 3):
        raise ArtifactError(
            f"{art.path}: contact/forces {forces.shape}, expected "
            f"({frames}, {contacts.NUM_CONTACTS}, 3)"
        )
    return forces, *fit_mass_and_gravity(art)

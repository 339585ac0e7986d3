"""Cutting sequences into even chunks (SPEC.md "The DAG"; paper section 4.2)."""

from __future__ import annotations

import itertools
import math

from physmotion.errors import InputError


def chunk_bounds(n_frames: int, chunk_frames: int) -> list[tuple[int, int]]:
    """The fewest chunks of (nearly) equal length, each at most ``chunk_frames`` long.

    Returns half-open [start, stop) frame ranges covering all frames; lengths differ by at
    most one frame.
    """
    if chunk_frames < 1:
        raise InputError(f"chunk_frames must be >= 1, got {chunk_frames}")
    n_chunks = max(1, math.ceil(n_frames / chunk_frames))
    edges = [round(i * n_frames / n_chunks) for i in range(n_chunks + 1)]
    return list(itertools.pairwise(edges))


def chunk_name(index: int) -> str:
    return f"c{index:02d}"

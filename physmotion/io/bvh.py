"""A small BVH (Biovision hierarchy) reader with forward kinematics, for ``.bvh`` and ``.bvh.gz``.

Conventions (standard BVH, as in every file under ``resources/cmu``):

* The HIERARCHY lists joints depth first; ``End Site`` blocks become joints named
  ``<parent>_End`` with no channels, so every joint of the tree has a position.
* A joint's local rotation is the product of its rotation channels in the order written, in
  degrees: ``Zrotation Yrotation Xrotation`` gives ``R = Rz @ Ry @ Rx``.
* Positions: ``p_child = p_parent + R_parent_global @ OFFSET_child``. A joint with position
  channels (normally only the root) is translated by ``OFFSET + (Xposition, Yposition,
  Zposition)`` from its parent (the world, for the root).

Everything stays in the file's own units and axes; conversion to the project's world frame is
done by :mod:`physmotion.datasets.retarget`. Every problem raises
:class:`physmotion.errors.InputError` naming the file, the line and what is wrong.
"""

from __future__ import annotations

import gzip
import os
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from physmotion.errors import InputError

POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")
ROTATION_CHANNELS = ("Xrotation", "Yrotation", "Zrotation")
_CANONICAL_CHANNEL = {c.lower(): c for c in POSITION_CHANNELS + ROTATION_CHANNELS}


@dataclass
class BVH:
    """A parsed BVH file.

    Attributes:
        path: the file it was read from.
        names: joint names in file order (End Sites included, named ``<parent>_End``).
        parents: (J,) parent index of every joint, -1 for the root; parents precede children.
        offsets: (J, 3) OFFSET of every joint from its parent, in source units.
        channels: per joint, its channel names in file order (empty for End Sites).
        frame_time: seconds per frame (``Frame Time:``).
        frames: (F, C) channel values, float64; columns follow the joints' channels in order.
    """

    path: str
    names: list[str]
    parents: np.ndarray
    offsets: np.ndarray
    channels: list[list[str]]
    frame_time: float
    frames: np.ndarray
    channel_start: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        counts = np.array([len(c) for c in self.channels], dtype=np.int64)
        self.channel_start = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)

    @property
    def n_joints(self) -> int:
        return len(self.names)

    @property
    def n_frames(self) -> int:
        return int(self.frames.shape[0])

    @property
    def n_channels(self) -> int:
        return sum(len(c) for c in self.channels)

    @property
    def fps(self) -> float:
        """Frame rate, snapped to an integer when ``1 / frame_time`` is within 0.01% of one."""
        return frame_rate(self.frame_time)

    @property
    def is_end_site(self) -> np.ndarray:
        """(J,) True for End Sites (joints without channels and without children)."""
        has_child = np.zeros(self.n_joints, dtype=bool)
        has_child[self.parents[self.parents >= 0]] = True
        return np.array([len(c) == 0 for c in self.channels]) & ~has_child

    def joint_index(self, name: str) -> int:
        """Index of joint ``name``; KeyError if absent."""
        return self.names.index(name)

    def channel_values(self, joint: str | int, channel: str) -> np.ndarray:
        """(F,) values of one channel of one joint."""
        j = self.joint_index(joint) if isinstance(joint, str) else int(joint)
        k = self.channels[j].index(channel)
        return self.frames[:, self.channel_start[j] + k]

    def drop_frames(self, n: int) -> BVH:
        """A copy without the first ``n`` frames (e.g. a synthetic T-pose frame 0)."""
        return BVH(
            path=self.path,
            names=list(self.names),
            parents=self.parents.copy(),
            offsets=self.offsets.copy(),
            channels=[list(c) for c in self.channels],
            frame_time=self.frame_time,
            frames=self.frames[n:].copy(),
        )


def frame_rate(frame_time: float) -> float:
    """``1 / frame_time``, snapped to the nearest integer when within 0.01% of it.

    BVH files store rounded frame times (``0.0083333``, ``0.0416667``); snapping makes the
    resampling grid and the frame counts derived from it exact.
    """
    fps = 1.0 / frame_time
    nearest = round(fps)
    if nearest > 0 and abs(fps - nearest) <= 1e-4 * nearest:
        return float(nearest)
    return fps


# ----------------------------------------------------------------------------------------------
# Reading


def _open_text(path: Path) -> Iterator[str]:
    """Lines of a (possibly gzipped) text file, without line endings."""
    opener = gzip.open if path.suffix == ".gz" else open
    try:
        with opener(path, "rt", encoding="utf-8", newline=None) as f:
            for line in f:
                yield line.rstrip("\r\n")
    except FileNotFoundError as exc:
        raise InputError(f"{path}: motion file not found") from exc
    except IsADirectoryError as exc:
        raise InputError(f"{path}: is a folder, not a BVH file") from exc
    except (OSError, EOFError, zlib.error) as exc:
        hint = "corrupt or truncated gzip file" if path.suffix == ".gz" else "unreadable file"
        raise InputError(f"{path}: cannot read the file ({hint}: {exc})") from exc
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not a text BVH file ({exc})") from exc


def _check_exists(path: Path) -> None:
    if not path.exists():
        raise InputError(f"{path}: motion file not found")
    if path.is_dir():
        raise InputError(f"{path}: is a folder, not a BVH file")


def read_bvh_header(path: str | os.PathLike) -> tuple[int, float]:
    """``(n_frames, frame_time)`` from the MOTION header, reading no frame data.

    Cheap enough for building the workflow DAG: stops at the ``Frame Time:`` line.
    """
    path = Path(path)
    _check_exists(path)
    n_frames: int | None = None
    in_motion = False
    for lineno, line in enumerate(_open_text(path), start=1):
        s = line.strip()
        if not in_motion:
            if s == "MOTION":
                in_motion = True
            continue
        if s.startswith("Frames:"):
            n_frames = _parse_int(s[len("Frames:") :], path, lineno, "Frames:")
        elif s.startswith("Frame Time:"):
            if n_frames is None:
                raise InputError(f"{path}, line {lineno}: 'Frame Time:' before 'Frames:'")
            return n_frames, _parse_frame_time(s[len("Frame Time:") :], path, lineno)
        elif s:
            raise InputError(
                f"{path}, line {lineno}: expected 'Frames:' or 'Frame Time:' after MOTION, "
                f"got {s[:40]!r}"
            )
    what = "'Frame Time:' line" if in_motion else "MOTION section"
    raise InputError(f"{path}: no {what} found (truncated or not a BVH file)")


def read_bvh(path: str | os.PathLike) -> BVH:
    """Parse a BVH file (``.bvh`` or gzipped ``.bvh.gz``)."""
    path = Path(path)
    _check_exists(path)
    lines = list(_open_text(path))
    parser = _HierarchyParser(path, lines)
    names, parents, offsets, channels, motion_line = parser.parse()
    n_channels = sum(len(c) for c in channels)
    n_frames, frame_time, first_data = _parse_motion_header(path, lines, motion_line)
    frames = _parse_frames(path, lines, first_data, n_frames, n_channels)
    return BVH(
        path=str(path),
        names=names,
        parents=np.array(parents, dtype=np.int64),
        offsets=np.array(offsets, dtype=np.float64).reshape(-1, 3),
        channels=channels,
        frame_time=frame_time,
        frames=frames,
    )


def _parse_int(text: str, path: Path, lineno: int, what: str) -> int:
    try:
        value = int(text.strip())
    except ValueError:
        raise InputError(
            f"{path}, line {lineno}: '{what}' needs an integer, got {text.strip()!r}"
        ) from None
    if value < 0:
        raise InputError(f"{path}, line {lineno}: '{what}' is negative ({value})")
    return value


def _parse_frame_time(text: str, path: Path, lineno: int) -> float:
    try:
        value = float(text.strip())
    except ValueError:
        raise InputError(
            f"{path}, line {lineno}: 'Frame Time:' needs a number, got {text.strip()!r}"
        ) from None
    if not np.isfinite(value) or value <= 0:
        raise InputError(f"{path}, line {lineno}: 'Frame Time:' must be > 0, got {value}")
    return value


class _HierarchyParser:
    """Recursive-descent parser of the HIERARCHY section, token by token with line numbers."""

    def __init__(self, path: Path, lines: list[str]):
        self.path = path
        self.tokens: list[tuple[str, int]] = []
        self.motion_line = -1
        for i, line in enumerate(lines):
            if line.strip() == "MOTION":
                self.motion_line = i
                break
            self.tokens.extend((tok, i + 1) for tok in line.split())
        self.pos = 0
        self.names: list[str] = []
        self.parents: list[int] = []
        self.offsets: list[list[float]] = []
        self.channels: list[list[str]] = []

    def _error(self, message: str, lineno: int | None = None) -> InputError:
        if lineno is None:
            lineno = self.tokens[self.pos - 1][1] if self.pos > 0 and self.tokens else 1
        return InputError(f"{self.path}, line {lineno}: {message}")

    def _next(self, expected: str) -> tuple[str, int]:
        if self.pos >= len(self.tokens):
            where = "MOTION" if self.motion_line >= 0 else "the end of the file"
            raise self._error(f"hierarchy ends (at {where}) where {expected} was expected")
        tok = self.tokens[self.pos]
        self.pos += 1
        return tok

    def _expect(self, word: str) -> int:
        tok, lineno = self._next(f"'{word}'")
        if tok != word:
            raise self._error(f"expected '{word}', got {tok!r}", lineno)
        return lineno

    def parse(self) -> tuple[list[str], list[int], list[list[float]], list[list[str]], int]:
        if not self.tokens or self.tokens[0][0] != "HIERARCHY":
            got = self.tokens[0][0] if self.tokens else "nothing"
            raise self._error(f"not a BVH file: expected 'HIERARCHY', got {got!r}", 1)
        self.pos = 1
        tok, lineno = self._next("'ROOT'")
        if tok != "ROOT":
            raise self._error(f"expected 'ROOT', got {tok!r}", lineno)
        self._joint(parent=-1)
        if self.pos < len(self.tokens):
            tok, lineno = self.tokens[self.pos]
            raise self._error(f"unexpected {tok!r} after the root joint's block", lineno)
        if self.motion_line < 0:
            raise InputError(f"{self.path}: no MOTION section (truncated file?)")
        return self.names, self.parents, self.offsets, self.channels, self.motion_line

    def _joint(self, parent: int, end_site: bool = False) -> None:
        if end_site:
            name = f"{self.names[parent]}_End"
            lineno = self._expect("Site")
        else:
            name, lineno = self._next("a joint name")
        if name in self.names:
            raise self._error(f"duplicate joint name {name!r}", lineno)
        index = len(self.names)
        self.names.append(name)
        self.parents.append(parent)
        self.offsets.append([0.0, 0.0, 0.0])
        self.channels.append([])
        self._expect("{")
        self._expect("OFFSET")
        vals = []
        for _ in range(3):
            tok, ln = self._next("an OFFSET value")
            vals.append(self._float(tok, ln, f"OFFSET of {name!r}"))
        self.offsets[index] = vals
        while True:
            tok, ln = self._next("'}'")
            if tok == "}":
                return
            if end_site:
                raise self._error(f"unexpected {tok!r} in the End Site of {name[:-4]!r}", ln)
            if tok == "CHANNELS":
                self._channels(index, name)
            elif tok == "JOINT":
                self._joint(parent=index)
            elif tok == "End":
                self._joint(parent=index, end_site=True)
            else:
                raise self._error(f"unexpected {tok!r} in joint {name!r}", ln)

    def _channels(self, index: int, name: str) -> None:
        if self.channels[index]:
            raise self._error(f"joint {name!r} has two CHANNELS lines")
        tok, ln = self._next("a channel count")
        try:
            n = int(tok)
        except ValueError:
            raise self._error(f"CHANNELS of {name!r}: expected a count, got {tok!r}", ln) from None
        chans = []
        for _ in range(n):
            tok, ln = self._next(f"a channel name of {name!r}")
            canon = _CANONICAL_CHANNEL.get(tok.lower())
            if canon is None:
                raise self._error(
                    f"unknown channel {tok!r} of joint {name!r} (known: "
                    f"{', '.join(POSITION_CHANNELS + ROTATION_CHANNELS)})",
                    ln,
                )
            if canon in chans:
                raise self._error(f"channel {tok!r} repeated for joint {name!r}", ln)
            chans.append(canon)
        self.channels[index] = chans

    def _float(self, tok: str, lineno: int, what: str) -> float:
        try:
            value = float(tok)
        except ValueError:
            raise self._error(f"{what}: {tok!r} is not a number", lineno) from None
        if not np.isfinite(value):
            raise self._error(f"{what}: {tok!r} is not finite", lineno)
        return value


def _parse_motion_header(path: Path, lines: list[str], motion: int) -> tuple[int, float, int]:
    """Frames and frame time after the MOTION line; returns the index of the first data line."""
    values: dict[str, tuple[str, int]] = {}
    i = motion + 1
    for key in ("Frames:", "Frame Time:"):
        while i < len(lines) and not lines[i].strip():
            i += 1
        if i >= len(lines):
            raise InputError(f"{path}, line {i}: file ends before '{key}' (truncated file?)")
        s = lines[i].strip()
        if not s.startswith(key):
            raise InputError(f"{path}, line {i + 1}: expected '{key}', got {s[:40]!r}")
        values[key] = (s[len(key) :], i + 1)
        i += 1
    n_frames = _parse_int(values["Frames:"][0], path, values["Frames:"][1], "Frames:")
    frame_time = _parse_frame_time(values["Frame Time:"][0], path, values["Frame Time:"][1])
    return n_frames, frame_time, i


def _parse_frames(
    path: Path, lines: list[str], first: int, n_frames: int, n_channels: int
) -> np.ndarray:
    data = lines[first:]
    # Trailing blank lines are harmless; anything else past the declared count is corruption.
    while data and not data[-1].strip():
        data.pop()
    if len(data) < n_frames:
        raise InputError(
            f"{path}, line {first + len(data)}: MOTION block truncated: 'Frames: {n_frames}' "
            f"but only {len(data)} frame lines"
        )
    if len(data) > n_frames:
        raise InputError(
            f"{path}, line {first + n_frames + 1}: more frame lines than 'Frames: {n_frames}' "
            f"({len(data)} lines)"
        )
    rows = [line.split() for line in data]
    for k, row in enumerate(rows):
        if len(row) != n_channels:
            raise InputError(
                f"{path}, line {first + k + 1}: frame {k} has {len(row)} values, "
                f"the hierarchy has {n_channels} channels"
            )
    try:
        frames = np.array(rows, dtype=np.float64).reshape(n_frames, n_channels)
    except ValueError:
        frames = None
    if frames is None or not np.isfinite(frames).all():
        for k, row in enumerate(rows):
            for c, tok in enumerate(row):
                try:
                    ok = np.isfinite(float(tok))
                except ValueError:
                    ok = False
                if not ok:
                    raise InputError(
                        f"{path}, line {first + k + 1}: frame {k}, value {c + 1}: {tok!r} is not "
                        "a finite number"
                    )
    assert frames is not None
    return frames


# ----------------------------------------------------------------------------------------------
# Forward kinematics


def _axis_rotation(axis: str, degrees: np.ndarray) -> np.ndarray:
    """(F, 3, 3) rotation matrices about one coordinate axis."""
    a = np.deg2rad(degrees)
    c, s = np.cos(a), np.sin(a)
    one, zero = np.ones_like(a), np.zeros_like(a)
    if axis == "X":
        rows = [[one, zero, zero], [zero, c, -s], [zero, s, c]]
    elif axis == "Y":
        rows = [[c, zero, s], [zero, one, zero], [-s, zero, c]]
    else:
        rows = [[c, -s, zero], [s, c, zero], [zero, zero, one]]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def local_transforms(bvh: BVH, frames: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Local rotations (F, J, 3, 3) and translations (F, J, 3) of every joint from its parent."""
    frames = bvh.frames if frames is None else np.asarray(frames, dtype=np.float64)
    n = frames.shape[0]
    rot = np.broadcast_to(np.eye(3), (n, bvh.n_joints, 3, 3)).copy()
    trans = np.broadcast_to(bvh.offsets, (n, bvh.n_joints, 3)).copy()
    for j, chans in enumerate(bvh.channels):
        start = int(bvh.channel_start[j])
        for k, ch in enumerate(chans):
            values = frames[:, start + k]
            if ch in POSITION_CHANNELS:
                trans[:, j, POSITION_CHANNELS.index(ch)] += values
            else:
                rot[:, j] = rot[:, j] @ _axis_rotation(ch[0], values)
    return rot, trans


def bvh_forward_kinematics(
    bvh: BVH, frames: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Global joint positions (F, J, 3) and rotations (F, J, 3, 3), source units and axes.

    ``frames`` defaults to all frames of ``bvh``; pass e.g. ``np.zeros((1, C))`` for the rest
    pose (every rotation zero, the root at its OFFSET).
    """
    rot, trans = local_transforms(bvh, frames)
    pos = np.empty_like(trans)
    glob = np.empty_like(rot)
    for j, p in enumerate(bvh.parents):
        if p < 0:
            glob[:, j] = rot[:, j]
            pos[:, j] = trans[:, j]
        else:
            glob[:, j] = glob[:, p] @ rot[:, j]
            pos[:, j] = pos[:, p] + np.einsum("fij,fj->fi", glob[:, p], trans[:, j])
    return pos, glob


def rest_positions(bvh: BVH) -> np.ndarray:
    """(J, 3) joint positions of the rest pose (all channels zero), source units and axes."""
    pos, _ = bvh_forward_kinematics(bvh, np.zeros((1, bvh.n_channels)))
    return pos[0]

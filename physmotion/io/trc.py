"""OpenSim TRC marker files (``PathFileType 4``): read and write (docs/forces.md, docs/datasets.md
"Format trc").

The layout, as OpenSim, Pose2Sim and OpenCap write it (tab-separated)::

    PathFileType  4  (X/Y/Z)  <file name>
    DataRate  CameraRate  NumFrames  NumMarkers  Units  OrigDataRate  OrigDataStartFrame ...
    100.0     100.0       238        41          mm     100.0         1                  ...
    Frame#  Time  <marker 1>  <tab>  <tab>  <marker 2> ...
                  X1  Y1  Z1  X2  Y2  Z2 ...
    <an optional blank line>
    1  0.00000  x  y  z  x  y  z ...

Positions are kept in the file's own axes and units here (:class:`Trc`); the ingest stage turns
them into our world frame (:func:`positions_m` for the unit, ``retarget.axis_conversion`` for the
up axis). An empty field or ``NaN`` is a gap (the marker was not seen): it reads as NaN, and
:func:`write_trc` writes NaN as an empty field, as OpenSim does.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from physmotion.errors import InputError
from physmotion.io.atomic import atomic_text

UNITS_M: dict[str, float] = {
    "m": 1.0,
    "meter": 1.0,
    "meters": 1.0,
    "metre": 1.0,
    "metres": 1.0,
    "cm": 0.01,
    "centimeters": 0.01,
    "mm": 0.001,
    "millimeters": 0.001,
}
"""Metres per unit of the TRC ``Units`` field (case-insensitive)."""

HEADER_KEYS = (
    "DataRate",
    "CameraRate",
    "NumFrames",
    "NumMarkers",
    "Units",
    "OrigDataRate",
    "OrigDataStartFrame",
    "OrigNumFrames",
)
_HEADER_LINES = 5  # PathFileType, keys, values, marker names, X1 Y1 Z1 ...


@dataclass(frozen=True)
class Trc:
    """One TRC file.

    Attributes:
        path: the file. marker_names: (M,) in file order. positions: (F, M, 3) in the file's
            axes and ``units``, NaN in gaps. times: (F,) s (the ``Time`` column). frames: (F,)
            the ``Frame#`` column. data_rate: Hz. units: the ``Units`` field as written.
        header: the second and third lines, key -> value (strings).
    """

    path: str
    marker_names: tuple[str, ...]
    positions: np.ndarray
    times: np.ndarray
    frames: np.ndarray
    data_rate: float
    units: str
    header: dict[str, str]

    @property
    def n_frames(self) -> int:
        return int(self.positions.shape[0])

    @property
    def unit_m(self) -> float:
        """Metres per file unit (InputError for a unit we do not know)."""
        return unit_to_m(self.units, self.path)

    def positions_m(self) -> np.ndarray:
        """(F, M, 3) positions in metres, in the file's axes."""
        return self.positions * self.unit_m


def unit_to_m(units: str, where: str | os.PathLike = "TRC") -> float:
    """Metres per unit of a TRC ``Units`` field (``mm``, ``cm``, ``m``, ...)."""
    key = str(units).strip().lower()
    if key not in UNITS_M:
        raise InputError(
            f"{where}: Units '{units}' is not a length unit we know (known: mm, cm, m); fix the "
            "file's header or set the dataset's `length_unit_m`"
        )
    return UNITS_M[key]


def _header(lines: list[str], path: str) -> tuple[dict[str, str], tuple[str, ...]]:
    if len(lines) < _HEADER_LINES:
        raise InputError(f"{path}: {len(lines)} line(s); a TRC file has a 5-line header")
    if not lines[0].startswith("PathFileType"):
        raise InputError(
            f"{path}, line 1: expected 'PathFileType 4 (X/Y/Z) ...' (an OpenSim TRC file), got "
            f"{lines[0][:60]!r}"
        )
    keys = lines[1].split()
    values = lines[2].split()
    if len(values) < len(keys) or "DataRate" not in keys or "Units" not in keys:
        raise InputError(
            f"{path}, lines 2-3: expected the header keys {' '.join(HEADER_KEYS)} and one value "
            f"each; got keys {keys} and values {values}"
        )
    header = dict(zip(keys, values, strict=False))
    fields = lines[3].rstrip("\r\n").split("\t")
    if len(fields) < 3 or fields[0].strip() != "Frame#":
        raise InputError(f"{path}, line 4: expected 'Frame#<tab>Time<tab><marker names>'")
    names = tuple(f.strip() for f in fields[2:] if f.strip())
    if not names:
        raise InputError(f"{path}, line 4: no marker names")
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise InputError(f"{path}, line 4: duplicate marker name(s) {', '.join(dup)}")
    n_markers = header.get("NumMarkers")
    if n_markers is not None and n_markers.isdigit() and int(n_markers) != len(names):
        raise InputError(f"{path}: NumMarkers is {n_markers} but line 4 names {len(names)} markers")
    return header, names


def _number(text: str, path: str, line: int, what: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise InputError(f"{path}, line {line}: {what} '{text}' is not a number") from None


def read_trc(path: str | os.PathLike) -> Trc:
    """Read a TRC file; InputError naming the file and line for anything malformed.

    Rows shorter than the marker columns (trailing markers not seen) and empty or ``NaN``
    fields read as gaps (NaN). ``NumFrames`` in the header is informative: the data rows count.
    """
    where = os.fspath(path)
    try:
        text = Path(path).read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise InputError(f"{where}: cannot read the TRC file ({exc})") from exc
    lines = text.splitlines()
    header, names = _header(lines, where)
    rate = _number(header["DataRate"], where, 3, "DataRate")
    if not (np.isfinite(rate) and rate > 0):
        raise InputError(f"{where}, line 3: DataRate must be a positive number, got {rate}")
    n_cols = 2 + 3 * len(names)
    rows: list[np.ndarray] = []
    for i, line in enumerate(lines[_HEADER_LINES:], start=_HEADER_LINES + 1):
        if not line.strip():
            continue
        fields = line.rstrip("\r\n").split("\t")
        if len(fields) > n_cols and any(f.strip() for f in fields[n_cols:]):
            raise InputError(
                f"{where}, line {i}: {len(fields)} fields, more than Frame#, Time and 3 per "
                f"marker ({n_cols}) for the {len(names)} markers of line 4"
            )
        if len(fields) < 2 or not fields[0].strip() or not fields[1].strip():
            raise InputError(f"{where}, line {i}: a data row needs Frame# and Time")
        values = np.full(n_cols, np.nan)
        for c, f in enumerate(fields[:n_cols]):
            f = f.strip()
            if f and f.lower() != "nan":
                values[c] = _number(f, where, i, "field")
        rows.append(values)
    if not rows:
        raise InputError(f"{where}: no data rows after the header")
    data = np.stack(rows)
    times = data[:, 1]
    if not (np.diff(times) > 0).all():
        bad = int(np.flatnonzero(np.diff(times) <= 0)[0]) + 1
        raise InputError(f"{where}: the Time column does not increase (data row {bad + 1})")
    return Trc(
        path=where,
        marker_names=names,
        positions=data[:, 2:].reshape(-1, len(names), 3),
        times=times,
        frames=data[:, 0],
        data_rate=float(rate),
        units=header["Units"],
        header=header,
    )


def trc_frame_count(path: str | os.PathLike) -> tuple[int, float]:
    """``(data rows, DataRate)`` without parsing the numbers (for building the DAG)."""
    where = os.fspath(path)
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            lines = fh.read().splitlines()
    except OSError as exc:
        raise InputError(f"{where}: cannot read the TRC file ({exc})") from exc
    header, _ = _header(lines, where)
    rate = _number(header["DataRate"], where, 3, "DataRate")
    n = sum(1 for line in lines[_HEADER_LINES:] if line.strip())
    return n, rate


def trc_units(path: str | os.PathLike) -> str:
    """The ``Units`` field of a TRC header (reads the first lines only)."""
    where = os.fspath(path)
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            lines = [fh.readline() for _ in range(_HEADER_LINES)]
    except OSError as exc:
        raise InputError(f"{where}: cannot read the TRC file ({exc})") from exc
    header, _ = _header([line for line in lines if line], where)
    return header["Units"]


def _field(value: float) -> str:
    return "" if not np.isfinite(value) else repr(float(value))


def trc_text(
    marker_names: list[str] | tuple[str, ...],
    positions: np.ndarray,
    rate_hz: float,
    units: str = "m",
    start_time_s: float = 0.0,
    file_name: str = "physmotion.trc",
) -> str:
    """The text of a TRC file (positions (F, M, 3) in the file's axes and ``units``; NaN is
    written as an empty field, a gap). Numbers keep full precision (they read back exactly)."""
    positions = np.asarray(positions, dtype=np.float64)
    n, m = positions.shape[:2]
    if positions.shape != (n, len(marker_names), 3):
        raise ValueError(
            f"positions of shape {positions.shape} for {len(marker_names)} marker names"
        )
    unit_to_m(units)
    out = [
        f"PathFileType\t4\t(X/Y/Z)\t{file_name}",
        "\t".join(HEADER_KEYS),
        "\t".join(
            [f"{rate_hz:g}", f"{rate_hz:g}", str(n), str(m), units, f"{rate_hz:g}", "1", str(n)]
        ),
        "\t".join(["Frame#", "Time", *(f"{name}\t\t" for name in marker_names)]),
        "\t".join(["", "", *(f"X{i}\tY{i}\tZ{i}" for i in range(1, m + 1))]),
        "",
    ]
    for f in range(n):
        cells = [str(f + 1), repr(float(start_time_s + f / rate_hz))]
        cells += [_field(v) for v in positions[f].reshape(-1)]
        out.append("\t".join(cells))
    return "\n".join(out) + "\n"


def write_trc(
    path: str | os.PathLike,
    marker_names: list[str] | tuple[str, ...],
    positions: np.ndarray,
    rate_hz: float,
    units: str = "m",
    start_time_s: float = 0.0,
) -> Path:
    """Write a TRC file atomically (see :func:`trc_text`)."""
    text = trc_text(marker_names, positions, rate_hz, units, start_time_s, Path(path).name)
    with atomic_text(Path(path)) as fh:
        fh.write(text)
    return Path(path)

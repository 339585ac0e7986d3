"""OpenSim ``.mot`` / ``.sto`` storage files: read and write (docs/forces.md "Files").

The layout, as OpenSim writes it (ground reactions, coordinates, any table over time)::

    <name>                       an optional first line without '=' (or a ``name=`` key)
    version=1
    nRows=4778                   data rows
    nColumns=19                  columns, time included
    inDegrees=no
    <free text lines, ignored>
    endheader
    time  <label 1>  <label 2> ...          tab-separated labels, ``time`` first
    0.000000  0.0  ...                      one row per sample, whitespace-separated

``nRows`` and ``nColumns`` are optional; where the header has them they must match the data.
Any other ``key=value`` line is kept in :attr:`Mot.header`. The time column must increase
strictly. Every problem raises :class:`physmotion.errors.InputError` naming the file and the
line. Values keep the file's own units and axes (ground reactions: N, m, N m, OpenSim's y up;
:mod:`physmotion.datasets.forces` turns them into our world frame).

:func:`write_mot` writes the same layout atomically, with every number at full precision
(Python's shortest round-trip repr), so that a written file reads back exactly.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from physmotion.errors import InputError
from physmotion.io.atomic import atomic_text

END_HEADER = "endheader"
TIME_COLUMN = "time"


@dataclass(frozen=True)
class Mot:
    """One ``.mot`` / ``.sto`` file.

    Attributes:
        path: the file. name: the first header line (or the ``name=`` key; "" if none).
        columns: the column labels, ``time`` first. data: (N, C) float64, one row per sample,
            the time in column 0. in_degrees: the ``inDegrees`` key (False if absent).
        header: every ``key=value`` line of the header, key -> value (strings).
    """

    path: str
    name: str
    columns: tuple[str, ...]
    data: np.ndarray
    in_degrees: bool = False
    header: dict[str, str] = field(default_factory=dict)

    @property
    def times(self) -> np.ndarray:
        """(N,) seconds."""
        return self.data[:, 0]

    @property
    def n_rows(self) -> int:
        return int(self.data.shape[0])

    def column(self, label: str) -> np.ndarray:
        """(N,) values of column ``label`` (InputError naming the file if it has none)."""
        if label not in self.columns:
            raise InputError(f"{self.path}: no column '{label}'")
        return self.data[:, self.columns.index(label)]


def _count(value: str, key: str, path: str, line: int) -> int:
    try:
        n = int(value)
    except ValueError:
        raise InputError(f"{path}, line {line}: {key}={value!r} is not a whole number") from None
    if n < 0:
        raise InputError(f"{path}, line {line}: {key}={n} is negative")
    return n


def _header(lines: list[str], path: str) -> tuple[str, dict[str, str], dict[str, int], int]:
    """(name, key=value pairs, the line number of each key, index of the line after
    ``endheader``)."""
    name = ""
    header: dict[str, str] = {}
    where: dict[str, int] = {}
    for i, raw in enumerate(lines):
        line = raw.strip()
        if line.lower() == END_HEADER:
            return name, header, where, i + 1
        if "=" in line:
            key, _, value = line.partition("=")
            header[key.strip()] = value.strip()
            where[key.strip()] = i + 1
        elif i == 0:
            name = line
    raise InputError(
        f"{path}: no '{END_HEADER}' line; an OpenSim .mot/.sto file has a header (name, "
        "version=1, nRows=..., nColumns=..., inDegrees=...) ended by a line 'endheader'"
    )


def read_mot(path: str | os.PathLike) -> Mot:
    """Read a ``.mot`` / ``.sto`` file (module docstring); InputError naming the file and the
    line for a missing ``endheader``, a row or column count that disagrees with the header, a
    field that is not a number, or a time that does not increase."""
    where = os.fspath(path)
    try:
        text = Path(path).read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise InputError(f"{where}: cannot read the .mot file ({exc})") from exc
    lines = text.splitlines()
    name, header, key_line, body = _header(lines, where)
    name = header.get("name", name)
    labels, body = _column_labels(lines, body, header, key_line, where)
    rows, line_of_row = _data_rows(lines, body + 1, labels, where)
    if "nRows" in header:
        n = _count(header["nRows"], "nRows", where, key_line["nRows"])
        if n != len(rows):
            raise InputError(
                f"{where}: {len(rows)} data rows, but the header says nRows={n} "
                f"(line {key_line['nRows']})"
            )
    if not rows:
        raise InputError(f"{where}: no data rows after the column labels")
    data = np.array(rows, dtype=np.float64)
    _check_times(data[:, 0], line_of_row, where)
    in_degrees = header.get("inDegrees", "no").strip().lower() in ("yes", "true", "1")
    return Mot(
        path=where,
        name=name,
        columns=tuple(labels),
        data=data,
        in_degrees=in_degrees,
        header=header,
    )


def _column_labels(
    lines: list[str], body: int, header: dict[str, str], key_line: dict[str, int], where: str
) -> tuple[list[str], int]:
    """The column labels (the first non-empty line from ``body`` on, tab- or space-separated,
    ``time`` first, no duplicates, as many as ``nColumns`` says) and the index of their line."""
    while body < len(lines) and not lines[body].strip():
        body += 1
    if body >= len(lines):
        raise InputError(f"{where}: no column labels after '{END_HEADER}'")
    label_line = lines[body].strip()
    labels = (
        [c.strip() for c in label_line.split("\t")] if "\t" in label_line else label_line.split()
    )
    labels = [c for c in labels if c]
    if labels[0].lower() != TIME_COLUMN:
        raise InputError(
            f"{where}, line {body + 1}: the first column is '{labels[0]}', expected 'time'"
        )
    dup = sorted({c for c in labels if labels.count(c) > 1})
    if dup:
        raise InputError(f"{where}, line {body + 1}: duplicate column(s) {', '.join(dup)}")
    if "nColumns" in header:
        n = _count(header["nColumns"], "nColumns", where, key_line["nColumns"])
        if n != len(labels):
            raise InputError(
                f"{where}, line {body + 1}: {len(labels)} column labels, but the header says "
                f"nColumns={n} (line {key_line['nColumns']})"
            )
    return labels, body


def _data_rows(
    lines: list[str], start: int, labels: list[str], where: str
) -> tuple[list[list[float]], list[int]]:
    """The numbers of the non-empty lines from ``start`` on, one per label each, and the
    (1-based) line number of every row."""
    rows: list[list[float]] = []
    line_of_row: list[int] = []
    for i in range(start, len(lines)):
        fields = lines[i].split()
        if not fields:
            continue
        if len(fields) != len(labels):
            raise InputError(
                f"{where}, line {i + 1}: {len(fields)} fields, expected {len(labels)} (one per "
                "column label)"
            )
        try:
            rows.append([float(f) for f in fields])
        except ValueError:
            bad = next(f for f in fields if not _is_number(f))
            col = labels[fields.index(bad)]
            raise InputError(
                f"{where}, line {i + 1}: field '{bad}' (column '{col}') is not a number"
            ) from None
        line_of_row.append(i + 1)
    return rows, line_of_row


def _check_times(times: np.ndarray, line_of_row: list[int], where: str) -> None:
    """InputError naming the line of the first time that is not finite or does not increase."""
    if not np.isfinite(times).all():
        bad = int(np.flatnonzero(~np.isfinite(times))[0])
        raise InputError(f"{where}, line {line_of_row[bad]}: time '{times[bad]}' is not finite")
    steps = np.diff(times)
    if (steps <= 0).any():
        bad = int(np.flatnonzero(steps <= 0)[0]) + 1
        raise InputError(
            f"{where}, line {line_of_row[bad]}: time {times[bad]:.9g} s does not increase "
            f"(the row before has {times[bad - 1]:.9g} s)"
        )


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def mot_text(
    columns: Sequence[str],
    data: np.ndarray,
    name: str = "physmotion",
    in_degrees: bool = False,
) -> str:
    """The text of a ``.mot`` file: ``columns`` (``time`` first) and (N, C) ``data``, every
    number at full precision (reads back exactly; NaN is written ``nan``)."""
    data = np.asarray(data, dtype=np.float64)
    cols = [str(c) for c in columns]
    if data.ndim != 2 or data.shape[1] != len(cols):
        raise ValueError(f"data of shape {data.shape} for {len(cols)} columns")
    if not cols or cols[0] != TIME_COLUMN:
        raise ValueError(f"the first column must be 'time', got {cols[:1]}")
    if any(not c or any(ch.isspace() for ch in c) for c in cols) or len(set(cols)) != len(cols):
        raise ValueError(f"column labels must be distinct and without blanks: {cols}")
    if "\n" in name or "=" in name or name.strip().lower() == END_HEADER:
        raise ValueError(f"invalid name line {name!r}")
    times = data[:, 0]
    if not (np.isfinite(times).all() and (np.diff(times) > 0).all()):
        raise ValueError("the time column must be finite and increase strictly")
    out = [
        name or "physmotion",
        "version=1",
        f"nRows={data.shape[0]}",
        f"nColumns={len(cols)}",
        f"inDegrees={'yes' if in_degrees else 'no'}",
        END_HEADER,
        "\t".join(cols),
    ]
    out += ["\t".join(repr(v) for v in row) for row in data.tolist()]
    return "\n".join(out) + "\n"


def write_mot(
    path: str | os.PathLike,
    columns: Sequence[str],
    data: np.ndarray,
    name: str = "physmotion",
    in_degrees: bool = False,
) -> Path:
    """Write a ``.mot`` file atomically (:func:`mot_text`)."""
    text = mot_text(columns, data, name, in_degrees)
    with atomic_text(Path(path)) as fh:
        fh.write(text)
    return Path(path)

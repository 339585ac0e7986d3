"""Tables as text: Markdown pipe tables and their standalone HTML page (docs/report.md).

Torch- and matplotlib-free, at the bottom of the package, so that the estimation, force-plate,
video-reference and synthesis tables (evaluation/, synthesis/) and the report share one format:

* ``format_value``: one cell, a number with a fixed number of decimals, NaN as ``n/a``;
* ``markdown_table``: the lines of a pipe table of a DataFrame's columns;
* ``markdown_tables_html``: the Markdown of ``#`` headings, paragraphs and pipe tables as an
  HTML page, which the Snakemake report shows inline (it offers Markdown only as a download).
"""

from __future__ import annotations

import html
import math
import re
from collections.abc import Mapping, Sequence
from typing import Any

import pandas as pd


def format_value(value: Any, digits: int) -> str:
    """A table cell: a number with ``digits`` decimals, NaN as ``n/a``, anything else as text."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        return str(value)
    if math.isnan(x):
        return "n/a"
    return f"{x:.{digits}f}"


def markdown_table(rows: pd.DataFrame, cols: Sequence[str], fmt: Mapping[str, int]) -> list[str]:
    """The lines of a Markdown pipe table of ``rows``' columns ``cols``: ``stage`` as text,
    ``frames`` as an integer, every other cell by :func:`format_value` with ``fmt[col]``
    decimals (default 2)."""
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    for _, r in rows.iterrows():
        vals = []
        for c in cols:
            if c == "stage":
                vals.append(str(r[c]))
            elif c == "frames":
                vals.append(str(int(r[c])))
            else:
                vals.append(format_value(r[c], fmt.get(c, 2)))
        lines.append("| " + " | ".join(vals) + " |")
    return lines


def _inline(text: str) -> str:
    """Escape ``text`` and turn Markdown `code` spans into <code>."""
    return re.sub(r"`([^`]*)`", r"<code>\1</code>", html.escape(text, quote=False))


def markdown_tables_html(markdown: str, title: str = "") -> str:
    """A standalone HTML page of the tables Markdown (``#`` headings, paragraphs, pipe tables,
    as physmotion.evaluation.estimation.markdown_tables writes), for the Snakemake report, which
    shows HTML inline but offers Markdown and TSV only as downloads."""
    out = [
        "<!DOCTYPE html>",
        '<html><head><meta charset="utf-8">',
        f"<title>{html.escape(title or 'tables')}</title>",
        "<style>body{font-family:sans-serif;font-size:14px;margin:1em}"
        "table{border-collapse:collapse;margin:0.5em 0 1em}"
        "th,td{border:1px solid #bbb;padding:2px 8px;text-align:right}"
        "th:first-child,td:first-child{text-align:left}th{background:#eee}"
        "p{max-width:60em}</style></head><body>",
    ]
    rows: list[list[str]] = []

    def flush() -> None:
        if not rows:
            return
        out.append("<table>")
        out.append("<tr>" + "".join(f"<th>{_inline(c)}</th>" for c in rows[0]) + "</tr>")
        for r in rows[1:]:
            out.append("<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>")
        out.append("</table>")
        rows.clear()

    for line in markdown.splitlines():
        s = line.strip()
        if s.startswith("|"):
            cells = [c.strip() for c in s.strip("|").split("|")]
            if not all(re.fullmatch(r":?-+:?", c) for c in cells):
                rows.append(cells)
            continue
        flush()
        if not s:
            continue
        m = re.match(r"(#{1,6})\s+(.*)", s)
        if m:
            level = len(m.group(1))
            out.append(f"<h{level}>{_inline(m.group(2))}</h{level}>")
        else:
            out.append(f"<p>{_inline(s)}</p>")
    flush()
    out.append("</body></html>")
    return "\n".join(out) + "\n"

"""Tables as text (physmotion.io.tables): cells, pipe tables and the HTML page, against
hand-written expectations; and the torch-free import of the modules that only draw and format."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pandas as pd
from conftest import REPO

from physmotion.io.tables import format_value, markdown_table, markdown_tables_html


def test_format_value_fixes_decimals_and_writes_nan_as_na():
    assert format_value(1.23456, 2) == "1.23"
    assert format_value(2, 0) == "2"
    assert format_value(np.float32(0.5), 3) == "0.500"
    assert format_value(float("nan"), 1) == "n/a"
    assert format_value("walk", 2) == "walk"
    assert format_value(None, 2) == "None"


def test_markdown_table_formats_stage_frames_and_metrics():
    rows = pd.DataFrame(
        {"stage": ["kinfit", "physfit"], "frames": [40.0, 7.0], "a": [1.0, np.nan], "b": [2, 3]}
    )
    lines = markdown_table(rows, ["stage", "frames", "a", "b"], {"a": 1})
    assert lines == [
        "| stage | frames | a | b |",
        "|---|---|---|---|",
        "| kinfit | 40 | 1.0 | 2.00 |",
        "| physfit | 7 | n/a | 3.00 |",
    ]


def test_markdown_tables_html():
    md = (
        "# Estimation metrics: dataset `toy`, 50 fps\n\nErrors in mm <lower is better>.\n\n"
        "## split `val`, action `all`\n\n| stage | frames | mpjpe_mm |\n|---|---|---|\n"
        "| kinfit | 40 | 12.5 |\n| physfit | 40 | n/a |\n\nContact-force checks:\n"
    )
    page = markdown_tables_html(md, "toy")
    assert page.startswith("<!DOCTYPE html>")
    assert "<h1>Estimation metrics: dataset <code>toy</code>, 50 fps</h1>" in page
    assert "<p>Errors in mm &lt;lower is better&gt;.</p>" in page
    assert page.count("<table>") == 1 and "<th>mpjpe_mm</th>" in page
    assert "<td>physfit</td><td>40</td><td>n/a</td>" in page
    assert "---" not in page
    assert page.index("</table>") < page.index("<p>Contact-force checks:</p>")


def test_io_figure_style_and_synthesis_figures_and_tables_do_not_load_torch():
    # import-linter sees static imports only: this catches a torch import reached at run time
    code = (
        "import importlib, pkgutil, sys\n"
        "import physmotion.io\n"
        "for m in pkgutil.iter_modules(physmotion.io.__path__):\n"
        "    importlib.import_module('physmotion.io.' + m.name)\n"
        "import physmotion.report.style, physmotion.synthesis.plots, physmotion.synthesis.tables\n"
        "loaded = sorted(m for m in ('torch', 'physmotion.dynamics', 'physmotion.evaluation')"
        " if m in sys.modules)\n"
        "assert not loaded, loaded\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO)

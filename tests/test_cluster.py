"""The cluster resource model (physmotion/workflow/cluster.py, docs/cluster.md "Resources")."""

import re
from pathlib import Path

import pytest

from physmotion.workflow import cluster

REPO = Path(__file__).resolve().parents[1]


def _rules() -> set[str]:
    text = "\n".join(p.read_text() for p in (REPO / "workflow/rules").glob("*.smk"))
    return set(re.findall(r"^rule (\w+):", text, re.M))


def test_every_rule_has_a_model_and_declares_resources():
    rules = _rules()
    assert {"kinfit", "physfit", "dlow_train"} <= rules
    assert rules <= set(cluster.MODELS)
    text = "\n".join(p.read_text() for p in (REPO / "workflow/rules").glob("*.smk"))
    for block in re.split(r"^rule ", text, flags=re.M)[1:]:
        name = block.split(":", 1)[0]
        assert "    resources:\n" in block, name
        threads = re.findall(r"^    threads: (.+)$", block, re.M)
        assert threads in ([], ["1"]), name  # local runs: one thread per job (the default)


def test_requests_grow_with_frames_iterations_and_attempt():
    small, large = cluster.request("physfit", 100), cluster.request("physfit", 20000)
    assert large["runtime"] > small["runtime"] and large["mem_mb"] > small["mem_mb"]
    assert small["mem_mb"] >= cluster.MEM_FLOOR_MB
    second = cluster.request("physfit", 20000, attempt=2)
    assert second["runtime"] == 2 * large["runtime"] and second["mem_mb"] == 2 * large["mem_mb"]
    # a tenth of the default iterations: a tenth of the work
    assert cluster.work_frames("kinfit", 1000, kinfit_iterations=25) == pytest.approx(100)
    assert cluster.work_frames(
        "physfit", 1000, physfit_iterations=50, force_warmup_iterations=10
    ) == pytest.approx(100)
    assert cluster.work_frames("render", 5000, render_frames=1000, render_fps=50) == 2000


def test_runtime_is_capped_and_covers_the_measured_worst_case():
    assert cluster.request("dlow_train", 0, work=5_000_000)["runtime"] == cluster.MAX_RUNTIME_MIN
    # the slowest measured physics fit: 96.5 CPU seconds, 571 MB at 1778 frames
    req = cluster.request("physfit", 1778)
    assert 60 * req["runtime"] > 3 * 96.5 and req["mem_mb"] > 571

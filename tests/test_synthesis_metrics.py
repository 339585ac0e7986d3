"""Synthesis metrics, table and plot (physmotion.synthesis.metrics, .tables, .plots) on
hand-made cases with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from physmotion.synthesis import metrics as sm
from physmotion.synthesis.plots import pick_windows, plot_sampled_futures, sampled_futures_figure
from physmotion.synthesis.tables import summarize_seeds, synthesis_table

D = 45
F = 4


def _const(value: np.ndarray | float, frames: int = F) -> np.ndarray:
    """(frames, 45) a pose held still: every pose column ``value`` (or the given 42-vector),
    random velocity columns (the metrics must ignore them)."""
    out = np.empty((frames, D))
    out[:, :42] = value
    out[:, 42:] = np.random.default_rng(frames).normal(size=(frames, 3))
    return out


def _unit(scale: float) -> np.ndarray:
    """A 42-vector of norm ``scale`` along the first pose column."""
    v = np.zeros(42)
    v[0] = scale
    return v


# --- APD --------------------------------------------------------------------------------------


def test_apd_of_identical_samples_is_zero():
    s = np.stack([_const(0.3)] * 5)
    s[:, :, 42:] = np.arange(5)[:, None, None]  # differing velocities do not count
    assert sm.apd(s) == 0.0
    assert sm.apd(s[:1]) == 0.0  # a single sample has no pair


def test_apd_of_known_offsets():
    # two samples at a constant 0.1 m apart in every pose column: ||.|| = 0.1 sqrt(F * 42)
    two = np.stack([_const(0.0), _const(0.1)])
    assert np.isclose(sm.apd(two), 0.1 * np.sqrt(F * 42))
    # three samples at 0, 1, 3 along one column at one frame: pairs 1, 3, 2 -> mean 2
    three = np.zeros((3, F, D))
    three[:, 2, 5] = [0.0, 1.0, 3.0]
    assert np.isclose(sm.apd(three), 2.0)


# --- ADE / FDE --------------------------------------------------------------------------------


def test_ade_fde_of_a_constant_offset():
    gt = _const(0.0)
    offset = np.full(42, 0.3 / np.sqrt(42))  # norm 0.3 m per frame
    assert np.isclose(sm.ade(_const(offset)[None], gt), 0.3)
    assert np.isclose(sm.fde(_const(offset)[None], gt), 0.3)


def test_best_of_k_picks_the_least_per_metric():
    gt = _const(0.0)
    steady = _const(_unit(0.3))  # ADE 0.3, FDE 0.3
    ramp = np.stack([_const(_unit(0.1 * (t + 1)), 1)[0] for t in range(F)])  # 0.1 .. 0.4
    far = _const(_unit(0.9))
    samples = np.stack([far, steady, ramp])
    assert np.isclose(sm.ade(samples, gt), 0.25)  # the ramp's mean
    assert np.isclose(sm.fde(samples, gt), 0.3)  # the steady sample's end
    assert np.isclose(sm.ade(samples[[0]], gt), 0.9)


# --- multimodal ground truth ------------------------------------------------------------------


def test_multimodal_selection():
    last = np.stack([_unit(x) for x in (0.0, 0.3, 0.6, 2.0)])
    groups = sm.multimodal_indices(last, threshold=0.5)
    assert [g.tolist() for g in groups] == [[0, 1], [0, 1, 2], [1, 2], [3]]
    futures = np.arange(4)[:, None, None] * np.ones((4, F, 42))
    multi = sm.multimodal_ground_truth(last, futures, threshold=0.5)
    assert [m[:, 0, 0].tolist() for m in multi] == [[0, 1], [0, 1, 2], [1, 2], [3]]
    # the threshold is on the flattened pose: 0.3 along each of two columns is 0.42 apart
    pair = np.zeros((2, 42))
    pair[1, :2] = 0.3
    assert [g.tolist() for g in sm.multimodal_indices(pair, 0.4)] == [[0], [1]]
    assert [g.tolist() for g in sm.multimodal_indices(pair, 0.5)] == [[0, 1], [0, 1]]


def test_mmade_mmfde_average_over_the_multimodal_futures():
    samples = _const(0.0)[None]
    multi = np.stack([_const(_unit(0.2)), _const(_unit(0.6))])
    assert np.isclose(sm.mmade(samples, multi), 0.4)
    assert np.isclose(sm.mmfde(samples, multi), 0.4)


def test_evaluate_samples():
    h = 2
    # windows 0 and 1 share their last history pose, window 2 is far away
    windows = np.zeros((3, h + F, D))
    windows[0, h:, 0] = 0.2
    windows[1, h:, 0] = 0.6
    windows[2, :, 0] = 5.0
    samples = np.zeros((3, 2, F, D))
    samples[0, 1, :, 1] = 0.5  # window 0: exact zeros (ADE 0.2) and a sample 0.5 off
    samples[1] = 0.0  # window 1: ADE 0.6
    samples[2, :, :, 0] = 5.0  # window 2: exact
    out = sm.evaluate_samples(samples, windows, threshold=0.5)
    apd0 = 0.5 * np.sqrt(F)
    assert np.isclose(out["apd"], apd0 / 3)
    assert np.isclose(out["ade"], (0.2 + 0.6 + 0.0) / 3)
    assert np.isclose(out["fde"], (0.2 + 0.6 + 0.0) / 3)
    # windows 0 and 1 each judged against both futures 0.2 and 0.6: mean 0.4 each
    assert np.isclose(out["mmade"], (0.4 + 0.4 + 0.0) / 3)
    assert np.isclose(out["mmfde"], (0.4 + 0.4 + 0.0) / 3)
    assert out["windows"] == 3 and out["samples"] == 2
    assert np.isclose(out["multimodal_futures"], 5 / 3)


def test_shapes_are_checked():
    with pytest.raises(ValueError, match="last dimension"):
        sm.apd(np.zeros((2, F, 10)))
    with pytest.raises(ValueError, match="do not match"):
        sm.ade(np.zeros((2, F, D)), np.zeros((F + 1, D)))


# --- zero-velocity baseline -------------------------------------------------------------------


def test_zero_velocity_baseline():
    rng = np.random.default_rng(0)
    windows = rng.normal(size=(3, 5 + F, D))
    base = sm.zero_velocity_baseline(windows[:, :5], F)
    assert base.shape == (3, 1, F, D)
    assert np.allclose(base[:, 0, :, :42], windows[:, None, 4, :42])
    assert np.all(base[..., 42:] == 0.0)
    # a future that moves away by a constant 0.3 m from the last history pose
    still = np.zeros((2, 5 + F, D))
    still[:, 5:, 7] = 0.3
    still[1, :, 0] = 9.0  # far apart: each window is its own multimodal ground truth
    out = sm.zero_velocity_metrics(still, future=F)
    assert out["apd"] == 0.0 and out["samples"] == 1
    assert np.isclose(out["ade"], 0.3) and np.isclose(out["fde"], 0.3)
    assert np.isclose(out["mmade"], 0.3)


# --- table ------------------------------------------------------------------------------------


def _result(source, method, seed, value, windows=40):
    return {"source": source, "method": method, "seed": seed, "windows": windows,
            **{m: value for m in sm.METRIC_NAMES}}  # fmt: skip


def test_table_mean_and_std_over_seeds():
    results = [
        _result("physfit", "dlow", 0, 0.5),
        _result("gt", "cvae", 0, 0.7),
        *(_result("gt", "dlow", s, v) for s, v in enumerate((0.1, 0.2, 0.3))),
        _result("kinfit", "dlow", 0, 0.4),
        _result("", "zero_velocity", 0, 0.9),
    ]
    tsv, md = synthesis_table(results, dataset="cmu", samples=10)
    order = list(zip(tsv["source"], tsv["method"], strict=True))
    assert order == [("", "zero_velocity"), ("gt", "dlow"), ("gt", "cvae"),
                     ("kinfit", "dlow"), ("physfit", "dlow")]  # fmt: skip
    gt = tsv.iloc[1]
    assert gt["seeds"] == 3 and gt["seed_list"] == "0,1,2"
    assert np.isclose(gt["ade"], 0.2) and np.isclose(gt["ade_std"], 0.1)  # sample std
    assert np.isnan(tsv.iloc[3]["ade_std"])
    assert "0.200 ± 0.100" in md and "| 0.400 |" in md
    assert "40 windows" in md and "25 history + 100 future" in md and "50 fps" in md
    assert "`val`" in md and "cmu" in md and "10 samples" in md
    header = next(line for line in md.splitlines() if line.startswith("| training data"))
    assert header.split("|")[5:10] == [" APD ", " ADE ", " FDE ", " MMADE ", " MMFDE "]


def test_table_refuses_mixed_window_counts():
    with pytest.raises(ValueError, match="different numbers of windows"):
        summarize_seeds([_result("gt", "dlow", 0, 0.1, 40), _result("gt", "dlow", 1, 0.1, 41)])
    with pytest.raises(ValueError, match="seed appears twice"):
        summarize_seeds([_result("gt", "dlow", 0, 0.1), _result("gt", "dlow", 0, 0.2)])


# --- plot -------------------------------------------------------------------------------------


def test_sampled_futures_plot(tmp_path):
    rng = np.random.default_rng(1)
    windows = rng.normal(size=(2, 25 + 100, D))
    samples = rng.normal(size=(2, 3, 100, D))
    fig = sampled_futures_figure(
        windows[:, :25], samples, windows[:, 25:], window_titles=["val 0: a", "val 7: b"]
    )
    axes = fig.get_axes()
    assert len(axes) == 2 * 2 * 4  # windows x (forward, up) x joints
    assert all("(m)" in ax.get_ylabel() for ax in axes if ax.get_ylabel())
    assert [t.get_text() for t in fig.legends[0].get_texts()][:2] == [
        "history (ground truth)",
        "future (ground truth)",
    ]
    path = plot_sampled_futures(windows[0, :25], samples[0], windows[0, 25:], tmp_path / "f.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert pick_windows(43, 3).tolist() == [0, 21, 42] and pick_windows(2, 3).tolist() == [0, 1]
    with pytest.raises(ValueError, match="not in the synthesis pose"):
        sampled_futures_figure(windows[0, :25], samples[0], windows[0, 25:], joints=["pelvis"])

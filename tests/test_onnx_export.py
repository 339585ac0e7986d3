"""ONNX export of the DLow models, onnxruntime sampling and scripts/synthesize.py."""

from __future__ import annotations

import os
import subprocess
import sys

import h5py
import numpy as np
import pytest
import torch

pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")

from conftest import REPO

from physmotion.errors import InputError
from physmotion.synthesis import train as tr
from physmotion.synthesis.models import CVAE, DLowSampler
from physmotion.synthesis.onnx_export import (
    export_decoder_onnx,
    export_dlow_onnx,
    onnx_torch_difference,
)
from physmotion.synthesis.runtime import OnnxDLow

torch.set_num_threads(1)

H, F, D, NZ, NK = 5, 12, 6, 4, 3


@pytest.fixture(scope="module")
def models():
    torch.manual_seed(0)
    cvae = CVAE(D, D, nz=NZ, horizon=F, nh_rnn=8, nh_mlp=(8,)).eval()
    sampler = DLowSampler(D, nz=NZ, nk=NK, nh_rnn=8, nh_mlp=(16,)).eval()
    return cvae, sampler


@pytest.fixture(scope="module")
def dlow_onnx(models, tmp_path_factory):
    path = tmp_path_factory.mktemp("onnx") / "dlow.onnx"
    export_dlow_onnx(*models, path, history_frames=H)
    return path


def _windows(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(0.0, 0.3, (n, H + F, D)).astype(np.float32)


def test_dlow_graph_matches_torch_for_any_batch(models, dlow_onnx):
    model = OnnxDLow(dlow_onnx)
    assert (model.history, model.future, model.features, model.nk, model.nz) == (H, F, D, NK, NZ)
    for n in (1, 5):  # the batch axis is dynamic (exported with a batch of 2)
        history = _windows(n, seed=n)[:, :H]
        onnx_out = model.sample(history, seed=11)
        assert onnx_out.shape == (n, NK, F, D)
        torch_out = tr.sample_dlow(*models, history, seed=11)
        np.testing.assert_allclose(onnx_out, torch_out, atol=1e-4)
    assert onnx_torch_difference(*models, dlow_onnx, _windows(3)[:, :H], seed=2) < 1e-4


def test_decoder_graph_matches_torch(models, tmp_path):
    import onnxruntime as ort

    cvae, _ = models
    path = export_decoder_onnx(cvae, tmp_path / "decoder.onnx", history_frames=H)
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    history = _windows(4)[:, :H]
    z = np.random.default_rng(1).standard_normal((4, NZ)).astype(np.float32)
    out = session.run(["future"], {"history": history, "z": z})[0]
    with torch.no_grad():
        ref = cvae.decode(torch.from_numpy(history), torch.from_numpy(z)).numpy()
    np.testing.assert_allclose(out, ref, atol=1e-4)
    with pytest.raises(InputError, match="expected 'dlow'"):
        OnnxDLow(path)  # the decoder graph is not a DLow sampler


@pytest.mark.parametrize("output", ["offset", "residual"])
def test_dlow_graph_matches_torch_for_the_other_decoder_outputs(output, tmp_path):
    torch.manual_seed(1)
    cvae = CVAE(D, D, nz=NZ, horizon=F, nh_rnn=8, nh_mlp=(8,), output=output).eval()
    sampler = DLowSampler(D, nz=NZ, nk=NK, nh_rnn=8, nh_mlp=(16,)).eval()
    path = export_dlow_onnx(cvae, sampler, tmp_path / "dlow.onnx", history_frames=H)
    model = OnnxDLow(path)
    assert model.meta["cvae"]["output"] == output
    history = _windows(3, seed=6)[:, :H]
    np.testing.assert_allclose(
        model.sample(history, seed=4), tr.sample_dlow(cvae, sampler, history, seed=4), atol=1e-4
    )


def test_runtime_rejects_wrong_history_shape(dlow_onnx):
    with pytest.raises(InputError, match=rf"expects \(N, {H}, {D}\)"):
        OnnxDLow(dlow_onnx).sample(np.zeros((2, H + 1, D), np.float32), seed=0)


def _write_windows(path, windows, history_only=False):
    with h5py.File(path, "w") as f:
        ds = f.create_dataset("windows", data=windows[:, :H] if history_only else windows)
        ds.attrs["history"] = H
        if not history_only:
            ds.attrs["future"] = F
        ds.attrs["units"] = "m"


def _synthesize(*args):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run(
        [sys.executable, str(REPO / "scripts" / "synthesize.py"), *map(str, args)],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )


def test_synthesize_script(models, dlow_onnx, tmp_path):
    windows = _windows(6, seed=4)
    _write_windows(tmp_path / "windows.h5", windows)
    out = tmp_path / "samples.npz"
    run = _synthesize(
        "--model", dlow_onnx, "--windows", tmp_path / "windows.h5", "--index", 3, 1,
        "--seed", 7, "--samples-out", out,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    with np.load(out) as got:
        assert got["samples"].shape == (2, NK, F, D)
        np.testing.assert_array_equal(got["index"], [3, 1])
        np.testing.assert_array_equal(got["future"], windows[[3, 1], H:])
        torch_samples = tr.sample_dlow(*models, windows[[3, 1], :H], seed=7)
        np.testing.assert_allclose(got["samples"], torch_samples, atol=1e-4)

    _write_windows(tmp_path / "histories.h5", windows, history_only=True)
    out_h5 = tmp_path / "samples.h5"
    run = _synthesize(
        "--model", dlow_onnx, "--windows", tmp_path / "histories.h5", "--history-only",
        "--samples-out", out_h5,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    with h5py.File(out_h5, "r") as f:
        assert f["samples"].shape == (6, NK, F, D) and "future" not in f
        assert f["samples"].attrs["units"] == "m"


def test_synthesize_script_reads_the_dataset_artifact_layout(dlow_onnx, tmp_path):
    # as physmotion.synthesis.windows.build_dataset: train/ and val/ groups, root attributes
    windows = _windows(3, seed=5)
    with h5py.File(tmp_path / "dataset.h5", "w") as f:
        f.attrs["history"], f.attrs["future"] = H, F
        f.create_dataset("train/windows", data=_windows(2))
        f.create_dataset("val/windows", data=windows)
    out = tmp_path / "samples.npz"
    run = _synthesize(
        "--model", dlow_onnx, "--windows", tmp_path / "dataset.h5", "--samples-out", out
    )
    assert run.returncode == 0, run.stderr
    with np.load(out) as got:
        np.testing.assert_array_equal(got["future"], windows[:, H:])  # val/windows by default


def test_synthesize_script_errors_name_file_and_field(dlow_onnx, tmp_path):
    windows_path = tmp_path / "windows.h5"
    _write_windows(windows_path, _windows(2))
    out = tmp_path / "s.npz"
    common = ("--model", dlow_onnx, "--samples-out", out)
    run = _synthesize(*common, "--windows", windows_path, "--index", 5)
    assert run.returncode == 2 and "--index 5" in run.stderr and "windows.h5" in run.stderr
    run = _synthesize(*common, "--windows", windows_path, "--dataset", "clips")
    assert run.returncode == 2 and "no dataset 'clips'" in run.stderr
    run = _synthesize(*common, "--windows", windows_path, "--history-only")
    assert run.returncode == 2 and "shape (2, 17, 6)" in run.stderr
    with h5py.File(tmp_path / "no_attrs.h5", "w") as f:
        f.create_dataset("windows", data=_windows(2))
    run = _synthesize(*common, "--windows", tmp_path / "no_attrs.h5")
    assert run.returncode == 2 and "attribute 'history'" in run.stderr
    wide = np.zeros((2, H + F, D + 1), np.float32)
    _write_windows(tmp_path / "wide.h5", wide)
    run = _synthesize(*common, "--windows", tmp_path / "wide.h5")
    assert run.returncode == 2 and f"takes {H} of {D}" in run.stderr
    run = _synthesize("--model", dlow_onnx, "--windows", windows_path, "--samples-out", "s.csv")
    assert run.returncode == 2 and "unknown suffix '.csv'" in run.stderr
    assert not out.exists()  # nothing written on failure

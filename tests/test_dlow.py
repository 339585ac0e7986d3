"""DLow models, losses, training with checkpoint/resume, sampling and save/load."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
import torch
from torch.distributions import Normal, kl_divergence

from physmotion.errors import InputError
from physmotion.synthesis import settings
from physmotion.synthesis import train as tr
from physmotion.synthesis.models import (
    CVAE,
    DLowSampler,
    best_of_k_loss,
    cvae_loss,
    diversity_loss,
    dlow_loss,
    kl_to_standard_normal,
    sampler_kl,
)

torch.set_num_threads(1)

H, F, D = 5, 10, 6
TINY = dataclasses.replace(
    settings.default_schedule(),
    history=H,
    future=F,
    device="cpu",
    nz=8,
    nh_rnn=16,
    vae_nh_mlp=(32,),
    vae_epochs=5,
    vae_epochs_fix=2,
    vae_lr=1e-2,
    vae_batch_size=8,
    vae_samples_per_epoch=40,
    lambda_v=10.0,
    nk=3,
    dlow_nh_mlp=(32,),
    dlow_epochs=3,
    dlow_epochs_fix=1,
    dlow_batch_size=8,
    dlow_samples_per_epoch=16,
)


def sinusoid_windows(n: int = 40, seed: int = 0) -> np.ndarray:
    """``(n, H + F, D)`` smooth windows: sinusoids of random frequency, phase and amplitude."""
    rng = np.random.default_rng(seed)
    t = np.arange(H + F) / 50.0
    freq = rng.uniform(0.5, 2.0, (n, 1, D))
    phase = rng.uniform(0.0, 2 * np.pi, (n, 1, D))
    amp = rng.uniform(0.1, 0.5, (n, 1, D))
    return (amp * np.sin(2 * np.pi * freq * t[None, :, None] + phase)).astype(np.float32)


def tiny_models(seed: int = 0) -> tuple[CVAE, DLowSampler]:
    torch.manual_seed(seed)
    cvae = CVAE(D, D, nz=4, horizon=F, nh_rnn=8, nh_mlp=(8,)).eval()
    sampler = DLowSampler(D, nz=4, nk=3, nh_rnn=8, nh_mlp=(8,)).eval()
    return cvae, sampler


# --- models -----------------------------------------------------------------------------


def test_shapes():
    cvae, sampler = tiny_models()
    x, y = torch.randn(7, H, D), torch.randn(7, F, D)
    mu, logvar = cvae.encode(x, y)
    assert mu.shape == logvar.shape == (7, 4)
    assert cvae.decode(x, mu).shape == (7, F, D)
    assert cvae.sample(x).shape == (7, F, D)
    y_rec, mu2, _ = cvae(x, y)
    assert y_rec.shape == (7, F, D) and torch.equal(mu2, mu)  # eval mode: z = mu
    eps = torch.randn(7, 4)
    z, a, b = sampler(x, eps)
    assert z.shape == a.shape == b.shape == (7, 3, 4)
    torch.testing.assert_close(z, a * eps[:, None] + b)  # one shared eps, nk affine maps
    assert cvae.decode_many(x, z).shape == (7, 3, F, D)


def test_decode_many_matches_one_decode_per_sample():
    cvae, sampler = tiny_models()
    x = torch.randn(4, H, D)
    z = sampler(x, torch.randn(4, 4))[0]
    many = cvae.decode_many(x, z)
    for k in range(3):
        torch.testing.assert_close(many[:, k], cvae.decode(x, z[:, k]))


def test_decoder_starts_from_the_last_history_frame():
    torch.manual_seed(0)
    x = torch.randn(3, H, D)
    last = x[:, -1:].expand(-1, F, -1)
    expected = {"absolute": torch.zeros(3, F, D), "residual": last, "offset": last}
    for output in settings.DECODER_OUTPUTS:
        cvae = CVAE(D, D, nz=4, horizon=F, nh_rnn=8, nh_mlp=(8,), output=output)
        with torch.no_grad():  # a zero output layer: the frame itself (0) or no change
            cvae.d_out.weight.zero_()
            cvae.d_out.bias.zero_()
        torch.testing.assert_close(cvae.decode(x, torch.randn(3, 4)), expected[output])


def test_offset_decoder_adds_each_output_to_the_last_history_frame_without_accumulating():
    torch.manual_seed(0)
    x = torch.randn(3, H, D)
    bias = torch.linspace(-0.5, 0.5, D)
    steps = torch.arange(1, F + 1, dtype=torch.float32)[None, :, None]
    for output, expected in (
        ("offset", x[:, -1:] + bias),  # y_t = x_H + out_t, the same offset every frame
        ("residual", x[:, -1:] + steps * bias),  # y_t = y_(t-1) + out_t accumulates
        ("absolute", bias.expand(3, F, D)),  # y_t = out_t
    ):
        cvae = CVAE(D, D, nz=4, horizon=F, nh_rnn=8, nh_mlp=(8,), output=output)
        with torch.no_grad():  # a constant network output: the bias
            cvae.d_out.weight.zero_()
            cvae.d_out.bias.copy_(bias)
        torch.testing.assert_close(cvae.decode(x, torch.randn(3, 4)), expected.expand(3, F, D))


def test_decoder_output_and_the_older_residual_switch():
    assert CVAE(D, D).output == "absolute"  # DLow's decoder
    assert CVAE(D, D, residual=False).output == "absolute"
    assert CVAE(D, D, residual=True).output == "residual" and CVAE(D, D, residual=True).residual
    assert CVAE(D, D, residual=True, output="residual").output == "residual"
    offset = CVAE(D, D, output="offset")
    assert not offset.residual and offset.constructor_args["output"] == "offset"
    assert CVAE(**offset.constructor_args).output == "offset"
    with pytest.raises(ValueError, match="contradicts"):
        CVAE(D, D, residual=True, output="offset")
    with pytest.raises(ValueError, match="output"):
        CVAE(D, D, output="delta")


def test_cvae_needs_equal_history_and_future_features():
    with pytest.raises(ValueError, match="nx"):
        CVAE(6, 5)


# --- losses -----------------------------------------------------------------------------


def test_kl_zero_at_the_prior_and_closed_form_elsewhere():
    zeros = torch.zeros(3, 5)
    assert kl_to_standard_normal(zeros, zeros).item() == 0.0
    g = torch.Generator().manual_seed(1)
    mu, logvar = torch.randn(3, 5, generator=g), torch.randn(3, 5, generator=g)
    sigma2 = np.exp(logvar.numpy().astype(np.float64))
    closed = 0.5 * np.sum(mu.numpy() ** 2 + sigma2 - 1.0 - np.log(sigma2))
    assert kl_to_standard_normal(mu, logvar).item() == pytest.approx(closed, rel=1e-5)
    assert closed > 0


def test_sampler_kl_against_torch_distributions():
    ones, zeros = torch.ones(2, 3, 4), torch.zeros(2, 3, 4)
    assert sampler_kl(ones, zeros).item() == pytest.approx(0.0, abs=1e-7)
    g = torch.Generator().manual_seed(2)
    a, b = torch.randn(2, 3, 4, generator=g), torch.randn(2, 3, 4, generator=g)
    ref = kl_divergence(Normal(b, a.abs()), Normal(0.0, 1.0)).sum() / 6  # per map
    assert sampler_kl(a, b).item() == pytest.approx(ref.item(), rel=1e-5)
    assert sampler_kl(a, b).item() > 0


def test_cvae_loss_terms_by_hand():
    x = torch.zeros(2, 3, 1)
    y = torch.zeros(2, 2, 1)
    y_rec = torch.tensor([[[1.0], [2.0]], [[0.0], [1.0]]])
    mu, logvar = torch.zeros(2, 1), torch.zeros(2, 1)
    terms = cvae_loss(x, y, y_rec, mu, logvar, lambda_v=10.0, beta=0.5)
    assert terms["mse"].item() == pytest.approx((1 + 4 + 0 + 1) / 2)
    assert terms["mse_v"].item() == pytest.approx((1 + 0) / 2)  # first frames vs x[:, -1]
    assert terms["kld"].item() == 0.0
    assert terms["total"].item() == pytest.approx(3.0 + 10.0 * 0.5)


def test_diversity_loss_by_hand():
    # one history, three 1-frame 1-feature samples at 0, 1, 3: squared distances 1, 9, 4
    samples = torch.tensor([0.0, 1.0, 3.0]).view(1, 3, 1, 1)
    expected = (math.exp(-1 / 2) + math.exp(-9 / 2) + math.exp(-4 / 2)) / 3
    assert diversity_loss(samples, d_scale=2.0).item() == pytest.approx(expected, rel=1e-6)
    # two samples of two frames x two features: ||Y1 - Y2||^2 = 4 * 0.5^2 = 1
    two = torch.stack([torch.zeros(2, 2), torch.full((2, 2), 0.5)])[None]
    assert diversity_loss(two, d_scale=4.0).item() == pytest.approx(math.exp(-0.25), rel=1e-6)
    # the loss falls as the samples spread
    assert diversity_loss(2 * samples, 2.0) < diversity_loss(samples, 2.0)


def test_best_of_k_picks_the_closest_sample():
    y = torch.zeros(2, 3, 2)
    samples = torch.stack(
        [
            torch.stack([torch.full((3, 2), 2.0), torch.full((3, 2), 0.5), -torch.ones(3, 2)]),
            torch.stack([torch.full((3, 2), 0.1), torch.full((3, 2), 3.0), torch.ones(3, 2)]),
        ]
    )
    expected = (6 * 0.5**2 + 6 * 0.1**2) / 2  # per history: the sample nearest zero
    assert best_of_k_loss(samples, y).item() == pytest.approx(expected, rel=1e-6)


def test_dlow_loss_weights_its_terms():
    g = torch.Generator().manual_seed(3)
    samples, y = torch.randn(2, 3, 4, 2, generator=g), torch.randn(2, 4, 2, generator=g)
    a, b = torch.randn(2, 3, 5, generator=g), torch.randn(2, 3, 5, generator=g)
    t = dlow_loss(samples, y, a, b, d_scale=10.0, lambda_kl=0.5, lambda_j=3.0, lambda_recon=2.0)
    expected = 0.5 * t["kld"] + 3.0 * t["diversity"] + 2.0 * t["recon"]
    assert t["total"].item() == pytest.approx(expected.item(), rel=1e-6)


# --- config -----------------------------------------------------------------------------


def test_schedules_and_config_validation():
    paper = settings.paper_schedule()
    assert (paper.vae_epochs, paper.vae_epochs_fix, paper.vae_lr) == (500, 100, 1e-3)
    assert (paper.lambda_v, paper.beta, paper.nk, paper.d_scale) == (1000.0, 0.1, 10, 100.0)
    assert (paper.lambda_j, paper.lambda_recon, paper.dlow_lr) == (25.0, 2.0, 1e-4)
    assert settings.resolve_train_config({}) == settings.default_schedule()
    overrides = {"schedule": "paper", "vae_epochs": 7, "vae_epochs_fix": 2, "vae_nh_mlp": [3, 2]}
    cfg = settings.resolve_train_config(overrides)
    assert (cfg.vae_epochs, cfg.vae_nh_mlp, cfg.dlow_epochs) == (7, (3, 2), 500)
    with pytest.raises(InputError, match=r"dlow_train\.vae_epochs_fix"):  # 100 > 7 epochs
        settings.resolve_train_config({"schedule": "paper", "vae_epochs": 7})
    with pytest.raises(InputError, match=r"unknown config key\(s\) vae_epoch\b"):
        settings.resolve_train_config({"vae_epoch": 3})
    with pytest.raises(InputError, match=r"dlow_train\.vae_lr"):
        settings.resolve_train_config({"vae_lr": "fast"})
    with pytest.raises(InputError, match=r"dlow_train\.device"):
        settings.resolve_train_config({"device": "tpu"})
    with pytest.raises(InputError, match="schedule"):
        settings.resolve_train_config({"schedule": "long"})


def test_decoder_output_config_and_the_older_residual_key(tmp_path):
    assert settings.default_schedule().cvae_output == "absolute"
    for given, output in (
        ({"decoder_output": "offset"}, "offset"),
        ({"residual": True}, "residual"),  # the older key
        ({"residual": True, "decoder_output": "residual"}, "residual"),
        ({"residual": False, "decoder_output": "offset"}, "offset"),
    ):
        assert settings.resolve_train_config(given).cvae_output == output
    with pytest.raises(InputError, match=r"dlow_train\.decoder_output"):
        settings.resolve_train_config({"decoder_output": "delta"})
    with pytest.raises(InputError, match=r"dlow_train\.residual.*contradicts"):
        settings.resolve_train_config({"residual": True, "decoder_output": "offset"})
    windows = sinusoid_windows(8)
    cfg = dataclasses.replace(TINY, decoder_output="offset")
    run = tr.train_cvae(windows, cfg, tmp_path, seed=0, progress=False, stop_after=1)
    assert run["model"].output == "offset"


def test_the_workflow_section_sets_window_lengths_and_samples_once():
    section = {"history": 10, "future": 20, "samples": 4, "train": {"vae_epochs": 8}}
    cfg = settings.workflow_train_config(section)
    assert (cfg.history, cfg.future, cfg.nk, cfg.vae_epochs) == (10, 20, 4, 8)
    assert settings.workflow_train_config({}) == settings.default_schedule()
    for key, outer in (("history", "history"), ("future", "future"), ("nk", "samples")):
        with pytest.raises(InputError, match=rf"synthesis\.train\.{key}: set synthesis\.{outer}"):
            settings.workflow_train_config({"train": {key: 5}})
    with pytest.raises(InputError, match=r"synthesis\.train: unknown config key\(s\) vae_epoch\b"):
        settings.workflow_train_config({"train": {"vae_epoch": 3}})


def test_lr_factor_is_dlows_rule():
    assert [tr.lr_factor(e, 10, 4) for e in (0, 4)] == [1.0, 1.0]
    assert tr.lr_factor(5, 10, 4) == pytest.approx(1 - 1 / 7)
    assert tr.lr_factor(9, 10, 4) == pytest.approx(2 / 7)  # the last epoch


def test_epoch_batches_draw_every_window_equally():
    idx = tr.epoch_batches(10, 45, 5, np.random.default_rng(0))
    assert idx.shape == (9, 5)
    counts = np.bincount(idx.ravel(), minlength=10)
    assert counts.max() - counts.min() <= 1  # whole permutations, end to end
    assert np.array_equal(idx, tr.epoch_batches(10, 45, 5, np.random.default_rng(0)))


def test_bad_windows_are_rejected():
    with pytest.raises(InputError, match=r"expected \(N >= 1, 15, D\)"):
        tr.check_windows(np.zeros((4, 12, D), np.float32), TINY)
    bad = sinusoid_windows(2)
    bad[0, 0, 0] = np.nan
    with pytest.raises(InputError, match="NaN"):
        tr.check_windows(bad, TINY)


# --- training ---------------------------------------------------------------------------


def test_tiny_training_lowers_both_losses(tmp_path):
    windows = sinusoid_windows()
    cvae_run = tr.train_cvae(windows, TINY, tmp_path, seed=0, progress=False)
    totals = [h["total"] for h in cvae_run["history"]]
    assert len(totals) == 5 and cvae_run["finished"]
    assert totals[-1] < 0.7 * totals[0]
    assert [h["lr"] for h in cvae_run["history"]][:3] == [1e-2] * 3  # fixed, then decaying
    dlow_run = tr.train_dlow(cvae_run["model"], windows, TINY, tmp_path, seed=0, progress=False)
    dlow_totals = [h["total"] for h in dlow_run["history"]]
    assert dlow_totals[-1] < dlow_totals[0]
    assert (tmp_path / "cvae_checkpoint.pt").exists()
    assert (tmp_path / "dlow_checkpoint.pt").exists()


def _state(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in model.state_dict().items()}


def test_resume_continues_the_same_loss_curve(tmp_path):
    windows = sinusoid_windows(24)
    cfg = dataclasses.replace(TINY, vae_epochs=3, vae_epochs_fix=1, dlow_epochs=3)
    whole = tr.train_cvae(windows, cfg, tmp_path / "a", seed=5, progress=False)
    cvae_state = _state(whole["model"])
    cut = tr.train_cvae(windows, cfg, tmp_path / "b", seed=5, progress=False, stop_after=2)
    assert cut["epochs"] == 2 and not cut["finished"]
    resumed = tr.train_cvae(windows, cfg, tmp_path / "b", seed=5, progress=False)
    assert resumed["resumed_from"] == 2 and resumed["finished"]
    assert len(resumed["history"]) == 3
    for h_whole, h_resumed in zip(whole["history"], resumed["history"], strict=True):
        assert h_whole == pytest.approx(h_resumed, rel=1e-6)
    for k, v in _state(resumed["model"]).items():
        torch.testing.assert_close(v, cvae_state[k])

    cvae = whole["model"]
    d_whole = tr.train_dlow(cvae, windows, cfg, tmp_path / "a", seed=5, progress=False)
    tr.train_dlow(cvae, windows, cfg, tmp_path / "b", seed=5, progress=False, stop_after=1)
    d_resumed = tr.train_dlow(cvae, windows, cfg, tmp_path / "b", seed=5, progress=False)
    assert d_resumed["resumed_from"] == 1
    for h_whole, h_resumed in zip(d_whole["history"], d_resumed["history"], strict=True):
        assert h_whole == pytest.approx(h_resumed, rel=1e-6)
    for k, v in _state(cvae).items():  # the cVAE stayed frozen
        torch.testing.assert_close(v, cvae_state[k])
    assert all(p.requires_grad for p in cvae.parameters())


def test_a_checkpoint_of_other_settings_is_not_resumed(tmp_path):
    windows = sinusoid_windows(16)
    cfg = dataclasses.replace(TINY, vae_epochs=2, vae_epochs_fix=1)
    tr.train_cvae(windows, cfg, tmp_path, seed=0, progress=False, stop_after=1)
    other_seed = tr.train_cvae(windows, cfg, tmp_path, seed=1, progress=False)
    assert other_seed["resumed_from"] == 0 and other_seed["epochs"] == 2
    other_data = tr.train_cvae(windows[:8], cfg, tmp_path, seed=1, progress=False)
    assert other_data["resumed_from"] == 0
    again = tr.train_cvae(windows[:8], cfg, tmp_path, seed=1, progress=False)
    assert again["resumed_from"] == 2 and again["history"] == other_data["history"]
    (tmp_path / "cvae_checkpoint.pt").write_bytes(b"truncated")
    fresh = tr.train_cvae(windows[:8], cfg, tmp_path, seed=1, progress=False)
    assert fresh["resumed_from"] == 0 and fresh["history"] == other_data["history"]


# --- sampling, save and load ------------------------------------------------------------


def test_sampling_is_seeded_and_uses_the_first_maps():
    cvae, sampler = tiny_models()
    history = sinusoid_windows(5)[:, :H]
    a = tr.sample_dlow(cvae, sampler, history, seed=3)
    assert a.shape == (5, 3, F, D) and a.dtype == np.float32
    np.testing.assert_allclose(
        a, tr.sample_dlow(cvae, sampler, history, seed=3, batch=2), atol=1e-6
    )
    assert not np.allclose(a, tr.sample_dlow(cvae, sampler, history, seed=4))
    np.testing.assert_allclose(tr.sample_dlow(cvae, sampler, history, nk=2, seed=3), a[:, :2])
    with pytest.raises(InputError, match="nk 4"):
        tr.sample_dlow(cvae, sampler, history, nk=4, seed=3)
    r = tr.sample_cvae_random(cvae, history, nk=6, seed=3)
    assert r.shape == (5, 6, F, D)
    assert np.array_equal(r, tr.sample_cvae_random(cvae, history, nk=6, seed=3))
    assert np.ptp(r, axis=1).max() > 0  # independent latents give different futures


def test_save_load_round_trip(tmp_path):
    cvae, sampler = tiny_models(seed=7)
    path = tmp_path / "models.pt"
    tr.save_models(path, cvae, sampler, {"source": "gt", "epochs": 3})
    loaded = tr.load_models(path)
    assert loaded.meta == {"epochs": 3, "source": "gt"}
    history = sinusoid_windows(4)[:, :H]
    np.testing.assert_array_equal(
        tr.sample_dlow(loaded.cvae, loaded.sampler, history, seed=1),
        tr.sample_dlow(cvae, sampler, history, seed=1),
    )
    tr.save_models(tmp_path / "cvae_only.pt", cvae, None)
    assert tr.load_models(tmp_path / "cvae_only.pt").sampler is None
    (tmp_path / "junk.pt").write_bytes(b"not a model")
    with pytest.raises(InputError, match=r"junk\.pt"):
        tr.load_models(tmp_path / "junk.pt")
    with pytest.raises(InputError, match="not found"):
        tr.load_models(tmp_path / "missing.pt")


def test_models_saved_with_the_older_residual_argument_still_load(tmp_path):
    for residual, output in ((False, "absolute"), (True, "residual")):
        torch.manual_seed(3)
        cvae = CVAE(D, D, nz=4, horizon=F, nh_rnn=8, nh_mlp=(8,), output=output).eval()
        path = tmp_path / f"old_{residual}.pt"
        tr.save_models(path, cvae, None)
        state = torch.load(path, weights_only=True)  # rewrite the args as older files have them
        args = json.loads(state["cvae"]["args"])
        del args["output"]
        state["cvae"]["args"] = json.dumps({**args, "residual": residual})
        torch.save(state, path)
        loaded = tr.load_models(path).cvae
        assert loaded.output == output
        history = torch.as_tensor(sinusoid_windows(2)[:, :H])
        z = torch.randn(2, 4)
        with torch.no_grad():
            torch.testing.assert_close(loaded.decode(history, z), cvae.decode(history, z))

"""Measured references: two halves, the unbiased MSE, the noise-floor mark, resumable
reference renders (docs/evaluation.md)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from shiftstack.core import metrics
from shiftstack.evaluation.config import EvalConfig, load_config
from shiftstack.evaluation.runner import mean_ratio, reference_too_noisy, unbiased_mse


def test_the_unbiased_mse_removes_the_references_noise():
    rng = np.random.default_rng(0)
    truth = rng.random((200, 200, 3))
    test = truth + 0.05 * rng.standard_normal(truth.shape)
    r1 = truth + 0.2 * rng.standard_normal(truth.shape)
    r2 = truth + 0.2 * rng.standard_normal(truth.shape)
    true = float(((test - truth) ** 2).mean())  # 0.0025
    naive = float(((test - (r1 + r2) / 2) ** 2).mean())  # + 0.02 of reference noise
    got = unbiased_mse(test, r1, r2)
    assert abs(got - true) < 0.1 * true < naive - true
    # With one reference twice it is the plain MSE; a weight multiplies each term.
    assert unbiased_mse(test, r1, r1) == pytest.approx(float(((test - r1) ** 2).mean()))
    w = np.full(truth.shape, 2.0)
    assert unbiased_mse(test, r1, r2, w) == pytest.approx(2 * got)


def test_mean_radiance_ratio():
    ref = np.full((4, 4, 3), 0.5)
    assert mean_ratio(ref * 0.98, ref) == pytest.approx(0.98)
    assert np.isnan(mean_ratio(ref, 0 * ref))


def test_the_noisy_reference_mark():
    assert reference_too_noisy(0.011, 0.1) and not reference_too_noisy(0.009, 0.1)
    assert not reference_too_noisy(0.5, float("nan"))


def test_the_production_preset(monkeypatch):
    from shiftstack.evaluation import config

    monkeypatch.setattr(config, "cuda_devices", lambda: (0, "no NVIDIA driver"))
    cfg = load_config("production")
    assert (cfg.width, cfg.budgets, cfg.frames) == (640, [16, 64, 256], [16, 4])
    assert cfg.reference_halves and cfg.reference_spp == 2048
    # Where Mitsuba renders on a CUDA GPU, production-size means 1280 px.
    monkeypatch.setattr(config, "cuda_devices", lambda: (1, "1 CUDA device"))
    assert load_config("production").width == 1280
    assert load_config("full").width == 256
    with pytest.raises(ValueError, match="two equal halves"):
        EvalConfig(reference_spp=1025, reference_halves=True).validate()


@pytest.fixture(scope="module")
def halves_study(tmp_path_factory):
    pytest.importorskip("mitsuba")
    from shiftstack.evaluation.runner import run_eval

    out = tmp_path_factory.mktemp("eval-halves")
    cfg = EvalConfig(name="halves", width=16, budgets=[4], frames=[2], reference_spp=8,
                     methods=["average", "adaptive"], crop=8, folder_scenes=False,
                     reference_halves=True)
    return out, run_eval(["cornell"], out, cfg, progress=False, log=lambda m: None)


@pytest.mark.render
def test_a_study_with_halves_measures_its_references(halves_study):
    import shiftstack
    from shiftstack.io.exr import read_rgb

    out, res = halves_study
    cache = out / "cache" / "cornell" / "w16-box"
    h1, h2 = (read_rgb(cache / f"reference_K2_hammersley_4spp_half{i}.exr") for i in (1, 2))
    assert not np.array_equal(h1, h2)  # independent seeds
    (ref,) = res["references"]
    assert ref["halves"] == 2 and ref["spp"] == 8
    assert ref["relmse_halves"] == pytest.approx(metrics.relmse(h1, h2))
    assert set(ref["seconds_render"]) == {"half1", "half2"}
    assert all(v > 0 for v in ref["seconds_render"].values())
    # The average's relMSE is the unbiased one, against the two halves.
    stack = shiftstack.load_stack(cache / "K2_N4_hammersley")
    avg = stack.average()
    mean = (h1.astype(np.float64) + h2) / 2
    want = unbiased_mse(avg, h1.astype(np.float64), h2.astype(np.float64),
                        1.0 / (mean.astype(np.float32).astype(np.float64) ** 2 + 1e-2))
    (row,) = [r for r in res["rows"] if r["method"] == "average"]
    assert row["relmse"] == pytest.approx(want, rel=1e-6)
    # 8 spp at 16 px: far too noisy a reference, and every table says so.
    assert ref["too_noisy"] and row["reference_too_noisy"]
    md = (out / "results.md").read_text()
    assert "## References and time" in md and "(reference too noisy)" in md
    assert "**too noisy**" in md
    assert row["mean_ratio"] == pytest.approx(float(avg.mean(dtype=np.float64) / mean.mean()),
                                              rel=1e-6)
    assert "| mean / reference |" in md
    assert json.loads((out / "results.json").read_text())["references"][0]["too_noisy"]


@pytest.mark.render
def test_a_killed_reference_resumes_from_its_finished_passes(tmp_path, monkeypatch):
    from shiftstack.io.exr import read_rgb
    from shiftstack.render import job, reference_timing, render_reference

    calls = []
    real = job.MitsubaRenderer.render_color

    def failing(self, offset, spp, seeds):
        calls.append(offset)
        if len(calls) == 2:
            raise KeyboardInterrupt  # as a kill would, after the first pass
        return real(self, offset, spp, seeds)

    path = tmp_path / "ref.exr"
    monkeypatch.setattr(job.MitsubaRenderer, "render_color", failing)
    with pytest.raises(KeyboardInterrupt):
        render_reference("cornell", path, frames=3, spp=6, width=12, progress=False)
    assert not path.exists() and len(list((tmp_path / "ref.exr.passes").glob("*.exr"))) == 1
    calls.clear()
    monkeypatch.setattr(job.MitsubaRenderer, "render_color",
                        lambda self, o, n, s: calls.append(o) or real(self, o, n, s))
    render_reference("cornell", path, frames=3, spp=6, width=12, progress=False)
    assert len(calls) == 2  # the two passes the kill left
    assert not (tmp_path / "ref.exr.passes").exists()
    timing = json.loads(reference_timing(path).read_text())
    assert timing["spp"] == 6 and timing["rendered"] == 2 and timing["seconds"] > 0
    fresh = tmp_path / "fresh.exr"
    render_reference("cornell", fresh, frames=3, spp=6, width=12, progress=False)
    np.testing.assert_allclose(read_rgb(path), read_rgb(fresh), rtol=1e-5, atol=1e-6)


@pytest.mark.render
def test_a_study_with_sobol_offsets(tmp_path):
    pytest.importorskip("mitsuba")
    import shiftstack
    from shiftstack.evaluation.runner import run_eval

    cfg = EvalConfig(name="sobol", width=16, budgets=[4], frames=[2], reference_spp=8,
                     methods=["average", "shift"], crop=8, folder_scenes=False,
                     offsets="sobol")
    res = run_eval(["cornell"], tmp_path, cfg, progress=False, log=lambda m: None)
    cache = tmp_path / "cache" / "cornell" / "w16-box"
    assert (cache / "reference_K2_sobol_8spp.exr").is_file()
    stack = shiftstack.load_stack(cache / "K2_N4_sobol")
    assert isinstance(stack.offsets, shiftstack.SobolOffsets)
    assert {r["method"] for r in res["rows"] if "flip" in r} >= {"average", "shift"}
    with pytest.raises(ValueError, match="hammersley or sobol"):
        EvalConfig(offsets="none").validate()

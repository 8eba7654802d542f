"""The error estimate (docs/error.md): halves, formula, calibration on a stack whose truth is
known, in memory and out of core, the CLI's --error-out and its bad input."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import shiftstack
from shiftstack import _core
from shiftstack.core.error import (
    REL_EPS,
    error_heat_map,
    halves,
    relative_error,
    tile_means,
    upper_bound,
)
from shiftstack.core.stack import SobolOffsets, hammersley, progressive
from shiftstack.io.exr import read_rgb

from conftest import synthetic_stack


def _mean_gap(offsets, split):
    a, b = (np.asarray(offsets)[list(h)].mean(0) for h in split)
    return float(np.abs(a - b).max())


def test_hammersley_halves_have_the_same_mean_offset():
    assert halves(hammersley(4)) == ((0, 3), (1, 2))
    for k in (8, 16):
        a, b = halves(hammersley(k))
        assert len(a) == len(b) == k // 2 and not set(a) & set(b)
        assert _mean_gap(hammersley(k), (a, b)) < 1e-12
    # even / odd frames of a Hammersley set lie in opposite halves of the pixel
    even_odd = (tuple(range(0, 16, 2)), tuple(range(1, 16, 2)))
    assert _mean_gap(hammersley(16), even_odd) >= 0.25


def test_odd_counts_leave_the_last_frame_out_and_large_counts_are_dealt():
    a, b = halves(progressive(5))
    assert len(a) == len(b) == 2 and 4 not in a + b
    a, b = halves(progressive(40))
    assert len(a) == len(b) == 20 and sorted(a + b) == list(range(40))
    assert _mean_gap(progressive(40), (a, b)) < 0.02


def test_per_pixel_offsets_take_the_hammersley_pattern():
    a, b = halves(SobolOffsets(3, tuple(range(8))))
    assert (a, b) == ((0, 3, 4, 7), (1, 2, 5, 6))
    a, b = halves(SobolOffsets(3, tuple(range(6))))
    assert len(a) == len(b) == 3 and sorted(a + b) == list(range(6))


def test_one_frame_cannot_be_split():
    with pytest.raises(ValueError, match="at least 2 frames"):
        halves(hammersley(1))
    with pytest.raises(ValueError, match="at least 2 frames"):
        shiftstack.denoise(synthetic_stack(k=1), error=True)


def test_progressive_prefixes_are_nets():
    """Every first 2^m offsets put one point in each elementary interval of area 2^-m."""
    for m in (2, 3, 4):
        pts = progressive(2 ** m) + 0.5
        for i in range(m + 1):
            cx, cy = 2 ** i, 2 ** (m - i)
            cells = {(int(x * cx), int(y * cy)) for x, y in pts}
            assert len(cells) == 2 ** m, (m, i)
    np.testing.assert_array_equal(progressive(16)[:4], progressive(4))


def test_the_formula():
    d = np.full((2, 2, 3), 0.5, np.float32)
    da, db = np.full_like(d, 0.6), np.full_like(d, 0.4)
    ya, yb = np.full_like(d, 0.7), np.full_like(d, 0.2)
    want = ((0.6 - 0.7) * (0.4 - 0.2) + 0.25 * 0.2 ** 2) / (0.25 + REL_EPS)
    np.testing.assert_allclose(relative_error(d, (da, db), (ya, yb)), want, rtol=1e-6)
    with pytest.raises(ValueError, match="shapes differ"):
        relative_error(d, (da, db[:1]), (ya, yb))


def test_the_result_carries_the_estimate_of_its_halves():
    st = synthetic_stack(k=8, h=20, w=22, seed=4)
    r = shiftstack.denoise(st, error=True)
    assert r.error is not None and r.error.halves == halves(st.offsets)
    parts = []
    for frames in r.error.halves:
        sub = st.subset(list(frames))
        strip = (0, st.height, 0, st.height, r.depth_scale)
        parts.append((_core.denoise(sub.color, sub.albedo, sub.normal, sub.depth,
                                    sub.offsets, strip=strip, keep_frames=False,
                                    **r.params)["hdr"],
                      sub.average()))
    want = relative_error(r.hdr, (parts[0][0], parts[1][0]), (parts[0][1], parts[1][1]))
    np.testing.assert_array_equal(r.error.relative, want)
    assert r.error.relmse == pytest.approx(float(want.astype(np.float64).mean()))
    assert shiftstack.denoise(st).error is None


def _known_truth(k, seed, sigma=0.15, h=96, w=96):
    """A smooth image with a step where the albedo steps too, plus Gaussian noise: the truth
    is known, so the true relMSE is."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    base = 0.4 + 0.25 * np.sin(x / 9.0) * np.cos(y / 7.0)
    albedo = np.where(x < w // 2, 0.8, 0.3).astype(np.float32)
    truth = (base * albedo)[..., None].repeat(3, -1).astype(np.float32)
    color = (truth[None] + rng.normal(0.0, sigma, (k, h, w, 3))).astype(np.float32)
    alb = np.broadcast_to(albedo[None, ..., None], (k, h, w, 3)).astype(np.float32)
    nrm = np.zeros((k, h, w, 3), np.float32)
    nrm[..., 2] = 1.0
    depth = np.ones((k, h, w), np.float32)
    return shiftstack.Stack(color, alb, nrm, depth, np.zeros((k, 2))), truth


@pytest.mark.parametrize("k, low, high", [(4, 1.0, 3.0), (8, 0.67, 1.5), (16, 0.67, 1.5)])
def test_the_estimate_is_calibrated_where_the_truth_is_known(k, low, high):
    """Within 1.5x from 8 frames on; with 4 (halves of 2 frames, a worse filter than the
    whole stack's) on the high side, never below the truth."""
    ratios = []
    for seed in range(3):
        st, truth = _known_truth(k, seed)
        r = shiftstack.denoise(st, error=True)
        true = float(np.mean((r.hdr.astype(np.float64) - truth) ** 2 / (truth ** 2 + REL_EPS)))
        ratios.append(r.error.relmse / true)
        # the plain average's error is far larger: the estimate is not the noise's
        avg = float(np.mean((st.average() - truth) ** 2 / (truth ** 2 + REL_EPS)))
        assert r.error.relmse < 0.5 * avg
    assert low <= float(np.mean(ratios)) <= high, ratios


def test_tiles_heat_map_and_bound():
    rel = np.zeros((10, 12, 3), np.float32)
    rel[:5] = 1e-3
    t = tile_means(rel, 5)
    assert t.shape == (2, 3)
    np.testing.assert_allclose(t[0], 1e-3, rtol=1e-6)
    np.testing.assert_array_equal(t[1], 0.0)
    heat = error_heat_map(rel, block=5)
    assert heat.shape == (10, 12, 3) and heat.dtype == np.float32
    assert heat[:5].mean() > 0.3 and heat[5:].max() == 0.0
    flat = np.full((64, 64, 3), 2e-3, np.float32)
    assert upper_bound(flat) == pytest.approx(2e-3)
    noisy = flat * np.random.default_rng(0).uniform(0, 2, flat.shape).astype(np.float32)
    assert upper_bound(noisy) > float(noisy.mean())


def test_out_of_core_estimate_is_bitwise_the_in_memory_one(tmp_path):
    st = synthetic_stack(k=8, h=70, w=20, seed=2)
    shiftstack.save_stack(st, tmp_path / "s")
    r = shiftstack.denoise(shiftstack.load_stack(tmp_path / "s"), error=True)
    from shiftstack.outofcore import denoise_stack_dir

    res = denoise_stack_dir(tmp_path / "s", error_out=tmp_path / "err.exr", tile_rows=32)
    assert res.strips > 1
    np.testing.assert_array_equal(read_rgb(tmp_path / "err.exr"), r.error.relative)
    assert res.error_relmse == pytest.approx(r.error.relmse, rel=1e-9)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "shiftstack", *map(str, args)],
                          capture_output=True, text=True, timeout=600)


def test_cli_error_out_and_its_bad_input(tmp_path):
    st = synthetic_stack(k=4, h=16, w=18, seed=1)
    shiftstack.save_stack(st, tmp_path / "s")
    p = _cli("denoise", tmp_path / "s", "--out", tmp_path / "o.exr", "--error-out",
             tmp_path / "e.exr", "--no-progress")
    assert p.returncode == 0, p.stderr
    est = float(p.stdout.split("estimated relMSE")[1].split()[0])
    assert est == pytest.approx(float(read_rgb(tmp_path / "e.exr").astype(np.float64).mean()),
                                abs=1e-5)
    shiftstack.save_stack(synthetic_stack(k=1, h=16, w=18), tmp_path / "one")
    (tmp_path / "keep.exr").write_bytes(b"old")
    p = _cli("denoise", tmp_path / "one", "--out", tmp_path / "keep.exr", "--error-out",
             tmp_path / "e1.exr", "--no-progress")
    assert p.returncode == 2 and "at least 2 frames" in p.stderr
    assert (tmp_path / "keep.exr").read_bytes() == b"old"
    assert not (tmp_path / "e1.exr").exists()

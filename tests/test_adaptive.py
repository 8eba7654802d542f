"""Mode "adaptive": the Rust core against the numpy reference, its guarantees, its wiring."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import shiftstack
from shiftstack import _core

from conftest import synthetic_stack
from reference import reference_adaptive


def _compare(stack, search_radius=7, **ref_kw):
    got = shiftstack.denoise(stack, mode="adaptive", search_radius=search_radius)
    want = reference_adaptive(stack.color, stack.albedo, stack.normal, stack.depth,
                              search_radius=search_radius, **ref_kw)
    assert (got.nonfinite, got.nonfinite_aux) == (want["nonfinite"], want["nonfinite_aux"])
    assert got.frames is None and got.hdr.dtype == np.float32
    assert np.isfinite(got.hdr).all()
    if want["choice"] is None:
        np.testing.assert_allclose(got.hdr, want["hdr"], rtol=1e-6, atol=1e-7)
        return got, want
    # Where two candidates' error estimates tie to rounding, float32 and float64 may take
    # different ones; everywhere else the images agree to float32 rounding.
    same = got.choice == want["choice"]
    assert same.mean() >= 0.98, same.mean()
    np.testing.assert_allclose(got.hdr[same], want["hdr"][same], rtol=2e-5, atol=1e-6)
    return got, want


def _crop(s, h, w):
    return shiftstack.Stack(s.color[:, :h, :w], s.albedo[:, :h, :w], s.normal[:, :h, :w],
                            s.depth[:, :h, :w], s.offsets)


@pytest.mark.parametrize("k,h,w,seed", [(2, 9, 11, 1), (4, 13, 17, 2), (16, 12, 12, 3),
                                        (3, 1, 15, 4), (3, 14, 1, 5), (5, 20, 23, 6)])
def test_matches_the_numpy_reference(k, h, w, seed):
    s = synthetic_stack(k=k, h=max(h, 4), w=max(w, 4), seed=seed)
    _compare(_crop(s, h, w))


def test_matches_the_reference_with_a_small_window_and_nonfinite_input():
    s = synthetic_stack(k=4, h=16, w=18, seed=7)
    s.color[0, 3, 4] = [np.nan, 1.0, 1.0]
    s.color[2, 8, 8] = [np.inf, 0.0, 0.0]
    s.color[1, 9, 9] = [3e38, 3e38, 3e38]
    s.albedo[3, 5, 5, 0] = np.nan
    s.normal[1, 2, 2, 2] = -np.inf
    got, _ = _compare(s, search_radius=2)
    assert got.nonfinite == 3 and got.nonfinite_aux == 2


def test_one_frame_is_the_plain_average():
    s = synthetic_stack(k=1, h=10, w=12, seed=8)
    got, _ = _compare(s)
    np.testing.assert_array_equal(got.hdr, s.average())
    assert (got.choice == 3).all()


def test_flat_regions_are_smoothed_and_edges_kept():
    """Noise on a flat two-tone image goes down; the albedo edge stays where it is."""
    s = synthetic_stack(k=8, h=24, w=24, seed=9)
    s.color[s.frames // 2, 12, 8] = s.color[0, 12, 8]  # no firefly: a clean noise test
    truth = np.where(np.arange(24) < 12, 0.7, 0.15)[None, :, None] * np.array([1.0, 0.8, 0.6])
    got = shiftstack.denoise(s, mode="adaptive")
    err_avg = np.mean((s.average() - truth) ** 2)
    err = np.mean((got.hdr - truth) ** 2)
    assert err < 0.5 * err_avg, (err, err_avg)
    left, right = got.hdr[:, 11].mean(0), got.hdr[:, 12].mean(0)
    assert np.all(left > 2.5 * right), (left, right)


def test_the_halo_is_what_the_core_needs():
    assert _core.halo("adaptive", 3, 7) == 7 + 1 + 3
    assert _core.halo("adaptive", 3, 2) == 2 + 1 + 3
    assert _core.halo("shift", 5, 7) == _core.halo("noshift", 5, 7) == 5
    with pytest.raises(ValueError, match="unknown mode"):
        _core.halo("median", 3, 7)


def test_bad_search_radius_is_refused():
    s = synthetic_stack(k=2)
    with pytest.raises(ValueError, match="search_radius"):
        shiftstack.denoise(s, mode="adaptive", search_radius=101)
    with pytest.raises(ValueError, match="search_radius"):
        shiftstack.denoise(s, mode="adaptive", search_radius=-1)


def test_the_command_line_runs_adaptive_unless_told_otherwise(tmp_path):
    s = synthetic_stack(k=4, h=20, w=22, seed=10)
    d = tmp_path / "stack"
    shiftstack.save_stack(s, d)
    run = lambda *a: subprocess.run([sys.executable, "-m", "shiftstack", *a], capture_output=True,
                                    text=True)
    r = run("denoise", str(d), "--out", str(tmp_path / "a.exr"))
    assert r.returncode == 0, r.stderr
    assert "mode adaptive" in r.stdout + r.stderr
    r = run("denoise", str(d), "--out", str(tmp_path / "s.exr"), "--mode", "shift")
    assert r.returncode == 0 and "mode shift" in r.stdout + r.stderr, r.stderr
    from shiftstack.io.exr import read_channels
    a = read_channels(tmp_path / "a.exr")["R"]
    want = shiftstack.denoise(s, mode="adaptive").hdr[..., 0]
    np.testing.assert_array_equal(a, want)

"""Properties of the filter that hold whatever the implementation."""

from __future__ import annotations

import numpy as np
import pytest

import shiftstack

from conftest import synthetic_stack


@pytest.mark.parametrize("mode", ["shift", "noshift"])
def test_constant_stack_stays_constant(mode):
    s = synthetic_stack(k=4, seed=5)
    s.color[:] = np.array([0.2, 0.5, 3.0], np.float32)
    r = shiftstack.denoise(s, mode=mode, radius=2)
    np.testing.assert_allclose(r.hdr, np.broadcast_to(s.color[0], r.hdr.shape), rtol=1e-6)
    if mode == "shift":
        np.testing.assert_allclose(r.frames, s.color, rtol=1e-6)


def test_one_frame_with_huge_range_scales_is_a_gaussian_blur():
    s = synthetic_stack(k=1, h=10, w=12, seed=6, features="flat")
    s = shiftstack.Stack(s.color, s.albedo, s.normal, s.depth, np.zeros((1, 2)))
    radius, sigma = 2, 1.3
    r = shiftstack.denoise(s, radius=radius, sigma=sigma, k_tex=1e9, k_col=1e9, z_max=1e9,
                           n_max=1e9, mode="shift")
    img = s.color[0].astype(np.float64)
    h, w, _ = img.shape
    want = np.zeros_like(img)
    for y in range(h):
        for x in range(w):
            y0, y1 = max(0, y - radius), min(h, y + radius + 1)
            x0, x1 = max(0, x - radius), min(w, x + radius + 1)
            yy, xx = np.mgrid[y0:y1, x0:x1]
            g = np.exp(-((yy - y) ** 2 + (xx - x) ** 2) / (2 * sigma**2))
            want[y, x] = (g[..., None] * img[y0:y1, x0:x1]).sum((0, 1)) / g.sum()
    np.testing.assert_allclose(r.hdr, want, rtol=1e-5)


def test_permuting_frames_permutes_filtered_frames():
    s = synthetic_stack(k=5, seed=7)
    perm = np.array([3, 0, 4, 2, 1])
    p = shiftstack.Stack(s.color[perm], s.albedo[perm], s.normal[perm], s.depth[perm],
                         s.offsets[perm])
    a = shiftstack.denoise(s, k_col=0.7, mode="shift")
    b = shiftstack.denoise(p, k_col=0.7, mode="shift")
    np.testing.assert_allclose(b.frames, a.frames[perm], rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(b.hdr, a.hdr, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("mode", ["shift", "noshift"])
def test_bitwise_identical_for_one_and_two_threads(mode):
    s = synthetic_stack(k=4, h=23, w=19, seed=8)
    one = shiftstack.denoise(s, mode=mode, threads=1, k_col=0.5)
    for threads in (2, 0):
        other = shiftstack.denoise(s, mode=mode, threads=threads, k_col=0.5)
        assert one.hdr.tobytes() == other.hdr.tobytes()
        assert one.ldr.tobytes() == other.ldr.tobytes()
        if mode == "shift":
            assert one.frames.tobytes() == other.frames.tobytes()


@pytest.mark.parametrize("mode", ["shift", "noshift"])
@pytest.mark.parametrize("progress", [False, True])
def test_images_without_the_frames_are_the_same_bits(mode, progress):
    s = synthetic_stack(k=3, h=37, w=21, seed=4)
    s.color[1, 2, 3, 0] = np.nan
    kept = shiftstack.denoise(s, mode=mode, radius=2, k_col=0.5)
    dropped = shiftstack.denoise(s, mode=mode, radius=2, k_col=0.5, keep_frames=False,
                                 progress=progress)
    assert dropped.frames is None
    assert (kept.frames is not None) == (mode == "shift")
    assert kept.hdr.tobytes() == dropped.hdr.tobytes()
    assert kept.ldr.tobytes() == dropped.ldr.tobytes()
    assert kept.nonfinite == dropped.nonfinite == 1


def test_nonfinite_samples_are_replaced_and_counted():
    s = synthetic_stack(k=3, seed=9)
    s.color[0, 0, 0, 0] = np.nan
    s.color[1, 2, 2] = [np.inf, -np.inf, np.nan]
    s.color[2, 3, 3, 2] = -np.inf
    r = shiftstack.denoise(s, mode="shift")
    assert r.nonfinite == 3
    assert np.isfinite(r.hdr).all() and np.isfinite(r.frames).all()
    assert r.ldr.min() >= 0.0 and r.ldr.max() <= 1.0


def test_outlier_is_damped_and_edges_kept():
    """Tone-mapping before averaging caps the firefly's share at 1/K of the white point,
    where the tone-mapped average of the frames saturates; the albedo edge stays."""
    s = synthetic_stack(k=8, h=16, w=16, seed=10)
    r = shiftstack.denoise(s, k_col=1.0, mode="shift")
    avg = s.average()
    fy, fx = 8, 16 // 3
    noisy_ldr = shiftstack.tonemap(avg)[fy, fx]
    np.testing.assert_array_equal(noisy_ldr, 1.0)
    assert (r.ldr[fy, fx] < 0.95).all()
    left, right = r.hdr[:, : 16 // 2 - 1].mean(), r.hdr[:, 16 // 2 + 1 :].mean()
    assert left > 2.5 * right


def test_noshift_all_weights_zero_gives_the_plain_average():
    s = synthetic_stack(k=3, seed=11, offsets="none")
    r = shiftstack.denoise(s, mode="noshift", k_s=1e-6)
    np.testing.assert_allclose(r.hdr, s.average(), rtol=1e-6)


def test_hammersley_matches_the_definition():
    k = 16
    h = shiftstack.hammersley(k)
    ri = [int(f"{i:032b}"[::-1], 2) / 2**32 for i in range(k)]
    np.testing.assert_array_equal(h[:, 0], np.arange(k) / k - 0.5)
    np.testing.assert_array_equal(h[:, 1], np.array(ri) - 0.5)
    assert h.shape == (k, 2) and (h >= -0.5).all() and (h < 0.5).all()
    np.testing.assert_array_equal(shiftstack.none_offsets(3), np.zeros((3, 2)))


def test_tonemap_operators_match_their_formulas():
    from reference import tonemap as ref_tonemap

    x = np.linspace(-1, 6, 97, dtype=np.float32).reshape(1, -1, 1).repeat(3, axis=2)
    for op in ("srgb", "reinhard", "aces"):
        for exposure in (0.5, 1.0, 2.0):
            got = shiftstack.tonemap(x, op, exposure)
            np.testing.assert_allclose(got, ref_tonemap(x, op, exposure), rtol=1e-5, atol=1e-6)


def test_progress_bar_path_gives_the_same_result(capsys):
    s = synthetic_stack(k=3, h=9, w=8, seed=12)
    quiet = shiftstack.denoise(s, k_col=0.5, mode="shift")
    shown = shiftstack.denoise(s, k_col=0.5, progress=True, mode="shift")
    assert quiet.frames.tobytes() == shown.frames.tobytes()
    assert "27/27" in capsys.readouterr().err


def test_progress_bar_path_raises_the_cores_errors():
    s = synthetic_stack(k=2, h=4, w=4)
    with pytest.raises(ValueError, match="radius"):
        shiftstack.denoise(s, radius=1000, progress=True, mode="shift")

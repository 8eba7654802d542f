"""Stacks whose frames cover windows of the image (`Stack.crops`, docs/error.md): per-pixel
frame counts in mode adaptive against the numpy reference, what lies outside a window is
never read, out of core, the manifest, the error estimate's halves and bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

import shiftstack
from shiftstack import _core
from shiftstack.core.error import halves
from shiftstack.core.stack import progressive
from shiftstack.outofcore import denoise_stack_dir

from conftest import synthetic_stack
from reference import reference_adaptive, reference_denoise


def _cropped(h=22, w=20, seed=3):
    """Four whole frames, then pairs of frames over smaller windows: pixels with 4 to 8
    frames; outside its window a frame holds garbage, which must not matter."""
    base = synthetic_stack(k=8, h=h, w=w, seed=seed)
    crops = np.array([[0, 0, w, h]] * 4 + [[2, 3, 15, 18]] * 2 + [[8, 0, w, 9]] * 2)
    color, albedo = base.color.copy(), base.albedo.copy()
    normal, depth = base.normal.copy(), base.depth.copy()
    for j, (x0, y0, x1, y1) in enumerate(crops):
        out = np.ones((h, w), bool)
        out[y0:y1, x0:x1] = False
        color[j][out] = np.nan
        albedo[j][out] = 7.0
        normal[j][out] = -3.0
        depth[j][out] = 1e6
    return shiftstack.Stack(color, albedo, normal, depth, progressive(8), crops=crops)


def test_cropped_adaptive_matches_the_reference():
    st = _cropped()
    got = shiftstack.denoise(st)
    want = reference_adaptive(st.color, st.albedo, st.normal, st.depth, crops=st.crops.tolist())
    assert got.nonfinite == want["nonfinite"] == 0 and got.nonfinite_aux == 0
    same = got.choice == want["choice"]
    assert same.mean() >= 0.98
    np.testing.assert_allclose(got.hdr[same], want["hdr"][same], rtol=2e-4, atol=2e-5)


def test_outside_its_window_a_frame_is_not_read():
    st = _cropped()
    clean = shiftstack.Stack(*(np.where(_mask(st)[(...,) + (None,) * (a.ndim - 3)], a, 0.0)
                               .astype(np.float32) for a in (st.color, st.albedo, st.normal,
                                                             st.depth)),
                             st.offsets, crops=st.crops)
    a, b = shiftstack.denoise(st, error=True), shiftstack.denoise(clean, error=True)
    np.testing.assert_array_equal(a.hdr, b.hdr)
    np.testing.assert_array_equal(a.error.relative, b.error.relative)
    np.testing.assert_array_equal(st.average(), clean.average())


def _mask(st):
    k, h, w = st.depth.shape
    m = np.zeros((k, h, w), bool)
    for j, (x0, y0, x1, y1) in enumerate(st.crops):
        m[j, y0:y1, x0:x1] = True
    return m


@pytest.mark.parametrize("count", [1, 2, 3, 4])
def test_pixels_with_one_to_k_frames(count):
    """A band of pixels covered by `count` of the 4 frames, the rest by all 4."""
    base = synthetic_stack(k=4, h=18, w=16, seed=count)
    crops = np.array([[0, 0, 16, 18]] + [[0, 0, 16, 18] if j < count else [0, 9, 16, 18]
                                         for j in range(1, 4)])
    st = shiftstack.Stack(base.color, base.albedo, base.normal, base.depth, base.offsets,
                          crops=crops)
    got = shiftstack.denoise(st)
    want = reference_adaptive(st.color, st.albedo, st.normal, st.depth, crops=crops.tolist())
    same = got.choice == want["choice"]
    assert same.mean() >= 0.98
    np.testing.assert_allclose(got.hdr[same], want["hdr"][same], rtol=2e-4, atol=2e-5)
    avg = st.average()
    np.testing.assert_allclose(avg[:9], base.color[:count, :9].mean(0), rtol=1e-6)
    np.testing.assert_allclose(avg[9:], base.color[:, 9:].mean(0), rtol=1e-6)


def test_whole_windows_are_bitwise_no_crops():
    base = synthetic_stack(k=4, h=14, w=12, seed=1)
    full = shiftstack.Stack(base.color, base.albedo, base.normal, base.depth, base.offsets,
                            crops=np.array([[0, 0, 12, 14]] * 4))
    np.testing.assert_array_equal(shiftstack.denoise(full).hdr, shiftstack.denoise(base).hdr)


def test_out_of_core_and_the_manifest(tmp_path):
    st = _cropped(h=70, w=20)
    shiftstack.save_stack(st, tmp_path / "s")
    m = json.loads((tmp_path / "s" / "stack.json").read_text())
    assert m["frames"][4]["crop"] == [2, 3, 15, 18]
    back = shiftstack.load_stack(tmp_path / "s")
    np.testing.assert_array_equal(back.crops, st.crops)
    want = shiftstack.denoise(st, error=True)
    res = denoise_stack_dir(tmp_path / "s", out=tmp_path / "o.exr", noisy_out=tmp_path / "a.exr",
                            error_out=tmp_path / "e.exr", tile_rows=32)
    assert res.strips > 1
    from shiftstack.io.exr import read_rgb

    np.testing.assert_array_equal(read_rgb(tmp_path / "o.exr"), want.hdr)
    np.testing.assert_array_equal(read_rgb(tmp_path / "a.exr"), st.average())
    np.testing.assert_array_equal(read_rgb(tmp_path / "e.exr"), want.error.relative)


def test_halves_split_each_window_evenly():
    st = _cropped()
    a, b = halves(st.offsets, st.crops)
    assert len(a) == len(b) == 4
    for window in ([0, 1, 2, 3], [4, 5], [6, 7]):
        assert len(set(a) & set(window)) == len(set(b) & set(window))
    lonely = np.array([[0, 0, 20, 22]] * 4 + [[1, 1, 5, 5]])
    a, b = halves(progressive(5), lonely)
    assert 4 not in a + b and len(a) == len(b) == 2


def test_bad_crops_are_refused():
    base = synthetic_stack(k=2, h=10, w=10)
    args = (base.color, base.albedo, base.normal, base.depth, base.offsets)
    for crops, why in [([[0, 0, 10, 10], [0, 0, 11, 10]], "outside the 10x10 image"),
                       ([[0, 0, 10, 10], [5, 5, 5, 9]], "empty"),
                       ([[0, 0, 10, 4], [0, 5, 10, 10]], r"no frame covers pixel \(0, 4\)"),
                       ([[0, 0, 10, 10]], r"\(K, 4\)")]:
        with pytest.raises(ValueError, match=why):
            shiftstack.Stack(*args, crops=np.array(crops))
    # the core checks too, whoever calls it
    with pytest.raises(ValueError, match=r"no frame covers pixel \(3, 4\)"):
        _core.denoise(*args, crops=[(0, 0, 3, 10), (3, 0, 10, 4)], **shiftstack.DEFAULTS)


def test_mode_shift_refuses_crops():
    with pytest.raises(ValueError, match="mode shift needs frames that cover the whole"):
        shiftstack.denoise(_cropped(), mode="shift")


@pytest.mark.parametrize("color_space", ["hdr", "tonemapped"])
def test_cropped_noshift_matches_the_reference(color_space):
    st = _cropped()
    got = shiftstack.denoise(st, mode="noshift", radius=2, color_space=color_space)
    off = np.zeros((st.frames, 2))
    want = reference_denoise(st.color, st.albedo, st.normal, st.depth, off, mode="noshift",
                             radius=2, color_space=color_space, crops=st.crops.tolist())
    assert got.nonfinite == want["nonfinite"] == 0
    np.testing.assert_allclose(got.hdr, want["hdr"], rtol=1e-4, atol=1e-5)
    # whole windows take the vectorised path: bitwise no crops
    base = synthetic_stack(k=4, h=14, w=12, seed=1)
    full = shiftstack.Stack(base.color, base.albedo, base.normal, base.depth, base.offsets,
                            crops=np.array([[0, 0, 12, 14]] * 4))
    np.testing.assert_array_equal(shiftstack.denoise(full, mode="noshift").hdr,
                                  shiftstack.denoise(base, mode="noshift").hdr)


def test_a_bad_crop_in_a_manifest_names_the_frame(tmp_path):
    shiftstack.save_stack(synthetic_stack(k=2, h=8, w=8), tmp_path / "s")
    m = json.loads((tmp_path / "s" / "stack.json").read_text())
    m["frames"][1]["crop"] = [0, 0, 8]
    (tmp_path / "s" / "stack.json").write_text(json.dumps(m))
    with pytest.raises(shiftstack.StackFormatError, match=r"frames\[1\]: 'crop' must be"):
        shiftstack.load_stack(tmp_path / "s")
    m["frames"][1]["crop"] = [0, 0, 8, 4]
    m["frames"][0]["crop"] = [0, 0, 8, 3]
    (tmp_path / "s" / "stack.json").write_text(json.dumps(m))
    with pytest.raises(shiftstack.StackFormatError, match=r"no frame covers pixel \(0, 4\)"):
        shiftstack.load_stack(tmp_path / "s")

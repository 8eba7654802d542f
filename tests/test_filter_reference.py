"""The Rust filter against the plain numpy reference of docs/method.md (tests/reference.py)."""

from __future__ import annotations

import numpy as np
import pytest

import shiftstack

from conftest import synthetic_stack
from reference import reference_denoise

PARAM_SETS = [
    {},  # the paper's defaults
    {"radius": 2, "k_col": 1.0, "k_tex": 0.05},
    {"radius": 1, "sigma": 3.0, "k_col": 4.0, "z_max": 0.5, "n_max": 0.5},
    {"radius": 3, "k_col": 0.3, "color_space": "tonemapped", "tonemap": "reinhard"},
    {"radius": 2, "k_col": 2.0, "tonemap": "aces", "exposure": 0.5, "k_s": 0.5},
    {"radius": 0},
]


def _compare(stack, params, mode):
    got = shiftstack.denoise(stack, mode=mode, **params)
    ref_params = dict(params)
    if "tonemap" in ref_params:
        ref_params["tonemap_op"] = ref_params.pop("tonemap")
    want = reference_denoise(stack.color, stack.albedo, stack.normal, stack.depth,
                             stack.offsets, mode=mode, **ref_params)
    np.testing.assert_allclose(got.hdr, want["hdr"], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(got.ldr, want["ldr"], rtol=1e-5, atol=1e-6)
    if mode == "shift":
        np.testing.assert_allclose(got.frames, want["frames"], rtol=1e-5, atol=1e-6)
    else:
        assert got.frames is None
    assert got.nonfinite == want["nonfinite"]
    assert got.nonfinite_aux == want["nonfinite_aux"]


@pytest.mark.parametrize("params", PARAM_SETS,
                         ids=lambda p: ",".join(f"{k}={v}" for k, v in p.items()) or "defaults")
@pytest.mark.parametrize("mode", ["shift", "noshift"])
def test_matches_reference(params, mode):
    stack = synthetic_stack(k=4, h=11, w=13, seed=1, offsets="hammersley" if mode == "shift" else "none")
    _compare(stack, params, mode)


def test_matches_reference_with_more_frames_and_nonfinite_samples():
    stack = synthetic_stack(k=6, h=9, w=10, seed=2)
    stack.color[1, 2, 3, 0] = np.nan
    stack.color[4, 5, 6] = np.inf
    stack.albedo[0, 0, 0, 1] = np.nan
    _compare(stack, {"k_col": 0.8, "radius": 2}, "shift")
    _compare(stack, {"k_col": 0.8, "radius": 2}, "noshift")


def test_matches_reference_on_a_non_square_single_frame():
    stack = synthetic_stack(k=1, h=5, w=17, seed=3)
    _compare(stack, {"k_col": 0.5}, "shift")


def test_the_window_spans_all_frames():
    """A 3D window: frame 0's output mixes in the other frames' samples."""
    stack = synthetic_stack(k=4, features="flat", seed=4)
    stack.color[:] = 0.0
    stack.color[1:] = 1.0
    res = shiftstack.denoise(stack, radius=1, k_col=100.0, mode="shift")
    assert 0.5 < res.frames[0].mean() < 1.0


@pytest.mark.parametrize("kernel", shiftstack.kernels()[0])
def test_every_kernel_matches_the_numpy_reference(kernel):
    stack = synthetic_stack(k=16, h=10, w=12, seed=5)
    params = {"radius": 2, "k_col": 0.6}
    got = shiftstack.denoise(stack, kernel=kernel, **params, mode="shift")
    assert got.kernel == kernel
    want = reference_denoise(stack.color, stack.albedo, stack.normal, stack.depth,
                             stack.offsets, **params)
    np.testing.assert_allclose(got.frames, want["frames"], rtol=1e-5, atol=1e-6)


def test_instruction_sets_with_fused_multiply_add_give_identical_bits():
    """AVX2 and AVX-512 (both with fused multiply-add) agree bitwise; baseline x86-64 has
    no fused multiply-add and agrees to rounding."""
    names = [k for k in shiftstack.kernels()[0] if k != "reference"]
    stack = synthetic_stack(k=4, h=20, w=17, seed=6)
    results = {k: shiftstack.denoise(stack, kernel=k, k_col=0.5, mode="shift").frames for k in names}
    fused = [k for k in names if k in ("avx2", "avx512")]
    for k in fused[1:]:
        assert results[k].tobytes() == results[fused[0]].tobytes(), k
    for k in names:
        np.testing.assert_allclose(results[k], results[names[-1]], rtol=1e-6, atol=1e-7)


def test_auto_is_the_best_kernel():
    names, best = shiftstack.kernels()
    assert best in names and names[0] == "reference"
    assert shiftstack.denoise(synthetic_stack(k=2, h=4, w=4), mode="shift").kernel == best


@pytest.mark.parametrize("mode", ["shift", "noshift"])
def test_matches_reference_across_bands(mode):
    """Taller than one band of the fast kernel (32 rows): pairs across band borders."""
    stack = synthetic_stack(k=3, h=70, w=9, seed=7, offsets="hammersley" if mode == "shift" else "none")
    _compare(stack, {"radius": 3, "k_col": 0.7}, mode)

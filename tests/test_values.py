"""Values (issue 7, part 4): NaN, +-Inf, negative and enormous colours, zero and non-unit
normals, negative or NaN depth, albedo above 1. Each is handled as documented, and no NaN or
infinity reaches any output."""

from __future__ import annotations

import numpy as np
import pytest

import shiftstack
from shiftstack import _core

from conftest import synthetic_stack
from reference import reference_denoise

CASES = {
    "nan": lambda s: s.color.__setitem__((1, 5, 5, 0), np.nan),
    "inf": lambda s: s.color.__setitem__((0, 2, 3), np.inf),
    "minus-inf": lambda s: s.color.__setitem__((2, 7, 1, 2), -np.inf),
    "negative": lambda s: s.color.__setitem__((slice(None), slice(0, 4)), -0.5),
    "huge-one-frame": lambda s: s.color.__setitem__((1, 5, 5), 3e38),
    "huge-all-frames": lambda s: s.color.__setitem__((slice(None), 5, 5), 3e38),
    "huge-block-mixed-sign": lambda s: (s.color.__setitem__((slice(None), slice(3, 8), slice(3, 8)), 3e38),
                                        s.color.__setitem__((slice(None, None, 2), slice(3, 8),
                                                             slice(3, 8)), -3e38)),
    "just-below-limit": lambda s: s.color.__setitem__((slice(None), slice(3, 8), slice(3, 8)), 0.99e18),
    "zero-normals": lambda s: s.normal.__setitem__(slice(None), 0.0),
    "long-normals": lambda s: s.normal.__imul__(1e30),
    "nan-normals": lambda s: s.normal.__setitem__((0, 1, 1), np.nan),
    "negative-depth": lambda s: s.depth.__setitem__((slice(None), 3), -1.0),
    "nan-depth": lambda s: s.depth.__setitem__((slice(None), 4), np.nan),
    "huge-depth": lambda s: s.depth.__setitem__((0, 0, 0), 3e38),
    "bright-albedo": lambda s: s.albedo.__imul__(50.0),
    "huge-albedo": lambda s: s.albedo.__setitem__((1, 2), 3e38),
}


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("mode", ["shift", "noshift"])
@pytest.mark.parametrize("params", [{}, {"k_col": 1e6, "k_tex": 1e6},
                                    {"color_space": "tonemapped", "exposure": 1e30,
                                     "tonemap": "reinhard"}])
def test_no_nan_or_inf_reaches_the_output(case, mode, params):
    s = synthetic_stack(k=4, h=12, w=14, seed=0)
    CASES[case](s)
    r = shiftstack.denoise(s, mode=mode, **params)
    assert np.isfinite(r.hdr).all() and np.isfinite(r.ldr).all()
    assert ((r.ldr >= 0) & (r.ldr <= 1)).all()
    if r.frames is not None:
        assert np.isfinite(r.frames).all()
    assert np.isfinite(s.average()).all()


def test_unusable_colours_are_black_and_counted():
    s = synthetic_stack(k=4, h=12, w=14, seed=0)
    s.color[1, 5, 5] = [1.0, 2e18, 1.0]  # above COLOR_MAX
    s.color[2, 6, 6] = [np.nan, 0, 0]
    s.color[3, 7, 7] = [0, 0, -np.inf]
    s.color[0, 8, 8] = [0.99e18, 0, 0]  # usable
    assert _core.COLOR_MAX == np.float32(1e18)
    r = shiftstack.denoise(s, mode="shift")
    assert r.nonfinite == 3
    want = reference_denoise(s.color, s.albedo, s.normal, s.depth, s.offsets, mode="shift")
    assert want["nonfinite"] == 3
    np.testing.assert_allclose(r.hdr, want["hdr"], rtol=1e-5, atol=1e-6)
    avg = s.average()
    clean = s.color.astype(np.float64)
    clean[1, 5, 5] = clean[2, 6, 6] = clean[3, 7, 7] = 0.0
    np.testing.assert_allclose(avg, clean.mean(axis=0), rtol=1e-6)

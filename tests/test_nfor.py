"""NFOR (`shiftstack.core.nfor`, the evaluation's classical peer) against the plain numpy
version of its steps in tests/reference_nfor.py."""

from __future__ import annotations

import numpy as np
import pytest

import reference_nfor as ref
from shiftstack import _core
from shiftstack.core.nfor import nfor, nfor_halves

from conftest import synthetic_stack


def _halves(h=8, w=9, seed=1):
    """Two noisy halves of a colour that depends on position and on two features (a smooth
    one and a step), the features themselves slightly noisy."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    feat = np.stack([np.sin(0.37 * xx + 0.2 * yy), (xx + yy > (h + w) // 2).astype(float)], -1)
    col = np.stack([0.2 + 0.01 * xx, 0.5 - 0.02 * yy + 0.1 * feat[..., 0],
                    0.3 * feat[..., 1] + 0.4], -1)
    ca, cb = (col + 0.1 * rng.random((h, w, 3)) for _ in range(2))
    fa, fb = (feat + 0.01 * rng.random((h, w, 2)) for _ in range(2))
    cvar = np.full((h, w, 3), 0.1 ** 2 / 24)
    fvar = np.full((h, w, 2), 0.01 ** 2 / 24)
    return [np.ascontiguousarray(v, np.float32) for v in (ca, cb, cvar, fa, fb, fvar)], col


def test_the_reference_solver_is_least_squares():
    rng = np.random.default_rng(0)
    x = rng.random((30, 5))
    y = rng.random((30, 3))
    want, *_ = np.linalg.lstsq(x, y, rcond=None)
    np.testing.assert_allclose(ref.solve(x.T @ x, x.T @ y), want, rtol=1e-8, atol=1e-10)
    # A repeated column is left out; the fit is the same.
    x2 = np.concatenate([x, x[:, :1] * 3.0], axis=1)
    np.testing.assert_allclose(x2 @ ref.solve(x2.T @ x2, x2.T @ y), x @ want, atol=1e-10)


#: The tolerance of the comparison. The regression on nearly collinear features is
#: ill-conditioned up to 1 / regression.PIVOT_MIN, which amplifies rounding (float32
#: images between the steps in the core, float64 throughout in the reference) to about
#: 1e-4 in a fit, and the second pass weighs by the halves' difference, which amplifies it
#: again: the images agree to a few 1e-3 of their largest value. The error estimates are
#: differences of such fits, so a choice between the two bandwidths whose estimates differ
#: by less than TIE (of their mean size) can go either way.
TIE = 0.05


def _compare(bufs, rtol):
    """The core against the reference: the same bandwidth wherever the choice is not a
    near tie (and on 97% of the pixels and channels at least), and, fed the core's choice,
    the same image to rtol."""
    got, selection = _core.nfor(*bufs)
    _, own, gap = ref.nfor(*bufs)
    same = selection == own
    assert same.mean() >= 0.97
    assert (same | (gap < TIE)).all()
    want, _, _ = ref.nfor(*bufs, selection=selection)
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=rtol, atol=rtol * np.abs(want).max())


def test_the_core_equals_the_reference():
    bufs, _ = _halves()
    _compare(bufs, 5e-3)


def test_the_core_equals_the_reference_on_a_stack_with_misses_and_a_firefly():
    """The synthetic stack's albedo channels are one step plus noise of 5e-4, nearly
    collinear (see TIE)."""
    h = _even_odd(synthetic_stack(k=4, h=10, w=12))
    _compare([h.color_a, h.color_b, h.color_var, h.feature_a, h.feature_b, h.feature_var], 5e-3)


def _even_odd(stack):
    """The stack's even and odd frames as NFOR's halves: this comparison's fixed input (the
    filter is tested here, not the choice of halves; on nearly collinear features the core
    and the reference part by more than 5e-3 on some inputs, see TIE)."""
    from shiftstack.core.nfor import NforHalves, _features, _halves

    split = (tuple(range(0, stack.frames, 2)), tuple(range(1, stack.frames, 2)))
    color = np.nan_to_num(stack.color, nan=0.0, posinf=0.0, neginf=0.0)
    return NforHalves(*_halves(color, split), *_halves(_features(stack), split))


def test_noise_is_removed_and_threads_give_the_same_bits():
    bufs, clean = _halves(h=24, w=26, seed=3)
    out, _ = _core.nfor(*bufs, threads=1)
    mean = 0.5 * (bufs[0] + bufs[1])
    bias = 0.05  # the halves' noise is uniform in [0, 0.1)
    assert np.mean((out - bias - clean) ** 2) < 0.25 * np.mean((mean - bias - clean) ** 2)
    for t in (2, 3):
        np.testing.assert_array_equal(_core.nfor(*bufs, threads=t)[0], out)


def test_the_halves_of_a_stack():
    """Frames 0 and 3 against 1 and 2: the halves of a 4-frame Hammersley set with the same
    mean offset (the even and odd frames lie 0.25 px apart)."""
    s = synthetic_stack(k=4)
    h = nfor_halves(s)
    c = np.nan_to_num(s.color, posinf=0.0)
    np.testing.assert_allclose(h.color_a, c[[0, 3]].mean(0), rtol=1e-6)
    np.testing.assert_allclose(h.color_b, c[[1, 2]].mean(0), rtol=1e-6)
    np.testing.assert_allclose(h.color_var, c.var(0, ddof=1) / 4, rtol=1e-5, atol=1e-7)
    assert h.feature_a.shape == (12, 14, 7)
    depth = h.feature_a[..., 6]
    # Misses (depth inf and 0) lie at twice the farthest hit.
    assert depth[0, -1] == depth[1, -1] == pytest.approx(2 * np.nanmax(
        np.where(np.isfinite(s.depth) & (s.depth > 0), s.depth, np.nan)))


def test_bad_input_is_a_clear_error():
    with pytest.raises(ValueError, match="even number of frames"):
        nfor(synthetic_stack(k=3))
    bufs, _ = _halves()
    bad = list(bufs)
    bad[1] = bufs[1][:, :-1].copy()
    with pytest.raises(ValueError, match="color_b has shape"):
        _core.nfor(*bad)
    bad = list(bufs)
    bad[5] = -bufs[5]
    bad[5][0, 0, 0] = -1.0
    with pytest.raises(ValueError, match="feature_var.*negative"):
        _core.nfor(*bad)
    bad = list(bufs)
    bad[0] = bufs[0].copy()
    bad[0][2, 3, 1] = np.nan
    with pytest.raises(ValueError, match="color_a.*not finite"):
        _core.nfor(*bad)

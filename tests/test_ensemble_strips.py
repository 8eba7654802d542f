"""Mode ensemble out of core: strips with their members' halos give the whole stack's bits."""

from __future__ import annotations

import numpy as np
import pytest

import shiftstack
from shiftstack import _core
from shiftstack.core.members import Exposure, oidn_available, oidn_denoise
from shiftstack.io.exr import read_channels
from shiftstack.outofcore import denoise_stack_dir
from shiftstack.outofcore.ensemble_strips import weight_margin

from conftest import synthetic_stack

HAS_OIDN = oidn_available()[0]


def _tall_stack(h=352, w=10, k=8, seed=3):
    """Taller than two strips and every halo, with what varies along the rows: a light in
    some frames, a band of texture, and the farthest hit in one half's frames only."""
    s = synthetic_stack(k=k, h=h, w=w, seed=seed)
    rng = np.random.default_rng(seed)
    yy = np.arange(h)[:, None]
    s.color *= (1.0 + 0.5 * np.sin(yy / 7.0))[None, :, :, None].astype(np.float32)
    s.color[1, h // 3, w // 2] = [400.0, 300.0, 200.0]
    s.albedo[:, (yy[:, 0] // 40) % 2 == 1] *= 0.5
    s.depth[3, 2 * h // 3, 1] = 50.0
    s.color += 0.01 * rng.random(s.color.shape).astype(np.float32)
    return s


def _run(path, tmp, name, members, **kw):
    out, w, e = tmp / f"{name}.exr", tmp / f"{name}-w.exr", tmp / f"{name}-e.exr"
    res = denoise_stack_dir(path, out=out, weights_out=w, error_out=e, mode="ensemble",
                            members=members, threads=2, **kw)
    return res, read_channels(out), read_channels(w), read_channels(e)


@pytest.mark.parametrize("rows", [32, 96])
def test_strips_are_the_whole_stacks_bits(tmp_path, rows):
    members = ["average", "adaptive", "nfor"] + (["oidn", "oidn-color"] if HAS_OIDN else [])
    shiftstack.save_stack(_tall_stack(), tmp_path / "stack")
    whole = _run(tmp_path / "stack", tmp_path, "whole", members)
    strips = _run(tmp_path / "stack", tmp_path, "strips", members, tile_rows=rows)
    assert strips[0].strips == -(-352 // rows) and strips[0].members == tuple(members)
    # the halos reach less far than the image: the first strip does not hold the stack
    assert 32 + 2 * (weight_margin(12.0) + int(_core.NFOR_HALO)) < 352
    for a, b in zip(whole[1:], strips[1:]):
        assert a.keys() == b.keys()
        for ch in a:
            np.testing.assert_array_equal(a[ch], b[ch], err_msg=ch)


def test_the_weights_margin_covers_the_window_in_whole_bands():
    for sigma in (0.5, 4.0, 12.0, 16.0):
        m = weight_margin(sigma)
        assert m % _core.BAND_ROWS == 0 and m >= _core.ensemble_halo(sigma)
    assert _core.ensemble_halo(12.0) == 30 + 5


def test_exposure_gathered_strip_by_strip_is_the_whole_images():
    rng = np.random.default_rng(0)
    img = (rng.random((83, 45, 3)) ** 4 * 10).astype(np.float32)
    img[:20] = 0.0  # bins below the threshold do not count
    whole = Exposure(83, 45).add(img, 0).value()
    parts = Exposure(83, 45)
    for y0 in (0, 7, 40, 61):
        parts.add(img[y0:{0: 7, 7: 40, 40: 61, 61: 83}[y0]], y0)
    assert parts.value() == pytest.approx(whole, rel=1e-12)
    # a plain transcription: bins of at most 16 x 16 pixels, geometric mean of the lit ones
    nh, nw = -(-83 // 16), -(-45 // 16)
    lum = img.astype(np.float64) @ [0.212671, 0.715160, 0.072169]
    logs = []
    for i in range(nh):
        for j in range(nw):
            b = lum[i * 83 // nh:(i + 1) * 83 // nh, j * 45 // nw:(j + 1) * 45 // nw].mean()
            if b > 1e-8:
                logs.append(np.log2(b))
    assert whole == pytest.approx(0.18 / 2 ** np.mean(logs), rel=1e-12)
    assert Exposure(5, 5).add(np.zeros((5, 5, 3)), 0).value() == 1.0


@pytest.mark.skipif(not HAS_OIDN, reason="pyoidn is not installed")
def test_the_exposure_is_oidns_own():
    s = synthetic_stack(k=4, h=40, w=48, seed=2)
    color = s.average()
    auto = oidn_denoise(color)
    given = oidn_denoise(color, input_scale=Exposure.of(color))
    np.testing.assert_allclose(given, auto, rtol=1e-4, atol=1e-6)
    # and it matters: another exposure gives another image
    other = oidn_denoise(color, input_scale=20.0 * Exposure.of(color))
    assert np.abs(other - auto).max() > 1e-3


def test_strips_with_a_member_that_cannot_run_leave_it_out(tmp_path):
    s = synthetic_stack(k=6, h=40, w=8, seed=4)  # halves of 3 frames: no NFOR
    shiftstack.save_stack(s, tmp_path / "stack")
    res = denoise_stack_dir(tmp_path / "stack", out=tmp_path / "o.exr", mode="ensemble",
                            members=["average", "nfor", "adaptive"], tile_rows=32)
    assert res.members == ("average", "adaptive")
    assert len(res.skipped) == 1 and res.skipped[0].startswith("nfor: NFOR makes two halves")

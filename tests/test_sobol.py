"""Per-pixel scrambled Sobol offsets (docs/method.md section 1): the sequence, mode shift
against the numpy reference, every mode, the stack format, out of core, rendering."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import shiftstack
from shiftstack import SobolOffsets
from shiftstack.outofcore import denoise_stack_dir

from conftest import HAVE_MITSUBA, synthetic_stack
from reference import reference_denoise, sobol_offsets


def run(*args):
    return subprocess.run([sys.executable, "-m", "shiftstack", *map(str, args)],
                          capture_output=True, text=True, timeout=600)


@pytest.mark.parametrize("seed", [0, 1, 0xFFFFFFFF, 2654435761])
def test_the_core_computes_the_documented_sequence(seed):
    points = (0, 1, 2, 3, 15, 16, 255, 4096)
    want = sobol_offsets(seed, points, 17, 11)
    got = SobolOffsets(seed, points).per_pixel(17, 11)
    assert got.dtype == np.float32 and got.shape == (8, 11, 17, 2)
    np.testing.assert_array_equal(got, want)
    # Rows of a strip are the image's rows, not the strip's.
    np.testing.assert_array_equal(SobolOffsets(seed, points).per_pixel(17, 11, 4, 3),
                                  want[:, 4:7])


def test_each_pixel_gets_a_stratified_set_of_its_own():
    o = SobolOffsets(5, tuple(range(16))).per_pixel(8, 8) + 0.5  # (16, 8, 8, 2) in [0, 1)
    assert o.min() >= 0.0 and o.max() < 1.0
    # A (0, 4, 2)-net per pixel: one point in each of the 16 columns, rows, and 4 x 4 cells.
    for nx, ny in ((16, 1), (1, 16), (4, 4), (2, 8)):
        cell = np.floor(o[..., 0] * nx) * ny + np.floor(o[..., 1] * ny)
        assert (np.sort(cell, axis=0) == np.arange(16)[:, None, None]).all(), (nx, ny)
    # No two pixels share their offsets.
    flat = o.transpose(1, 2, 0, 3).reshape(64, -1)
    assert len(np.unique(flat, axis=0)) == 64


@pytest.mark.parametrize("k", [1, 4])
def test_mode_shift_with_per_pixel_offsets_matches_the_reference(k):
    s = synthetic_stack(k=k, h=11, w=13, seed=3, offsets="sobol")
    assert s.offset_kind == "sobol"
    for params in ({}, {"radius": 2, "k_col": 5.0, "k_tex": 0.05}):
        got = shiftstack.denoise(s, mode="shift", **params)
        want = reference_denoise(s.color, s.albedo, s.normal, s.depth,
                                 sobol_offsets(0, range(k), 13, 11), **params)
        np.testing.assert_allclose(got.frames, want["frames"], rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(got.hdr, want["hdr"], rtol=1e-5, atol=1e-6)
        assert got.nonfinite == want["nonfinite"]


def test_the_offsets_matter_in_mode_shift_only():
    sobol = synthetic_stack(k=4, h=10, w=12, seed=4, offsets="sobol")
    ham = shiftstack.Stack(sobol.color, sobol.albedo, sobol.normal, sobol.depth,
                           shiftstack.hammersley(4))
    wide = {"k_col": 5.0, "k_tex": 0.05}
    assert not np.array_equal(shiftstack.denoise(sobol, mode="shift", **wide).hdr,
                              shiftstack.denoise(ham, mode="shift", **wide).hdr)
    for mode in ("adaptive", "noshift"):
        np.testing.assert_array_equal(shiftstack.denoise(sobol, mode=mode).hdr,
                                      shiftstack.denoise(ham, mode=mode).hdr)


def test_a_subset_keeps_each_frames_points():
    s = synthetic_stack(k=4, h=9, w=10, seed=5, offsets="sobol")
    sub = s.subset([1, 3])
    assert sub.offsets == SobolOffsets(0, (1, 3))
    want = reference_denoise(sub.color, sub.albedo, sub.normal, sub.depth,
                             sobol_offsets(0, [1, 3], 10, 9), radius=2)
    np.testing.assert_allclose(shiftstack.denoise(sub, mode="shift", radius=2).hdr,
                               want["hdr"], rtol=1e-5, atol=1e-6)


def test_bad_sobol_offsets_are_refused():
    s = synthetic_stack(k=2, h=4, w=4)
    with pytest.raises(ValueError, match="2 points for K = 3"):
        shiftstack.Stack(np.zeros((3, 4, 4, 3), np.float32), np.zeros((3, 4, 4, 3), np.float32),
                         np.zeros((3, 4, 4, 3), np.float32), np.ones((3, 4, 4), np.float32),
                         SobolOffsets(1, (0, 1)))
    for seed, points in ((-1, (0,)), (1 << 32, (0,)), (1.5, (0,)), (0, (True,)), (0, ())):
        with pytest.raises(ValueError):
            SobolOffsets(seed, points)
    assert s.offset_kind == "frames"


def test_the_stack_format_records_and_recomputes_them(tmp_path):
    s = synthetic_stack(k=3, h=8, w=9, seed=6, offsets="sobol").subset([0, 2, 1])
    s = shiftstack.Stack(s.color, s.albedo, s.normal, s.depth, SobolOffsets(77, (0, 2, 1)))
    shiftstack.save_stack(s, tmp_path / "st")
    m = json.loads((tmp_path / "st" / "stack.json").read_text())
    assert m["offsets"] == {"kind": "sobol", "seed": 77}
    assert [f["offset"] for f in m["frames"]] == [{"sobol": 0}, {"sobol": 2}, {"sobol": 1}]
    back = shiftstack.load_stack(tmp_path / "st")
    assert back.offsets == s.offsets
    np.testing.assert_array_equal(shiftstack.denoise(back, mode="shift").hdr,
                                  shiftstack.denoise(s, mode="shift").hdr)
    r = run("info", tmp_path / "st")
    assert r.returncode == 0, r.stderr
    assert "per pixel, Owen-scrambled Sobol (seed 77)" in r.stdout and "Sobol point 2" in r.stdout
    info = json.loads(run("info", tmp_path / "st", "--json").stdout)
    assert info["offset_kind"] == "sobol" and info["offsets"]["points"] == [0, 2, 1]


@pytest.mark.parametrize("mode", ["shift", "adaptive", "noshift"])
def test_out_of_core_equals_in_memory(tmp_path, mode):
    s = synthetic_stack(k=3, h=100, w=9, seed=7, offsets="sobol")
    shiftstack.save_stack(s, tmp_path / "st")
    want = shiftstack.denoise(s, mode=mode, radius=2)
    got = denoise_stack_dir(tmp_path / "st", out=tmp_path / "out.exr", mode=mode, radius=2,
                            tile_rows=32)
    from shiftstack.io.exr import read_channels

    ch = read_channels(tmp_path / "out.exr")
    hdr = np.stack([ch["R"], ch["G"], ch["B"]], -1)
    assert got is not None
    np.testing.assert_allclose(hdr, want.hdr, rtol=1e-6, atol=1e-7)


def _manifest(tmp_path, edit):
    s = synthetic_stack(k=2, h=6, w=7, seed=8, offsets="sobol")
    shiftstack.save_stack(s, tmp_path / "st")
    p = tmp_path / "st" / "stack.json"
    m = json.loads(p.read_text())
    edit(m)
    p.write_text(json.dumps(m))
    return tmp_path / "st"


@pytest.mark.parametrize("edit, message", [
    (lambda m: m.pop("offsets"), "seed needed to recompute them is missing"),
    (lambda m: m["offsets"].pop("seed"), "seed needed to recompute them is missing"),
    (lambda m: m["offsets"].update(seed="7"), "seed needed to recompute them is missing"),
    (lambda m: m["offsets"].update(seed=1 << 32), "seed needed to recompute them is missing"),
    (lambda m: m["frames"][1].update(offset=[0.1, 0.2]), "frames[1] has an [x, y] offset"),
    (lambda m: m["frames"][0].update(offset={"sobol": -1}), "integer in 0..4294967295"),
    (lambda m: m["frames"][0].update(offset={"sobol": 1, "x": 2}), "per-pixel 'offset'"),
    (lambda m: [f.update(offset=[0.0, 0.0]) for f in m["frames"]],
     "the stack claims Sobol offsets"),
])
def test_a_manifest_that_cannot_recompute_its_offsets_is_refused(tmp_path, edit, message):
    d = _manifest(tmp_path, edit)
    out = tmp_path / "den.exr"
    out.write_bytes(b"earlier output")
    r = run("denoise", d, "--out", out)
    assert r.returncode == 2, r.stderr
    assert message in r.stderr and "stack.json" in r.stderr
    assert out.read_bytes() == b"earlier output"


class _NoPerPixel:
    """A renderer that shifts whole frames only (as Cycles does)."""

    width = height = 4
    threads = None
    scene_info = {"name": "fake", "kind": "builtin"}
    per_pixel_offsets = False

    class choice:
        variant, reason = "fake", "test"

    info = {"name": "fake"}


def test_a_renderer_without_per_pixel_shifts_refuses_sobol(tmp_path):
    from shiftstack.render import RenderJob

    with pytest.raises(shiftstack.RenderError, match="cannot shift each pixel's samples"):
        RenderJob("fake", tmp_path / "out", frames=2, spp=1, offsets="sobol",
                  renderer=_NoPerPixel(), log=lambda m: None)
    assert not (tmp_path / "out" / "stack.json").exists()


needs_mitsuba = pytest.mark.skipif(not HAVE_MITSUBA, reason="mitsuba is not installed")


@needs_mitsuba
def test_per_pixel_offsets_move_each_pixels_samples_the_documented_way():
    """The edge scene of test_render: per-pixel offsets of +0.5 in the top rows and -0.5 in
    the bottom rows move the edge one pixel apart there, as the camera shifts would."""
    from shiftstack.render.mitsuba.driver import MitsubaRenderer
    from test_render import _crossing, _edge_scene

    r = MitsubaRenderer(lambda mi: _edge_scene(mi, True), variant="auto")
    offs = np.zeros((r.height, r.width, 2), np.float32)
    offs[: r.height // 2, :, 0] = 0.5
    offs[r.height // 2:, :, 0] = -0.5
    f = r.render_frame(offs, 256, r.seeds(1, "frame", 0, 256))
    top, bottom = _crossing(f.color[0, :, 0]), _crossing(f.color[-1, :, 0])
    assert top == pytest.approx(r.width / 2 - 0.5, abs=0.1)
    assert bottom == pytest.approx(r.width / 2 + 0.5, abs=0.1)
    # Zero per-pixel offsets give the wrapped sensor's own image (box filter, same samples).
    z = r.render_color(np.zeros_like(offs), 16, [3])
    shared = r.render_color((0.0, 0.0), 16, [3])
    np.testing.assert_allclose(z, shared, atol=1e-6)


@needs_mitsuba
def test_render_with_sobol_offsets_then_denoise_every_mode(tmp_path):
    out = tmp_path / "st"
    r = run("render", "cornell", "--out", out, "--frames", "3", "--spp", "1", "--width", "16",
            "--offsets", "sobol", "--reference-spp", "6", "--seed", "4")
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "stack.json").read_text())
    assert m["offsets"]["kind"] == "sobol" and isinstance(m["offsets"]["seed"], int)
    assert [f["offset"] for f in m["frames"]] == [{"sobol": k} for k in range(3)]
    assert m["reference"]["offsets"] == "sobol" and (out / "reference.exr").is_file()
    s = shiftstack.load_stack(out)
    assert s.offsets == SobolOffsets(m["offsets"]["seed"], (0, 1, 2))
    for mode in ("shift", "adaptive", "noshift"):
        r = run("denoise", out, "--mode", mode, "--out", tmp_path / f"{mode}.exr")
        assert r.returncode == 0, r.stderr
    # Resuming with the same settings renders nothing again.
    r = run("render", "cornell", "--out", out, "--frames", "3", "--spp", "1", "--width", "16",
            "--offsets", "sobol", "--seed", "4")
    assert r.returncode == 0 and "3 of 3 frames already rendered" in r.stderr

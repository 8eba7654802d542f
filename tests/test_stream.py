"""Out-of-core denoising: strip by strip from the stack directory, equal to the in-memory path."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

import shiftstack
from shiftstack import _core
from shiftstack.core.images import to_uint8, tonemap
from shiftstack.core.metrics import psnr, relmse
from shiftstack.errors import StackFormatError
from shiftstack.io.exr import RowReader, RowWriter, read_channels, write_rgb
from shiftstack.outofcore import StackFiles, denoise_stack_dir

from conftest import synthetic_stack

BAND = _core.BAND_ROWS


def rgb(path):
    ch = read_channels(path)
    return np.stack([ch["R"], ch["G"], ch["B"]], axis=-1)


@pytest.fixture(scope="module")
def tall(tmp_path_factory):
    """Taller than several bands and not a multiple of them, with a NaN and an Inf."""
    s = synthetic_stack(k=3, h=3 * BAND + 11, w=13, seed=5)
    s.color[1, 40, 3] = np.nan
    s.normal[2, 70, 5, 1] = np.inf
    d = tmp_path_factory.mktemp("tall") / "stack"
    shiftstack.save_stack(s, d)
    return shiftstack.load_stack(d), d


@pytest.mark.parametrize("mode", ["shift", "noshift", "adaptive"])
@pytest.mark.parametrize("tile_rows,radius", [(1, 3), (BAND, 3), (50, 2), (10_000, 3), (BAND, 40)])
def test_strips_equal_the_in_memory_result_bitwise(tmp_path, tall, mode, tile_rows, radius):
    # tile 1 and 50 are rounded up to whole bands; radius 40 is a halo larger than a strip.
    s, d = tall
    want = shiftstack.denoise(s, mode=mode, radius=radius, k_col=0.5)
    frames = tmp_path / "frames"
    got = denoise_stack_dir(d, out=tmp_path / "o.exr", png=tmp_path / "o.png",
                            frames_out=frames, tile_rows=tile_rows, mode=mode, radius=radius,
                            k_col=0.5)
    np.testing.assert_array_equal(rgb(tmp_path / "o.exr"), want.hdr)
    np.testing.assert_array_equal(np.asarray(Image.open(tmp_path / "o.png")), to_uint8(want.ldr))
    assert (got.nonfinite, got.nonfinite_aux) == (want.nonfinite, want.nonfinite_aux) == (1, 1)
    assert got.depth_scale == want.depth_scale
    assert got.strips == -(-s.height // got.tile_rows)
    if mode == "shift":
        for j in range(s.frames):
            np.testing.assert_array_equal(rgb(frames / f"frame_{j:04d}.exr"), want.frames[j])
    else:
        assert not frames.exists()


def test_thread_counts_and_reruns_give_the_same_bits(tmp_path, tall):
    _, d = tall
    outs = []
    for i, threads in enumerate([1, 2, 0, 1]):
        denoise_stack_dir(d, out=tmp_path / f"{i}.exr", threads=threads, tile_rows=BAND, mode="shift")
        outs.append(rgb(tmp_path / f"{i}.exr"))
    for o in outs[1:]:
        np.testing.assert_array_equal(o, outs[0])


def test_noisy_png_and_metrics_match_the_whole_image(tmp_path, tall):
    s, d = tall
    ref = np.abs(s.color[0]).astype(np.float32)
    ref[~np.isfinite(ref)] = 0.0
    write_rgb(tmp_path / "ref.exr", ref)
    got = denoise_stack_dir(d, noisy_png=tmp_path / "noisy.png", reference=tmp_path / "ref.exr",
                            tile_rows=BAND, mode="shift")
    average = s.average()
    noisy = tonemap(average)
    np.testing.assert_array_equal(np.asarray(Image.open(tmp_path / "noisy.png")), to_uint8(noisy))
    want = shiftstack.denoise(s, mode="shift")
    ref_ldr = tonemap(ref)
    m = got.metrics
    assert m["average"]["psnr"] == pytest.approx(psnr(noisy, ref_ldr), rel=1e-9)
    assert m["average"]["relmse"] == pytest.approx(relmse(average, ref), rel=1e-9)
    assert m["denoised"]["psnr"] == pytest.approx(psnr(want.ldr, ref_ldr), rel=1e-9)
    assert m["denoised"]["relmse"] == pytest.approx(relmse(want.hdr, ref), rel=1e-9)


def test_depth_scale_comes_from_every_frame_and_strip(tmp_path):
    s = synthetic_stack(k=3, h=2 * BAND + 3, w=6, seed=9)
    s.depth[2, 2 * BAND + 1, 4] = 50.0  # the largest depth: last frame, last strip
    s.depth[0, 5, 5] = np.inf
    shiftstack.save_stack(s, tmp_path / "s")
    assert StackFiles(tmp_path / "s").depth_scale(BAND) == 50.0
    s.depth[:] = np.inf
    shiftstack.save_stack(s, tmp_path / "misses")
    assert StackFiles(tmp_path / "misses").depth_scale(BAND) == 1.0


def test_a_failure_leaves_earlier_outputs_and_no_temporary_files(tmp_path, tall):
    _, d = tall
    out = tmp_path / "o.exr"
    out.write_bytes(b"old")
    bad = tmp_path / "bad"
    bad.mkdir()
    for f in d.iterdir():
        (bad / f.name).write_bytes(f.read_bytes())
    frame = bad / "frame_0002.exr"
    frame.write_bytes(frame.read_bytes()[: frame.stat().st_size // 2])  # truncated
    with pytest.raises(StackFormatError, match="frame_0002.exr"):
        denoise_stack_dir(bad, out=out, png=tmp_path / "o.png", tile_rows=BAND, mode="shift")
    assert out.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad", "o.exr"]


def test_frames_are_checked_before_any_work(tmp_path):
    small = synthetic_stack(k=2, h=10, w=12, seed=1)
    shiftstack.save_stack(small, tmp_path / "a")
    other = synthetic_stack(k=1, h=10, w=11, seed=1)
    shiftstack.save_stack(other, tmp_path / "b")
    (tmp_path / "b" / "frame_0000.exr").replace(tmp_path / "a" / "frame_0001.exr")
    with pytest.raises(StackFormatError,
                       match=r"frame_0001.exr: frame is 11x10 pixels, the manifest says 12x10"):
        denoise_stack_dir(tmp_path / "a", out=tmp_path / "o.exr", mode="shift")
    assert not (tmp_path / "o.exr").exists()
    shiftstack.save_stack(small, tmp_path / "c")
    write_rgb(tmp_path / "ref.exr", np.zeros((9, 12, 3), np.float32))
    with pytest.raises(StackFormatError, match="reference is 12x9 pixels, expected 12x10"):
        denoise_stack_dir(tmp_path / "c", reference=tmp_path / "ref.exr", mode="shift")


def test_bad_tile_rows_are_refused(tall):
    _, d = tall
    for bad in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match="tile_rows"):
            denoise_stack_dir(d, tile_rows=bad, mode="shift")


def test_row_reader_and_writer_round_trip(tmp_path):
    a = np.random.default_rng(2).random((37, 5)).astype(np.float32)
    w = RowWriter(tmp_path / "x.exr", ["Y"], 5, 37)
    for y in range(0, 37, 8):
        w.write({"Y": a[y:y + 8]})
    w.commit()
    r = RowReader(tmp_path / "x.exr", ["Y"], 5, 37)
    np.testing.assert_array_equal(r.read(3, 30)["Y"], a[3:30])
    with pytest.raises(StackFormatError, match="missing channel Q"):
        RowReader(tmp_path / "x.exr", ["Q"], 5, 37)
    w = RowWriter(tmp_path / "y.exr", ["Y"], 5, 37)
    w.write({"Y": a[:8]})
    with pytest.raises(ValueError, match="8 of 37 rows"):
        w.commit()
    w.abort()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.exr"]


@pytest.mark.parametrize("mode", ["adaptive", "ensemble"])
def test_a_cluster_runner_refuses_the_gpu_in_every_mode(tmp_path, mode):
    """A cluster's strips run on its workers' CPUs: asking for the card is refused before
    anything is read or written, whatever the mode."""
    class Runner:
        def ensemble(self, *args):
            raise AssertionError("nothing may run")

        def __call__(self, *args):
            raise AssertionError("nothing may run")

    with pytest.raises(ValueError, match="workers' CPUs"):
        denoise_stack_dir(tmp_path / "absent", out=tmp_path / "o.exr", mode=mode,
                          device="gpu", runner=Runner())
    assert not (tmp_path / "o.exr").exists()

"""Kill safety (issue 7, part 5): `render`, `denoise` and the preview writer are SIGKILLed at
random moments, many times; every finished frame survives with its checksum, every output
is the old file or a complete new one, and the rerun gives the uninterrupted result."""

from __future__ import annotations

import hashlib
import json
import random
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import shiftstack
from shiftstack.io.exr import read_channels
from shiftstack.outofcore import denoise_stack_dir

from conftest import synthetic_stack

pytestmark = pytest.mark.slow


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def timed(cmd) -> float:
    """Runs `cmd` to the end; its wall time (kill times are drawn as fractions of it, so
    that most runs are killed on a fast or a slow machine)."""
    t = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return time.perf_counter() - t


def kill_after(cmd, seconds: float) -> int:
    """Runs `cmd`, SIGKILLs it after `seconds` unless it ended; its return code."""
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        return p.wait(seconds)
    except subprocess.TimeoutExpired:
        p.kill()
        return p.wait()


def litter(d: Path) -> list[Path]:
    return [p for p in d.rglob(".*") if ".tmp" in p.name]


@pytest.mark.render
def test_render_killed_at_random_keeps_frames_and_resumes_to_the_same_stack(tmp_path):
    rng = random.Random(7)
    d = tmp_path / "stack"
    # About 9 s of rendering on one thread; runs are killed after 10% to 80% of that.
    cmd = [sys.executable, "-m", "shiftstack", "render", "grille", "--frames", "8", "--spp", "64",
           "--width", "96", "--render-threads", "1", "--reference-spp", "512", "--out", str(d),
           "--no-progress"]
    whole = tmp_path / "whole"
    whole_cmd = [*cmd[:-3], "--out", str(whole), "--no-progress"]
    full = timed(whole_cmd)
    finished: dict[str, str] = {}
    kills = 0
    for _ in range(12):
        # Each resumed run has less left to render: kill sooner as kills accumulate, or the
        # run may finish before three kills landed (seen on a busy machine).
        rc = kill_after(cmd, rng.uniform(0.1, 0.8) * full * 0.7 ** kills)
        kills += rc == -9
        if (d / "stack.json").exists():
            m = json.loads((d / "stack.json").read_text())
            s = shiftstack.load_stack(d)  # whatever was listed is complete and readable
            assert s.frames == len(m["frames"])
            for f in m["frames"]:
                digest = sha(d / f["file"])
                assert finished.setdefault(f["file"], digest) == digest, f["file"]
        if rc == 0:
            break
    assert kills >= 3, "the render finished too fast to be killed"
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert not litter(d)
    for name, digest in finished.items():
        assert sha(d / name) == digest
    a, b = shiftstack.load_stack(d), shiftstack.load_stack(whole)
    for name in ("color", "albedo", "normal", "depth", "offsets"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    ra, rb = read_channels(d / "reference.exr"), read_channels(whole / "reference.exr")
    for c in "RGB":
        np.testing.assert_array_equal(ra[c], rb[c])


@pytest.fixture(scope="module")
def big_stack(tmp_path_factory):
    # Large enough that denoising takes a few seconds, so kills land mid-run.
    s = synthetic_stack(k=8, h=400, w=300, seed=11)
    d = tmp_path_factory.mktemp("big") / "stack"
    shiftstack.save_stack(s, d)
    return d


def test_denoise_killed_at_random_leaves_old_or_complete_outputs(tmp_path, big_stack):
    rng = random.Random(3)
    out, png = tmp_path / "o.exr", tmp_path / "o.png"
    want = tmp_path / "want.exr"
    denoise_stack_dir(big_stack, out=want, png=tmp_path / "want.png", tile_rows=32, mode="shift")
    out.write_bytes(b"old exr")
    png.write_bytes(b"old png")
    cmd = [sys.executable, "-m", "shiftstack", "denoise", str(big_stack), "--out", str(out),
           "--png", str(png), "--tile-rows", "32", "--no-progress", "--mode", "shift"]
    full = timed([*cmd[:6], str(tmp_path / "t.exr"), "--png", str(tmp_path / "t.png"), *cmd[9:]])
    kills = 0
    for _ in range(8):
        rc = kill_after(cmd, rng.uniform(0.05, 0.9) * full)
        kills += rc == -9
        for path, old in ((out, b"old exr"), (png, b"old png")):
            data = path.read_bytes()
            if data != old:  # then it is the complete new file
                assert data == (want if path == out else tmp_path / "want.png").read_bytes()
        if rc == 0:
            out.write_bytes(b"old exr")
            png.write_bytes(b"old png")
    assert kills >= 3
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert out.read_bytes() == want.read_bytes()
    assert np.asarray(Image.open(png)).shape == (400, 300, 3)
    assert not litter(tmp_path)


def test_preview_writer_killed_at_random_leaves_readable_previews(tmp_path, big_stack):
    rng = random.Random(5)
    d = tmp_path / "stack"
    d.mkdir()
    for f in big_stack.iterdir():
        (d / f.name).write_bytes(f.read_bytes())
    # A wide window, so that one preview takes a few seconds.
    cmd = [sys.executable, "-m", "shiftstack", "watch", str(d), "--once", "--mode", "shift",
           "--radius", "8"]
    full = timed(cmd)
    kills = 0
    for _ in range(8):
        rc = kill_after(cmd, rng.uniform(0.05, 0.9) * full)
        kills += rc == -9
        pv = d / "preview"
        for name in ("average.png", "filtered.png"):
            if (pv / name).exists():
                assert np.asarray(Image.open(pv / name)).shape == (400, 300, 3)
        for name in ("average.exr", "filtered.exr"):
            if (pv / name).exists():
                assert read_channels(pv / name)["R"].shape == (400, 300)
        if (pv / "progress.json").exists():
            assert json.loads((pv / "progress.json").read_text())["frames_done"] == 8
    assert kills >= 3
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert not litter(d)
    want = shiftstack.denoise(shiftstack.load_stack(d), radius=8, mode="shift")
    ch = read_channels(d / "preview" / "filtered.exr")
    np.testing.assert_array_equal(np.stack([ch[c] for c in "RGB"], -1), want.hdr)

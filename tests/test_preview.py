"""Progressive previews: `update_preview`, `shiftstack watch`, `render --preview`."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from PIL import Image

import shiftstack
from shiftstack.core.images import to_uint8
from shiftstack.io.exr import read_channels, write_rgb
from shiftstack.preview import read_progress, update_preview, watch

from conftest import synthetic_stack


def rgb(path):
    ch = read_channels(path)
    return np.stack([ch["R"], ch["G"], ch["B"]], axis=-1)


def test_update_preview_writes_the_images_over_the_frames_so_far(tmp_path):
    s = synthetic_stack(k=4, h=18, w=20, seed=3)
    d = tmp_path / "s"
    shiftstack.save_stack(s.subset([0, 1]), d)
    rec = update_preview(d, radius=2, mode="shift")
    assert rec["frames_done"] == 2 and rec["metrics"] is None and rec["reference"] is None
    two = s.subset([0, 1])
    pv = d / "preview"
    np.testing.assert_array_equal(rgb(pv / "filtered.exr"),
                                  shiftstack.denoise(two, radius=2, mode="shift").hdr)
    np.testing.assert_array_equal(rgb(pv / "average.exr"), two.average())
    np.testing.assert_array_equal(np.asarray(Image.open(pv / "filtered.png")),
                                  to_uint8(shiftstack.denoise(two, radius=2, mode="shift").ldr))
    # A reference appears, and two more frames: metrics, and a history of both updates.
    write_rgb(d / "reference.exr", s.average())
    shiftstack.save_stack(s, d)
    rec = update_preview(d, radius=2, mode="shift")
    assert rec["frames_done"] == 4 and rec["reference"] == "reference.exr"
    m = rec["metrics"]
    assert set(m) == {"average", "filtered"}
    assert m["average"]["psnr"] == float("inf") and m["average"]["flip"] == 0.0
    assert 0 < m["filtered"]["flip"] < 1 and m["filtered"]["relmse"] > 0
    assert [h["frames"] for h in rec["history"]] == [2, 4]
    assert read_progress(d) == json.loads((pv / "progress.json").read_text())
    assert sorted(p.name for p in pv.iterdir()) == [
        "average.exr", "average.png", "filtered.exr", "filtered.png", "progress.json"]


def test_a_reference_of_another_size_is_noted_not_fatal(tmp_path):
    s = synthetic_stack(k=2, h=10, w=12, seed=1)
    shiftstack.save_stack(s, tmp_path / "s")
    write_rgb(tmp_path / "s" / "reference.exr", np.zeros((5, 5, 3), np.float32))
    rec = update_preview(tmp_path / "s", mode="shift")
    assert rec["metrics"] is None and "reference is 5x5" in rec["note"]


def test_watch_follows_frames_as_they_arrive(tmp_path):
    s = synthetic_stack(k=3, h=12, w=12, seed=2)
    d = tmp_path / "s"
    counts = []

    def writer():
        for n in (1, 2, 3):
            sub = s.subset(list(range(n)))
            sub.metadata["frames_planned"] = 3
            shiftstack.save_stack(sub, d)
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:
                rec = read_progress(d)
                if rec and rec["frames_done"] == n:
                    counts.append(n)
                    break
                time.sleep(0.05)

    t = threading.Thread(target=writer)
    t.start()
    updates = watch(d, interval=0.05, timeout=120, log=lambda m: None)
    t.join()
    assert counts == [1, 2, 3]
    assert updates >= 3
    assert [h["frames"] for h in read_progress(d)["history"]] == [1, 2, 3]


def test_watch_once_from_the_command_line(tmp_path):
    s = synthetic_stack(k=2, h=8, w=8, seed=2)
    shiftstack.save_stack(s, tmp_path / "s")
    r = subprocess.run([sys.executable, "-m", "shiftstack", "watch", str(tmp_path / "s"), "--once"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "2/2 frames" in r.stderr
    r = subprocess.run([sys.executable, "-m", "shiftstack", "watch", str(tmp_path / "none"), "--once"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "not a stack directory" in r.stderr


def test_ensemble_previews_blend_once_the_frames_split_into_halves(tmp_path):
    """Mode ensemble's previews: mode adaptive's image (with a note) while the frames cannot
    be split into two halves of two, the ensemble's, with its own error estimate, after."""
    s = synthetic_stack(k=4, h=14, w=12, seed=5)
    d = tmp_path / "s"
    shiftstack.save_stack(s.subset([0, 1, 2]), d)
    rec = update_preview(d, mode="ensemble", members=["average", "adaptive"], error=True)
    assert rec["params"]["mode"] == "adaptive" and "even number of frames" in rec["note"]
    np.testing.assert_array_equal(rgb(d / "preview" / "filtered.exr"),
                                  shiftstack.denoise(s.subset([0, 1, 2]), mode="adaptive").hdr)
    shiftstack.save_stack(s, d)
    rec = update_preview(d, mode="ensemble", members=["average", "adaptive"], error=True)
    want = shiftstack.denoise(shiftstack.load_stack(d), mode="ensemble",
                              members=["average", "adaptive"])
    assert rec["params"]["mode"] == "ensemble" and "note" not in rec
    np.testing.assert_array_equal(rgb(d / "preview" / "filtered.exr"), want.hdr)
    assert rec["estimated_relmse"] == pytest.approx(want.error.relmse, rel=1e-6)


def test_watch_takes_mode_ensemble_and_its_members(tmp_path):
    s = synthetic_stack(k=4, h=8, w=8, seed=2)
    shiftstack.save_stack(s, tmp_path / "s")
    cmd = [sys.executable, "-m", "shiftstack", "watch", str(tmp_path / "s"), "--once"]
    r = subprocess.run([*cmd, "--mode", "ensemble", "--members", "average,adaptive"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert read_progress(tmp_path / "s")["params"]["mode"] == "ensemble"
    r = subprocess.run([*cmd, "--members", "average"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "mode ensemble's" in r.stderr

@pytest.mark.render
def test_render_preview_measures_every_frame_count(tmp_path):
    d = tmp_path / "r"
    r = subprocess.run([sys.executable, "-m", "shiftstack", "render", "cornell", "--frames", "3",
                        "--spp", "2", "--width", "32", "--reference-spp", "48", "--out", str(d),
                        "--preview", "--no-progress"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    rec = read_progress(d)
    assert rec["frames_done"] == rec["frames_planned"] == 3
    assert [h["frames"] for h in rec["history"]] == [1, 2, 3]
    assert all(h["metrics"] and "flip" in h["metrics"]["filtered"] for h in rec["history"])
    want = shiftstack.denoise(shiftstack.load_stack(d))
    np.testing.assert_array_equal(rgb(d / "preview" / "filtered.exr"), want.hdr)

"""`render --until` (docs/error.md): its rules, its bad input, stopping, resuming and the
previews it writes."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

import shiftstack
from shiftstack.preview import update_preview
from shiftstack.until import Until, parse_until

from conftest import synthetic_stack


def test_parse_until():
    assert parse_until(["relmse=0.01"]) == Until(relmse=0.01)
    assert parse_until(["relmse=0.01,time=30"]) == Until(relmse=0.01, seconds=30.0)
    assert parse_until(["time=5", "relmse=1e-3"]) == Until(relmse=1e-3, seconds=5.0)
    for bad, why in [("relmse=0", "> 0"), ("relmse=-1", "> 0"), ("relmse=nan", "> 0"),
                     ("time=inf", "> 0"), ("relmse=x", "not a number"),
                     ("flip=0.1", "expected relmse=X or time=S"), ("relmse", "expected"),
                     ("relmse=0.1,relmse=0.2", "twice"), ("", "needs")]:
        with pytest.raises(ValueError, match=why):
            parse_until([bad])


def test_previews_carry_the_estimate_from_two_frames_on(tmp_path):
    shiftstack.save_stack(synthetic_stack(k=1, h=16, w=16), tmp_path / "one")
    rec = update_preview(tmp_path / "one", error=True)
    assert rec["estimated_relmse"] is None and "error" not in rec["files"]
    shiftstack.save_stack(synthetic_stack(k=4, h=16, w=16), tmp_path / "four")
    rec = update_preview(tmp_path / "four", error=True)
    assert rec["estimated_relmse"] > 0 and rec["estimated_relmse_bound"] >= rec["estimated_relmse"]
    assert rec["history"][-1]["estimated_relmse"] == rec["estimated_relmse"]
    for f in ("error.png", "error.exr"):
        assert (tmp_path / "four" / "preview" / f).is_file()
    assert update_preview(tmp_path / "four")["estimated_relmse"] is None


def _render(out, *extra, env=None):
    cmd = [sys.executable, "-m", "shiftstack", "render", "cornell", "--spp", "2", "--width",
           "24", "--pixel-filter", "box", "--out", str(out), "--no-progress", *extra]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env)


@pytest.mark.parametrize("args, why", [
    (["--until", "relmse=0"], "must be a finite number > 0"),
    (["--until", "relmse=0.1", "--frames", "8"], "bound it with --max-frames"),
    (["--until", "relmse=0.1", "--offsets", "hammersley"], "one side of the pixel"),
    (["--until", "relmse=0.1", "--max-frames", "3"], "at least 4 frames"),
    (["--max-frames", "8"], "bounds a render with --until"),
])
def test_bad_until_is_refused_before_rendering(tmp_path, args, why):
    p = _render(tmp_path / "s", *args)
    assert p.returncode == 2 and why in p.stderr, p.stderr
    assert not (tmp_path / "s").exists()


@pytest.mark.render
def test_until_stops_at_the_target_resumes_and_survives_a_kill(tmp_path):
    out = tmp_path / "s"
    loose = _render(out, "--until", "relmse=10", "--max-frames", "8")
    assert loose.returncode == 0, loose.stderr
    assert "4 frames rendered" in loose.stdout and "stopped: estimated relMSE" in loose.stdout
    m = json.loads((out / "stack.json").read_text())
    assert m["stopped"]["frames"] == 4 and m["render"]["offsets"] == "progressive"
    assert json.loads((out / "preview" / "progress.json").read_text())["estimated_relmse"] > 0

    # a target it cannot reach: killed after two more frames, then resumed to the bound
    env = dict(os.environ, SHIFTSTACK_TEST_KILL_AFTER_FRAMES="2")
    killed = _render(out, "--until", "relmse=1e-9", "--max-frames", "8", env=env)
    assert killed.returncode == -9
    assert shiftstack.load_stack(out).frames == 6
    resumed = _render(out, "--until", "relmse=1e-9", "--max-frames", "8")
    assert resumed.returncode == 0, resumed.stderr
    assert "2 frames rendered, 6 skipped" in resumed.stdout and "not reached" in resumed.stdout
    m = json.loads((out / "stack.json").read_text())
    assert "stopped" not in m and len(m["frames"]) == 8

    # a time budget already spent stops before the next frame
    timed = _render(out, "--until", "time=1e-6", "--max-frames", "12")
    assert timed.returncode == 0, timed.stderr
    assert "0 frames rendered, 8 skipped" in timed.stdout and "of rendering" in timed.stdout


def test_the_viewer_offers_the_error_heat_map(tmp_path):
    from shiftstack.viewer.server import Viewer

    shiftstack.save_stack(synthetic_stack(k=4, h=16, w=16), tmp_path / "s")
    v = Viewer(tmp_path / "s", update=False)
    update_preview(tmp_path / "s")
    assert v.state()["images"]["error"] is False
    update_preview(tmp_path / "s", error=True)
    state = v.state()
    assert state["images"]["error"] is True
    assert state["progress"]["estimated_relmse"] > 0
    assert v.image_path("error").name == "error_map.exr"
    update_preview(tmp_path / "s")  # without the estimate: none of an older one is left
    assert v.state()["images"]["error"] is False

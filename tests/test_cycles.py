"""Blender Cycles as a second renderer (through the optional `bpy` package): a tiny scene
built here, rendered into a stack, and the offset convention checked against Mitsuba's."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import shiftstack
from shiftstack.render.cycles import bpy_python

from conftest import quadrant_scene

BPY = bpy_python()
pytestmark = [
    pytest.mark.skipif(BPY is None, reason="no Python with bpy (Blender as a module): `make "
                                           "cycles` creates .venv-blender with it (CPython 3.11)"),
    pytest.mark.slow,
]

MAKE_SCENE = quadrant_scene()

RENDER_SHIFTS = textwrap.dedent("""
    import sys, json, numpy as np
    from shiftstack.render.cycles import CyclesRenderer
    r = CyclesRenderer(sys.argv[1], threads=1)
    out = {}
    for name, off in {"x+": (0.5, 0.0), "x-": (-0.5, 0.0), "y+": (0.0, 0.5), "y-": (0.0, -0.5)}.items():
        c = r.render_color(off, 64, [1])
        out[name] = [float(c[20, 15].mean()), float(c[15, 20].mean())]
    print(json.dumps(out))
""")


@pytest.fixture(scope="module")
def blend(tmp_path_factory):
    p = tmp_path_factory.mktemp("blend") / "quadrant.blend"
    r = subprocess.run([BPY, "-c", MAKE_SCENE, str(p)], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0 and p.is_file(), r.stderr[-2000:]
    return p


def test_offsets_move_the_image_the_documented_way(blend):
    r = subprocess.run([sys.executable, "-c", RENDER_SHIFTS, str(blend)], capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    v = json.loads(r.stdout.strip().splitlines()[-1])
    # Pixel (x=15, y=20) is left of the vertical edge at x = 16: a shift to +x shows it
    # half of the bright side. Pixel (x=20, y=15) is above the horizontal edge at y = 16:
    # a shift to +y (down) does the same.
    assert v["x+"][0] > 0.3 and v["x-"][0] < 0.05, v
    assert v["y+"][1] > 0.3 and v["y-"][1] < 0.05, v


def test_render_a_stack_with_cycles(tmp_path, blend):
    d = tmp_path / "stack"
    r = subprocess.run([sys.executable, "-m", "shiftstack", "render", str(blend), "--frames", "4",
                        "--spp", "4", "--width", "24", "--out", str(d), "--render-threads", "1",
                        "--pixel-filter", "box", "--no-progress"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "4 frames rendered" in r.stdout and "cycles-cpu" in r.stdout
    s = shiftstack.load_stack(d)
    assert s.frames == 4 and (s.height, s.width) == (24, 24)
    m = json.loads((d / "stack.json").read_text())
    assert m["renderer"]["name"] == "cycles"
    assert m["render"]["pixel_filter"] == "box" and m["scene"]["pixel_filter"] == "BOX 1 px"
    assert len({f["seed"] for f in m["frames"]}) == 4
    assert np.isfinite(s.color).all() and np.isfinite(s.albedo).all()
    hit = np.isfinite(s.depth)
    assert hit.any() and (~hit).any()  # the plane, and the background as misses
    # Cycles' denoising albedo of an emissive surface includes its emission (0.5 + 1).
    assert (s.albedo[hit] > 0.3).all() and np.median(s.albedo[~hit]) == 0.0  # edges: partial
    assert np.median(np.linalg.norm(s.normal[hit], axis=-1)) == pytest.approx(1.0, abs=1e-3)
    assert not np.array_equal(s.color[0], s.color[1])
    res = shiftstack.denoise(s, mode="shift")
    assert np.isfinite(res.hdr).all()


def test_cycles_on_a_cluster_equals_a_local_cycles_render(tmp_path, blend):
    pytest.importorskip("dask.distributed")
    base = [sys.executable, "-m", "shiftstack", "render", str(blend), "--frames", "3", "--spp", "4",
            "--width", "20", "--render-threads", "1", "--no-progress"]
    for name, extra in (("local", []), ("cluster", ["--cluster", "local:2", "--transfer", "send"])):
        r = subprocess.run([*base, "--out", str(tmp_path / name), *extra], capture_output=True,
                           text=True, timeout=600)
        assert r.returncode == 0, r.stderr[-2000:]
    a, b = shiftstack.load_stack(tmp_path / "local"), shiftstack.load_stack(tmp_path / "cluster")
    for name in ("color", "albedo", "normal", "depth"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


RENDER_WINDOW = textwrap.dedent("""
    import sys, json, numpy as np
    from shiftstack.render.cycles import CyclesRenderer
    r = CyclesRenderer(sys.argv[1], threads=1)
    whole = r.render_frame((0.0, 0.0), 16, [3])
    part = r.render_frame((0.0, 0.0), 16, [3], crop=(10, 12, 27, 30))
    again = r.render_frame((0.0, 0.0), 4, [3])
    out = {"inside": part.color[12:30, 10:27].tolist(), "whole": whole.color[12:30, 10:27].tolist(),
           "depth_inside": part.depth[12:30, 10:27].tolist(),
           "outside": float(np.abs(part.color).sum() - np.abs(part.color[12:30, 10:27]).sum()),
           "again_min_depth": float(again.depth.min())}
    print(json.dumps(out))
""")


def test_a_window_renders_through_the_render_border(blend):
    """Every pixel of the window is rendered (the quadrant's light where the whole frame has
    it, the floor's depth everywhere), nothing outside it, and the next whole frame is whole
    again."""
    r = subprocess.run([sys.executable, "-c", RENDER_WINDOW, str(blend)], capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    v = json.loads(r.stdout.strip().splitlines()[-1])
    inside, whole = np.array(v["inside"]), np.array(v["whole"])
    assert (np.array(v["depth_inside"]) > 0).all()
    lit = whole.mean(-1) > 0.5
    assert lit.any() and (~lit).any()
    np.testing.assert_array_equal(inside.mean(-1) > 0.5, lit)
    assert v["outside"] == 0.0 and v["again_min_depth"] > 0

"""`--pixel-filter box`: each sample counts in its own pixel, whatever filter the scene names,
so that the noise of neighbouring pixels is independent (what OIDN is made for)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import shipped_scenes

pytest.importorskip("mitsuba")


def _lag1(a: np.ndarray, b: np.ndarray) -> float:
    """Correlation of the noise (the difference of two independent renders) between
    adjacent pixels. The noise is clipped to its 5th and 95th percentiles first: a few
    bright paths would otherwise decide the estimate."""
    e = (a - b).mean(axis=-1).astype(np.float64)
    e = np.clip(e, *np.percentile(e, [5, 95]))
    e -= e.mean()
    pairs = (e[:, 1:] * e[:, :-1]).mean() + (e[1:] * e[:-1]).mean()
    return float(pairs / 2 / (e * e).mean())


def _noise_correlation(pixel_filter: str) -> tuple[float, str]:
    from shiftstack.render.mitsuba.driver import MitsubaRenderer

    r = MitsubaRenderer("cornell", width=64, pixel_filter=pixel_filter, threads=1)
    a, b = (r.render_color((0.0, 0.0), 2, [seed]) for seed in (1, 2))
    return _lag1(a, b), r.scene_info["pixel_filter"]


def test_a_box_filter_makes_the_noise_of_neighbouring_pixels_independent():
    lag_scene, name_scene = _noise_correlation("scene")
    lag_box, name_box = _noise_correlation("box")
    assert (name_scene, name_box) == ("GaussianFilter", "BoxFilter")
    # Mitsuba's cornell box splats each sample with a Gaussian over its neighbours.
    assert lag_scene > 0.2, lag_scene
    assert abs(lag_box) < 0.05, lag_box


def test_a_box_filter_in_an_xml_scene_finds_its_files_and_restores_the_resolver():
    import mitsuba as mi

    from shiftstack.render.mitsuba.driver import MitsubaRenderer

    scenes = shipped_scenes()
    xml = scenes / "staircase2" / "scene.xml" if scenes else None
    if xml is None or not xml.is_file():
        pytest.skip("scenes/staircase2 not present (set SHIFTSTACK_SCENES)")
    r = MitsubaRenderer(str(xml), width=16, pixel_filter="box")
    before = [str(mi.file_resolver()[i]) for i in range(len(mi.file_resolver()))]
    assert r.scene_info["pixel_filter"] == "BoxFilter"
    assert str(xml.parent.resolve()) not in before  # the scene's folder was only lent
    # Its meshes and textures loaded: the frame sees the staircase, not an empty scene.
    f = r.render_frame((0.0, 0.0), 2, [1])
    assert np.isfinite(f.color).all() and (f.depth > 0).mean() > 0.9
    shipped = MitsubaRenderer(str(xml), width=16)
    assert shipped.scene_info["pixel_filter"] == "TentFilter"


def test_a_scene_that_is_not_xml_is_a_clean_error_with_a_box_filter(tmp_path):
    bad = tmp_path / "bad.xml"
    bad.write_text("<scene version='3.0.0'><sensor>")
    r = subprocess.run([sys.executable, "-m", "shiftstack", "render", str(bad), "--out",
                        str(tmp_path / "o"), "--pixel-filter", "box"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "not valid XML" in r.stderr and str(bad) in r.stderr
    assert not (tmp_path / "o" / "stack.json").exists()


def _render(out, *extra):
    return subprocess.run([sys.executable, "-m", "shiftstack", "render", "grille", "--frames",
                           "2", "--spp", "1", "--width", "16", "--out", str(out),
                           "--no-progress", *extra], capture_output=True, text=True, timeout=600)


def test_the_pixel_filter_is_recorded_and_a_resume_must_ask_for_the_same(tmp_path):
    d = tmp_path / "s"
    r = _render(d, "--pixel-filter", "box")
    assert r.returncode == 0, r.stderr
    m = json.loads((d / "stack.json").read_text())
    assert m["render"]["pixel_filter"] == "box"
    assert m["scene"]["pixel_filter"] == "BoxFilter"
    before = (d / "frame_0000.exr").read_bytes()
    other = _render(d)
    assert other.returncode == 2
    assert "pixel_filter 'box' -> 'scene'" in other.stderr
    assert (d / "frame_0000.exr").read_bytes() == before
    assert json.loads((d / "stack.json").read_text()) == m


def test_a_manifest_that_names_no_pixel_filter_was_rendered_with_the_scenes():
    from shiftstack.render.base import RenderPlan

    plan = RenderPlan("grille", 2, 1, "hammersley", 16, 16, 0)
    old = {"scene": "grille", "frames": 2, "spp": 1, "offsets": "hammersley", "width": 16,
           "height": 16, "seed": 0}
    assert plan.same_frames(old) == []
    box = RenderPlan("grille", 2, 1, "hammersley", 16, 16, 0, pixel_filter="box")
    assert box.same_frames(old) == ["pixel_filter"]


def test_an_unknown_pixel_filter_is_refused():
    from shiftstack.render.mitsuba.driver import MitsubaRenderer

    with pytest.raises(ValueError, match="pixel filter must be one of scene, box"):
        MitsubaRenderer("cornell", width=8, pixel_filter="gaussian")

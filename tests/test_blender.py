"""The Blender extension, headless in the `bpy` environment of `make cycles`: built by
`make blender-extension`, installed with Blender's own extension installer, its Render
stack operator makes the frames and the denoised image that `shiftstack render
--renderer cycles` and `shiftstack denoise` make of the same file, resumes a cancelled
render, leaves the scene's settings as they were, and reports what to fix."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import shiftstack
from shiftstack.io.exr import read_channels
from shiftstack.render.cycles import bpy_python

from conftest import REPO, quadrant_scene

BPY = bpy_python()
pytestmark = [
    pytest.mark.skipif(BPY is None, reason="no Python with bpy (Blender as a module): `make "
                                           "cycles` creates .venv-blender with it (CPython 3.11)"),
    pytest.mark.slow,
]

MAKE_SCENE = quadrant_scene(48, 32)

# Installs the extension, then: a render cancelled after two frames and resumed by the
# operator; the scene's settings before and after; the cases that must be reported.
RUN = textwrap.dedent("""
    import sys, json, importlib, bpy
    zip_path, blend, tmp = sys.argv[1:4]
    bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                             enable_on_install=True)
    ext = importlib.import_module("bl_ext.user_default.shiftstack")
    out = {}
    def attempt(name, **props):
        for k, v in props.items():
            setattr(bpy.context.scene.shiftstack, k, v)
        try:
            out[name] = ["ok", sorted(bpy.ops.shiftstack.render_stack())]
        except RuntimeError as e:
            out[name] = ["error", " ".join(str(e).split())]
    def settings():
        sc = bpy.context.scene
        return [sc.cycles.samples, sc.cycles.seed, sc.cycles.use_denoising, sc.render.filepath,
                sc.camera.data.shift_x, sc.camera.data.shift_y, sc.render.resolution_x]
    bpy.ops.wm.open_mainfile(filepath=blend)
    sc = bpy.context.scene
    s = sc.shiftstack
    s.frames, s.spp, s.threads, s.folder = 4, 4, 1, tmp + "/resumed"
    before = settings()
    r = ext.StackRender(bpy.context)
    r.step(); r.step(); r.finish()
    with open(tmp + "/resumed/stack.json") as f:
        out["cancelled_frames"] = len(json.load(f)["frames"])
    attempt("resume")
    out["settings_kept"] = before == settings()
    import shutil
    shutil.copy(tmp + "/resumed/denoised.exr", tmp + "/resumed-adaptive.exr")
    s.mode = "shift"
    out["denoise_shift"] = sorted(bpy.ops.shiftstack.denoise_stack())
    s.mode = "adaptive"
    import time, urllib.request
    out["view"] = sorted(bpy.ops.shiftstack.view_stack())
    url, page = None, ""
    if ext.VIEWERS:
        port = ext.VIEWERS[-1].args[ext.VIEWERS[-1].args.index("--port") + 1]
        url = f"http://127.0.0.1:{port}/"
        for _ in range(100):
            try:
                page = urllib.request.urlopen(url, timeout=2).read().decode()
                break
            except OSError:
                time.sleep(0.2)
        ext.VIEWERS.pop().terminate()
    out["viewer_page"] = "shiftstack" in page.lower()
    out["image"] = [i.name for i in bpy.data.images]
    attempt("other_settings", spp=8)
    s.spp = 4
    attempt("unwritable", folder=blend + "/stack")
    s.folder = tmp + "/x"
    sc.render.engine = "BLENDER_WORKBENCH"
    attempt("not_cycles")
    sc.render.engine = "CYCLES"
    sc.camera = None
    attempt("no_camera")
    print("CASES " + json.dumps(out))
""")


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("blender")
    r = subprocess.run(["make", "-C", str(REPO), "blender-extension", f"DIST={tmp}"],
                       capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    (zip_path,) = tmp.glob("shiftstack_blender-*.zip")
    blend = tmp / "quadrant.blend"
    home = tmp / "home"  # Blender's user folders (the installed extension) stay in here
    home.mkdir()
    # BROWSER: the viewer's page is fetched by the test, not opened in a browser.
    env = {"HOME": str(home), "PATH": "/usr/bin:/bin", "BROWSER": "true"}
    r = subprocess.run([BPY, "-c", MAKE_SCENE, str(blend)], capture_output=True, text=True,
                       timeout=300, env=env)
    assert r.returncode == 0 and blend.is_file(), r.stderr[-2000:]
    r = subprocess.run([BPY, "-c", RUN, str(zip_path), str(blend), str(tmp)],
                       capture_output=True, text=True, timeout=900, env=env)
    line = next((x for x in r.stdout.splitlines() if x.startswith("CASES ")), None)
    assert r.returncode == 0 and line, r.stdout[-3000:] + r.stderr[-3000:]
    return tmp, blend, json.loads(line[6:]), r.stdout


def test_the_extension_zip_has_its_manifest_and_wheels(built):
    import zipfile

    tmp, _, _, _ = built
    (zip_path,) = tmp.glob("shiftstack_blender-*.zip")
    names = zipfile.ZipFile(zip_path).namelist()
    assert "blender_manifest.toml" in names and "__init__.py" in names
    wheels = [n for n in names if n.startswith("wheels/")]
    assert any("shiftstack-" in n and "abi3" in n for n in wheels)
    for dep in ("openexr", "pillow", "tqdm"):
        assert any(dep in n.lower() for n in wheels), dep
    manifest = zipfile.ZipFile(zip_path).read("blender_manifest.toml").decode()
    assert all(f'"./{w}"' in manifest for w in wheels)


def test_render_stack_equals_the_command_line(built, tmp_path):
    tmp, blend, cases, stdout = built
    assert cases["cancelled_frames"] == 2 and cases["resume"] == ["ok", ["FINISHED"]]
    assert "2 frames rendered, 2 resumed" in stdout
    assert cases["settings_kept"] and "shiftstack denoised" in cases["image"]
    cli = tmp_path / "cli"
    r = subprocess.run([sys.executable, "-m", "shiftstack", "render", str(blend), "--frames", "4",
                        "--spp", "4", "--render-threads", "1", "--out", str(cli), "--no-progress"],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    r = subprocess.run([sys.executable, "-m", "shiftstack", "denoise", str(cli), "--out",
                        str(cli / "denoised.exr"), "--no-progress"], capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    ext, want = shiftstack.load_stack(tmp / "resumed"), shiftstack.load_stack(cli)
    for name in ("color", "albedo", "normal", "depth", "offsets"):
        np.testing.assert_array_equal(getattr(ext, name), getattr(want, name), err_msg=name)
    a, b = read_channels(tmp / "resumed-adaptive.exr"), read_channels(cli / "denoised.exr")
    for c in "RGB":
        np.testing.assert_array_equal(a[c], b[c])
    assert Path(tmp / "resumed" / "denoised.png").is_file()


def test_denoise_stack_uses_the_panels_settings(built, tmp_path):
    tmp, _, cases, _ = built
    assert cases["denoise_shift"] == ["FINISHED"]
    want = tmp_path / "shift.exr"
    r = subprocess.run([sys.executable, "-m", "shiftstack", "denoise", str(tmp / "resumed"),
                        "--mode", "shift", "--out", str(want), "--no-progress"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    a, b = read_channels(tmp / "resumed" / "denoised.exr"), read_channels(want)
    for c in "RGB":
        np.testing.assert_array_equal(a[c], b[c])


def test_view_in_browser_serves_the_stack(built):
    _, _, cases, _ = built
    assert cases["view"] == ["FINISHED"] and cases["viewer_page"]


@pytest.mark.parametrize("case, says", [
    ("other_settings", "holds a render with other settings (spp 4 -> 8)"),
    ("unwritable", "cannot write the stack folder"),
    ("not_cycles", "the render engine is BLENDER_WORKBENCH"),
    ("no_camera", "the scene has no camera"),
])
def test_what_to_fix_is_reported(built, case, says):
    _, _, cases, _ = built
    kind, message = cases[case]
    assert kind == "error" and says in message and "Traceback" not in message

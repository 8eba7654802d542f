from __future__ import annotations

import importlib.util
import os
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))

import shiftstack  # noqa: E402

HAVE_MITSUBA = importlib.util.find_spec("mitsuba") is not None
REPO = Path(__file__).resolve().parents[1]


def shipped_scenes() -> Path | None:
    """Third-party scenes: the first folder of $SHIFTSTACK_SCENES, else the project's own
    `scenes/`."""
    env = os.environ.get("SHIFTSTACK_SCENES")
    for p in ([Path(env.split(os.pathsep)[0])] if env else []) + [REPO / "scenes"]:
        if p.is_dir():
            return p
    return None


def synthetic_stack(k=4, h=12, w=14, seed=0, offsets="hammersley", features="edges"):
    """A noisy stack with an albedo edge, a depth step, a normal crease, misses (depth 0
    and inf) and a firefly."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    base = np.where(xx < w // 2, 0.7, 0.15)[..., None] * np.array([1.0, 0.8, 0.6])
    color = (base[None] * (0.6 + 0.8 * rng.random((k, h, w, 3)))).astype(np.float32)
    color[k // 2, h // 2, w // 3] = [80.0, 60.0, 40.0]  # firefly
    albedo = np.broadcast_to(np.where(xx < w // 2, 0.7, 0.2)[..., None], (k, h, w, 3)).copy()
    albedo += 0.0005 * rng.random((k, h, w, 3))
    normal = np.zeros((k, h, w, 3))
    normal[..., 2] = 1.0
    crease = yy > (2 * h) // 3
    normal[:, crease] = [0.0, 0.6, 0.8]
    normal += 0.01 * rng.standard_normal((k, h, w, 3))
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    depth = np.where(yy < h // 2, 3.0, 3.2) + 0.001 * rng.random((k, h, w))
    depth[:, 0, -1] = np.inf
    depth[:, 1, -1] = 0.0
    if features == "flat":
        albedo[:] = 0.5
        normal[:] = [0.0, 0.0, 1.0]
        depth[:] = 2.0
    offs = shiftstack.make_offsets(offsets, k)
    return shiftstack.Stack(color, albedo.astype(np.float32), normal.astype(np.float32),
                            depth.astype(np.float32), offs)


@pytest.fixture
def stack():
    return synthetic_stack()


def pytest_collection_modifyitems(config, items):
    skip = pytest.mark.skip(reason="mitsuba is not installed (pip install mitsuba)")
    for item in items:
        if "render" in item.keywords and not HAVE_MITSUBA:
            item.add_marker(skip)


def quadrant_scene(width: int = 32, height: int = 32) -> str:
    """A bpy script that saves (to argv[1]) a .blend for Cycles: a camera looking down -Z
    at an emissive quadrant (x > 0, y < 0 in the world, the bottom-right of the image) on a
    black background, a grey floor for the AOVs, `width` x `height` pixels."""
    return textwrap.dedent(f"""
        import sys, bpy
        bpy.ops.wm.read_factory_settings(use_empty=True)
        sc = bpy.context.scene
        sc.render.engine = "CYCLES"
        cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
        sc.collection.objects.link(cam)
        sc.camera = cam
        cam.location = (0.0, 0.0, 5.0)
        cam.data.lens = 50
        sc.render.resolution_x, sc.render.resolution_y = {width}, {height}
        world = bpy.data.worlds.new("w")
        world.use_nodes = True
        world.node_tree.nodes["Background"].inputs["Color"].default_value = (0, 0, 0, 1)
        sc.world = world
        mat = bpy.data.materials.new("light")
        mat.use_nodes = True
        bsdf = mat.node_tree.nodes["Principled BSDF"]
        bsdf.inputs["Base Color"].default_value = (0.5, 0.5, 0.5, 1)
        bsdf.inputs["Emission Color"].default_value = (1, 1, 1, 1)
        bsdf.inputs["Emission Strength"].default_value = 1.0
        bpy.ops.mesh.primitive_plane_add(size=10, location=(5.0, -5.0, 0.0))
        bpy.context.active_object.data.materials.append(mat)
        bpy.ops.wm.save_as_mainfile(filepath=sys.argv[1])
    """)

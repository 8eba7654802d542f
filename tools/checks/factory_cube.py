"""Blender's factory scene (the default cube, camera and light) saved as a .blend for
Cycles: the "easy image" of docs/adaptive.md's known weaknesses. Run it with a Python that
has `bpy` (`make cycles` makes one):

    .venv/bin/shiftstack-bpy-python tools/checks/factory_cube.py out/cube.blend
    shiftstack render out/cube.blend --width 96 --frames 4 --spp 4 --reference-spp 256 --out out/cube96
"""

import sys

import bpy

bpy.ops.wm.read_factory_settings()
bpy.context.scene.render.engine = "CYCLES"
bpy.ops.wm.save_as_mainfile(filepath=sys.argv[-1])

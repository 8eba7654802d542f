"""The scene open in a running Blender, rendered in that process: the renderer of the Blender
extension. It applies the worker's own settings (`worker.configure`, `worker.render_to`), so
its frames are those `shiftstack render scene.blend` makes of the same file, and it puts
every setting it touched back after each frame, so the user's scene is left as it was.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from ...errors import RenderError
from ..base import Crop
from . import worker
from .driver import Choice, CyclesFrames

__all__ = ["LiveCyclesRenderer", "scene_problem"]

#: The settings `worker.configure` and `worker.render_to` change, as (owner, attribute);
#: the owners are looked up on the scene. Restored in this order (the EXR's media type
#: before its format).
_TOUCHED = (
    ("render", "engine"), ("render", "threads_mode"), ("render", "threads"),
    ("render", "resolution_x"), ("render", "resolution_y"), ("render", "resolution_percentage"),
    ("render", "pixel_aspect_x"), ("render", "pixel_aspect_y"), ("render", "filepath"),
    ("image_settings", "media_type"), ("image_settings", "file_format"),
    ("image_settings", "color_depth"), ("image_settings", "exr_codec"),
    ("cycles", "device"), ("cycles", "use_denoising"), ("cycles", "use_animated_seed"),
    ("cycles", "samples"), ("cycles", "seed"),
    ("view_layer", "use_pass_z"), ("view_layer_cycles", "denoising_store_passes"),
    ("camera", "shift_x"), ("camera", "shift_y"),
    ("render", "use_border"), ("render", "use_crop_to_border"), ("render", "border_min_x"),
    ("render", "border_max_x"), ("render", "border_min_y"), ("render", "border_max_y"),
)


def scene_problem(bpy: Any) -> str | None:
    """What stops the current scene from being rendered as a stack, in words a user can act
    on; None where nothing does."""
    sc = bpy.context.scene
    if sc.camera is None:
        return "the scene has no camera: add one and make it the scene's camera"
    if sc.camera.type != "CAMERA":
        return f"the scene's camera {sc.camera.name!r} is not a camera object"
    if sc.render.engine != "CYCLES":
        return (f"the render engine is {sc.render.engine}: shiftstack renders stacks with "
                "Cycles (Render Properties > Render Engine)")
    return None


def _owners(bpy: Any) -> dict[str, Any]:
    sc = bpy.context.scene
    return {"render": sc.render, "image_settings": sc.render.image_settings, "cycles": sc.cycles,
            "view_layer": bpy.context.view_layer,
            "view_layer_cycles": bpy.context.view_layer.cycles, "camera": sc.camera.data}


@contextmanager
def kept_settings(bpy: Any) -> Iterator[None]:
    """Puts back every setting of `_TOUCHED` that the block changes."""
    owners = _owners(bpy)
    saved = [(owners[o], a, getattr(owners[o], a)) for o, a in _TOUCHED if hasattr(owners[o], a)]
    try:
        yield
    finally:
        for owner, attr, value in saved:
            if getattr(owner, attr) != value:
                setattr(owner, attr, value)


class LiveCyclesRenderer(CyclesFrames):
    """The current scene of this Blender, rendered with Cycles on the CPU in this process."""

    def __init__(self, bpy: Any, *, width: int | None = None, height: int | None = None,
                 threads: int | None = None) -> None:
        problem = scene_problem(bpy)
        if problem is not None:
            raise RenderError(problem)
        self.bpy, self.threads = bpy, threads
        self._size = (width, height)
        with kept_settings(bpy):
            reply = worker.configure(bpy, width, height, threads)
        self.width, self.height = int(reply["width"]), int(reply["height"])
        self.version = reply["version"]
        self._base = reply["base_shift"]
        path = bpy.data.filepath
        name = Path(path).stem if path else bpy.context.scene.name
        self.scene_info = ({"name": name, "kind": "file", "path": str(Path(path).resolve()),
                            "integrator": "cycles"} if path else
                           {"name": name, "kind": "unsaved", "integrator": "cycles"})
        self.scene_info["pixel_filter"] = reply["pixel_filter"]
        self.choice = Choice("cycles-cpu", "Blender Cycles on the CPU, in this Blender")
        self._tmp = Path(tempfile.mkdtemp(prefix="shiftstack-live-"))

    def _render_file(self, shift: tuple[float, float], spp: int, seed: int, out: Path,
                     border: Crop | None = None) -> None:
        bpy = self.bpy
        with kept_settings(bpy):
            worker.configure(bpy, *self._size, self.threads)
            worker.render_to(bpy, shift, spp, seed, self._base, os.fspath(out), border)

    def close(self) -> None:
        shutil.rmtree(getattr(self, "_tmp", ""), ignore_errors=True)

    def __del__(self) -> None:
        self.close()

"""Rendering sub-pixel-shifted frames with Blender Cycles (`--renderer cycles`).

Blender's Python module `bpy` pins its own numpy (1.26 for bpy 5.0.1) and bundles its own
libraries, so it does not live in shiftstack's environment: a worker process
(`cycles_worker.py`) runs in a Python that has `bpy`, found as, in order,
`$SHIFTSTACK_BPY_PYTHON`, this Python if it has `bpy`, or `.venv-blender/bin/python` of
this checkout (`make cycles` creates it). The worker renders each frame into a multilayer
EXR with the Combined, Depth and denoising (albedo, normal) passes; this process reads it
back with the `cycles` import layout (background depth 1e10 becomes a miss).

The renderer has the interface of `mitsuba.driver.MitsubaRenderer`. A frame's offset
(ox, oy) in pixels moves the camera's lens shift by (ox, -oy) / max(width, height):
Blender's shift is in units of the larger image side, with y up, so that the frame's
pixel (x, y) integrates the footprint centred at (x + 0.5 + ox, y + 0.5 + oy) of the
unshifted image, as with Mitsuba (checked by `tests/test_cycles.py`). One Cycles seed per
frame; Cycles' denoiser is off.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ...errors import DependencyError, RenderError
from ...io.exr import read_all_channels
from ...io.importers import detect_layout, layout_arrays
from ..base import Crop, Frame, FrameOffset, check_pixel_filter, render_seed

__all__ = ["CyclesFrames", "CyclesRenderer", "bpy_python"]

_WORKER = Path(__file__).with_name("worker.py")
#: The environment variable naming a Python that can `import bpy`.
BPY_PYTHON_ENV = "SHIFTSTACK_BPY_PYTHON"
#: The command looked for on PATH and next to this interpreter (`make cycles` links it into
#: the project's .venv/bin).
BPY_PYTHON_COMMAND = "shiftstack-bpy-python"


def bpy_python() -> str | None:
    """A Python interpreter that can `import bpy`: $SHIFTSTACK_BPY_PYTHON, this interpreter
    where it has bpy, or the command `shiftstack-bpy-python` on PATH or beside this
    interpreter; None where there is none."""
    env = os.environ.get(BPY_PYTHON_ENV)
    if env:
        return env
    if importlib.util.find_spec("bpy") is not None:
        return sys.executable
    beside = Path(sys.executable).parent / BPY_PYTHON_COMMAND
    found = shutil.which(BPY_PYTHON_COMMAND)
    if found is None and beside.is_file() and os.access(beside, os.X_OK):
        found = str(beside)
    return found


@dataclass
class Choice:
    variant: str
    reason: str


class CyclesFrames:
    """What every Cycles renderer shares: the offset as Blender's lens shift, one seed per
    frame, and the frame read back from the multilayer EXR Cycles wrote. A subclass sets
    `width`, `height`, `version`, `scene_info`, `choice`, `threads` and `_tmp` (a scratch
    folder), and renders one EXR in `_render_file`."""

    width: int
    height: int
    version: str
    scene_info: dict[str, Any]
    choice: Any
    threads: int | None
    _tmp: Path
    #: Cycles' camera shifts the whole image plane; Python cannot move each pixel's samples
    #: (an OSL camera, which could, runs only where OSL does).
    per_pixel_offsets = False
    #: Whether it renders windows (Blender's render border); the worker does.
    crops = False

    def _render_file(self, shift: tuple[float, float], spp: int, seed: int, out: Path,
                     border: Crop | None = None) -> None:
        raise NotImplementedError

    def seeds(self, base: int, role: str, index: int, spp: int) -> list[int]:
        return [render_seed(base, role, index)]

    def _render(self, offset: FrameOffset, spp: int, seed: int,
                crop: Crop | None = None) -> dict[str, np.ndarray]:
        if np.shape(offset) != (2,):
            raise RenderError(f"{self.scene_info['name']}: Cycles cannot shift each pixel's "
                              "samples on its own (per-pixel offsets need Mitsuba)")
        # Blender's shift is in units of the larger image side, y up (docs/method.md section 1).
        side = max(self.width, self.height)
        out = self._tmp / "frame.exr"
        self._render_file((float(offset[0]) / side, -float(offset[1]) / side), int(spp),
                          int(seed), out, crop)
        if not out.is_file():
            raise RenderError(f"{self.scene_info['name']}: Cycles wrote no {out.name}")
        ch, _ = read_all_channels(out, (self.width, self.height))
        fr = layout_arrays(ch, detect_layout(set(ch), "cycles", str(out)), str(out))
        out.unlink()
        return fr

    def render_frame(self, offset: FrameOffset, spp: int, seeds: list[int],
                     crop: Crop | None = None) -> Frame:
        if crop is not None:
            if not self.crops:
                raise RenderError("this Cycles renders whole frames; cropped frames (render "
                                  "--until --tiles) need the worker or Mitsuba")
            x0, y0, x1, y1 = (int(v) for v in crop)
            if not (0 <= x0 < x1 <= self.width and 0 <= y0 < y1 <= self.height):
                raise ValueError(f"crop [{x0}, {y0}, {x1}, {y1}] is empty or outside the "
                                 f"{self.width}x{self.height} image")
        fr = self._render(offset, spp, seeds[0], crop)
        frame = Frame(**{k: np.ascontiguousarray(fr[k], np.float32)
                         for k in ("color", "albedo", "normal", "depth")})
        if crop is not None:  # exactly the window: nothing of Blender's rounding outside it
            outside = np.ones((self.height, self.width), bool)
            outside[y0:y1, x0:x1] = False
            for a in (frame.color, frame.albedo, frame.normal, frame.depth):
                a[outside] = 0.0
        return frame

    def render_color(self, offset: FrameOffset, spp: int, seeds: list[int]) -> np.ndarray:
        return np.ascontiguousarray(self._render(offset, spp, seeds[0])["color"], np.float32)

    @property
    def info(self) -> dict[str, Any]:
        return {"name": "cycles", "version": self.version, "variant": self.choice.variant,
                "variant_reason": self.choice.reason}


class CyclesRenderer(CyclesFrames):
    """One .blend scene, ready to render frames at any offset with Cycles on the CPU, in a
    worker process of the Python that has `bpy`."""

    crops = True

    def __init__(self, scene: str | os.PathLike[str], *, width: int | None = None,
                 height: int | None = None, variant: str = "auto",
                 threads: int | None = None, pixel_filter: str = "scene") -> None:
        check_pixel_filter(pixel_filter)
        py = bpy_python()
        if py is None:
            raise DependencyError(
                "--renderer cycles needs Blender's bpy module in a Python 3.11: run `make "
                "cycles` (creates .venv-blender with `pip install bpy` and links "
                f"{BPY_PYTHON_COMMAND} to it), put a {BPY_PYTHON_COMMAND} command on PATH, "
                f"or set {BPY_PYTHON_ENV} to a Python that has it")
        path = Path(scene)
        if not path.is_file():
            raise RenderError(f"{scene}: no such .blend file")
        self._tmp = Path(tempfile.mkdtemp(prefix="shiftstack-cycles-"))
        self._log = open(self._tmp / "blender.log", "w+b")  # noqa: SIM115 (kept open)
        # -P: the worker's folder is not put on sys.path, so that none of its modules can
        # shadow Blender's own (its add-on is named `cycles`); the worker also removes it.
        self._proc = subprocess.Popen([py, "-P", str(_WORKER)], stdin=subprocess.PIPE,
                                      stdout=subprocess.PIPE, stderr=self._log, text=True)
        self.threads = threads
        reply = self._ask({"cmd": "open", "blend": str(path.resolve()), "width": width,
                           "height": height, "threads": threads, "pixel_filter": pixel_filter},
                          f"{scene}: Blender cannot open it")
        self.width, self.height = int(reply["width"]), int(reply["height"])
        self.version = reply["version"]
        self.scene_info = {"name": path.stem, "kind": "file", "path": str(path.resolve()),
                           "integrator": "cycles", "pixel_filter": reply["pixel_filter"]}
        self.choice = Choice("cycles-cpu", "Blender Cycles on the CPU")

    def _ask(self, msg: dict[str, Any], what: str) -> dict[str, Any]:
        try:
            assert self._proc.stdin is not None and self._proc.stdout is not None
            self._proc.stdin.write(json.dumps(msg) + "\n")
            self._proc.stdin.flush()
            line = self._proc.stdout.readline()
        except (BrokenPipeError, OSError):
            line = ""
        if not line:
            self._log.seek(0)
            tail = self._log.read()[-800:].decode("utf-8", "replace")
            raise RenderError(f"{what}: the Blender worker ended ({' '.join(tail.split())[-300:]})")
        reply = json.loads(line)
        if not reply.get("ok"):
            raise RenderError(f"{what}: {reply.get('error')}")
        return reply

    def _render_file(self, shift: tuple[float, float], spp: int, seed: int, out: Path,
                     border: Crop | None = None) -> None:
        self._ask({"cmd": "render", "shift": list(shift), "spp": spp, "seed": seed,
                   "out": str(out), "border": None if border is None else list(border)},
                  f"{self.scene_info['name']}: Cycles failed")

    def close(self) -> None:
        proc = getattr(self, "_proc", None)
        if proc is not None and proc.poll() is None:
            try:
                if proc.stdin:
                    proc.stdin.close()
                proc.wait(10)
            except (OSError, subprocess.TimeoutExpired):
                proc.kill()
        log = getattr(self, "_log", None)
        if log is not None and not log.closed:
            log.close()
        shutil.rmtree(getattr(self, "_tmp", ""), ignore_errors=True)

    def __del__(self) -> None:
        self.close()

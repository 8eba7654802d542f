"""Rendering sub-pixel-shifted frames with Mitsuba 3.

The offset of a frame is an image-plane shift: the perspective sensor's principal point
moves by (ox / width, oy / height), so that the frame's pixel (x, y) integrates the
footprint centred at (x + 0.5 + ox, y + 0.5 + oy) of the unshifted image (x right, y down;
checked by `tests/test_render.py::test_offset_moves_an_edge_the_documented_way`).
An AOV integrator wraps the scene's own integrator to record depth (distance along the
camera ray), shading normal and albedo of the first hit.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from ...errors import RenderError
from ..base import Crop, Frame, FrameOffset, check_pixel_filter, render_seed
from .pixel_shift import pixel_shift_sensor
from .scenes import BUILTIN_SCENES, box_filtered_dict, builtin_scene, load_box_filtered_xml
from .variant import activate, choose_variant

__all__ = ["MitsubaRenderer", "MAX_LANES"]

#: Samples traced by one `mi.render` call at most (pixels * spp); larger requests are split
#: into passes so that the vectorised variant's memory stays bounded.
MAX_LANES = 1 << 22
_AOVS = "dd:depth,nn:sh_normal,alb:albedo"


class MitsubaRenderer:
    """One loaded scene, ready to render frames at any offset.

    scene: a built-in name (`cornell`, `grille`), a Mitsuba XML path, a scene dict, or a
    function of the `mitsuba` module returning a scene dict (called once the variant is set).
    width alone keeps the scene's aspect ratio; width and height override it (also for
    scenes that fix their film size).

    pixel_filter: "scene" keeps the films' reconstruction filters, "box" replaces them with
    a box (`base.PIXEL_FILTERS`).

    threads: Mitsuba's worker threads for this process (None: all cores). With more than
    one, the order in which threads add samples into the film varies from run to run, so
    renders agree only to float rounding (a few values in a hundred differ in the last
    bit); with 1 they are bitwise reproducible.
    """

    #: Per-pixel offsets through a sensor that moves each pixel's samples (`pixel_shift`).
    per_pixel_offsets = True
    crops = True

    def __init__(self, scene: str | os.PathLike[str] | dict[str, Any] | Any, *,
                 width: int | None = None, height: int | None = None,
                 variant: str = "auto", threads: int | None = None,
                 pixel_filter: str = "scene") -> None:
        self.pixel_filter = check_pixel_filter(pixel_filter)
        # A render thread count is a CPU setting and asks for reproducible renders: `auto`
        # then stays on the CPU (the GPU's order of adding samples into the film is not fixed).
        self.mi, self.choice = activate(choose_variant(variant, gpu=threads is None))
        mi = self.mi
        if threads is not None:
            import drjit as dr

            if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
                raise ValueError(f"threads must be an integer >= 1, got {threads!r}")
            dr.set_thread_count(threads)
        self.threads = threads
        if callable(scene):
            scene = scene(mi)
        self.scene_info = self._describe(scene)
        box = pixel_filter == "box"
        try:
            if isinstance(scene, dict) or str(scene) in BUILTIN_SCENES:
                d = scene if isinstance(scene, dict) else builtin_scene(str(scene), mi)
                self.scene = mi.load_dict(box_filtered_dict(d) if box else d)
            else:
                path = Path(scene)
                if not path.is_file():
                    raise RenderError(
                        f"{scene}: no such scene file, and not a built-in scene "
                        f"({', '.join(BUILTIN_SCENES)})"
                    )
                self.scene = (load_box_filtered_xml(mi, path) if box
                              else mi.load_file(str(path)))
        except RenderError:
            raise
        except Exception as e:
            raise RenderError(f"{self.scene_info['name']}: Mitsuba cannot load the scene: "
                              f"{' '.join(str(e).split())[:500]}") from None
        sensors = self.scene.sensors()
        if not sensors:
            raise RenderError(f"{self.scene_info['name']}: the scene has no sensor")
        self.sensor = sensors[0]
        self.params = mi.traverse(self.sensor)
        if "principal_point_offset_x" not in self.params:
            raise RenderError(
                f"{self.scene_info['name']}: the sensor ({type(self.sensor).__name__}) has no "
                "principal point offset; sub-pixel shifts need a perspective sensor"
            )
        self.width, self.height = self._set_size(width, height)
        self.integrator = self.scene.integrator()
        self.scene_info["integrator"] = self.integrator.class_name()
        self.scene_info["pixel_filter"] = self.sensor.film().rfilter().class_name()
        self.aov = mi.load_dict({"type": "aov", "aovs": _AOVS, "img": self.integrator})
        self._pixel_sensor: Any = None

    @staticmethod
    def _describe(scene: Any) -> dict[str, Any]:
        if isinstance(scene, dict):
            return {"name": "<dict>", "kind": "dict"}
        if str(scene) in BUILTIN_SCENES:
            return {"name": str(scene), "kind": "builtin"}
        return {"name": str(scene), "kind": "file", "path": str(Path(scene).resolve())}

    def _set_size(self, width: int | None, height: int | None) -> tuple[int, int]:
        w0, h0 = (int(v) for v in self.params["film.size"])
        if width is None and height is None:
            return w0, h0
        for name, v in (("width", width), ("height", height)):
            if v is not None and not (1 <= int(v) <= 1 << 16):
                raise ValueError(f"{name} must be in 1..65536, got {v}")
        if width is None:
            assert height is not None
            width = max(1, round(int(height) * w0 / h0))
        elif height is None:
            height = max(1, round(int(width) * h0 / w0))
        size = [int(width), int(height)]
        self.params["film.size"] = size
        if "film.crop_size" in self.params:
            self.params["film.crop_size"] = size
        if "film.crop_offset" in self.params:
            self.params["film.crop_offset"] = [0, 0]
        self.params.update()
        return int(width), int(height)

    def _shift(self, offset: tuple[float, float]) -> None:
        self.params["principal_point_offset_x"] = float(offset[0]) / self.width
        self.params["principal_point_offset_y"] = float(offset[1]) / self.height
        self.params.update()

    def _passes(self, spp: int) -> list[int]:
        per = max(1, MAX_LANES // (self.width * self.height))
        full, rest = divmod(int(spp), per)
        return [per] * full + ([rest] if rest else [])

    def _sensor_for(self, offset: FrameOffset) -> Any:
        """The sensor that renders a frame at `offset`: the scene's, its principal point
        shifted, or for per-pixel offsets the wrapping sensor of `pixel_shift`."""
        if np.shape(offset) == (2,):
            self._shift((float(offset[0]), float(offset[1])))
            return self.sensor
        offs = np.asarray(offset, np.float32)
        if offs.shape != (self.height, self.width, 2):
            raise ValueError(f"an offset must be (x, y) or per pixel, (H, W, 2) = "
                             f"({self.height}, {self.width}, 2), got shape {offs.shape}")
        if not np.isfinite(offs).all():
            raise ValueError("per-pixel offsets must be finite")
        self._shift((0.0, 0.0))
        if self._pixel_sensor is None:
            self._pixel_sensor = pixel_shift_sensor(self.mi, self.sensor, self.width,
                                                    self.height)
        self._pixel_sensor.set_offsets(offs)
        return self._pixel_sensor

    def _render(self, integrator: Any, sensor: Any, spp: int, seed: int) -> np.ndarray:
        try:
            img = self.mi.render(self.scene, sensor=sensor, integrator=integrator,
                                 spp=int(spp), seed=int(seed))
        except Exception as e:
            raise RenderError(f"{self.scene_info['name']}: rendering failed: "
                              f"{' '.join(str(e).split())[:500]}") from None
        return np.array(img, dtype=np.float32)

    def _accumulate(self, integrator: Any, offset: FrameOffset, spp: int,
                    seeds: list[int]) -> np.ndarray:
        if spp < 1:
            raise ValueError(f"spp must be >= 1, got {spp}")
        sensor = self._sensor_for(offset)
        total = None
        for n, seed in zip(self._passes(spp), seeds):
            img = self._render(integrator, sensor, n, seed).astype(np.float64) * n
            total = img if total is None else total + img
        assert total is not None
        return (total / spp).astype(np.float32)

    def seeds(self, base: int, role: str, index: int, spp: int) -> list[int]:
        return [render_seed(base, role, index, c) for c in range(len(self._passes(spp)))]

    @contextmanager
    def _window(self, crop: Crop | None) -> Iterator[None]:
        """The film renders only `crop` ([x0, y0, x1, y1]) meanwhile; the sensor and its
        principal point stay those of the whole image."""
        if crop is None:
            yield
            return
        x0, y0, x1, y1 = (int(v) for v in crop)
        if not (0 <= x0 < x1 <= self.width and 0 <= y0 < y1 <= self.height):
            raise ValueError(f"crop [{x0}, {y0}, {x1}, {y1}] is empty or outside the "
                             f"{self.width}x{self.height} image")
        self.params["film.crop_offset"] = [x0, y0]
        self.params["film.crop_size"] = [x1 - x0, y1 - y0]
        self.params.update()
        try:
            yield
        finally:
            self.params["film.crop_offset"] = [0, 0]
            self.params["film.crop_size"] = [self.width, self.height]
            self.params.update()

    def render_frame(self, offset: FrameOffset, spp: int, seeds: list[int],
                     crop: Crop | None = None) -> Frame:
        """One frame with its AOVs. `seeds` has one seed per pass (see `seeds`). `crop`:
        render only that window [x0, y0, x1, y1] (a shared offset only); the frame is the
        whole image's size, 0 outside the window."""
        if crop is not None and np.shape(offset) != (2,):
            raise ValueError("a cropped frame takes one offset for its pixels, not per-pixel ones")
        with self._window(crop):
            part = self._accumulate(self.aov, offset, spp, seeds)
        if crop is None:
            a = part
        else:
            x0, y0, x1, y1 = (int(v) for v in crop)
            a = np.zeros((self.height, self.width, part.shape[2]), np.float32)
            a[y0:y1, x0:x1] = part
        if a.shape[2] == 11:  # an RGBA film puts alpha after RGB
            a = np.delete(a, 3, axis=2)
        if a.shape[2] != 10:
            raise RenderError(
                f"{self.scene_info['name']}: expected RGB + 7 AOV channels, got {a.shape[2]}"
            )
        return Frame(
            color=np.ascontiguousarray(a[..., 0:3]),
            depth=np.ascontiguousarray(a[..., 3]),
            normal=np.ascontiguousarray(a[..., 4:7]),
            albedo=np.ascontiguousarray(a[..., 7:10]),
        )

    def render_color(self, offset: FrameOffset, spp: int, seeds: list[int]) -> np.ndarray:
        """RGB only, with the scene's own integrator (for references)."""
        a = self._accumulate(self.integrator, offset, spp, seeds)
        return np.ascontiguousarray(a[..., 0:3])

    @property
    def info(self) -> dict[str, Any]:
        return {
            "name": "mitsuba",
            "version": getattr(self.mi, "__version__", "unknown"),
            "variant": self.choice.variant,
            "variant_reason": self.choice.reason,
        }


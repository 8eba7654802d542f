"""Per-pixel offsets for Mitsuba 3: a sensor that moves each pixel's samples on its own.

A camera shift moves every pixel's samples by the same amount. Per-pixel offsets
(docs/method.md section 1) need each pixel's film position moved by that pixel's own
offset, which no built-in sensor does. This sensor, written in Python, wraps the scene's
perspective sensor: a sample taken in pixel (x, y) at film position p is traced through
p + o(x, y) / resolution by the wrapped sensor, and recorded in pixel (x, y). The film
records each sample in its own pixel only (a box reconstruction filter), so that pixel
(x, y) integrates exactly the footprint centred at (x + 0.5 + ox, y + 0.5 + oy).

In the vectorised variants (`llvm_ad_rgb`, `cuda_ad_rgb`) the Python code is traced once
per render and the offsets are one gather per ray; in `scalar_rgb` it runs for every ray
(docs/renderers.md measures both).
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["PLUGIN", "pixel_shift_sensor"]

PLUGIN = "shiftstack_pixel_shift"
_REGISTERED: set[str] = set()


def _register(mi: Any) -> None:
    """Registers the plugin for the active variant (a Python plugin is per variant)."""
    variant = mi.variant()
    if variant in _REGISTERED:
        return
    import drjit as dr

    scalar = variant.startswith("scalar")

    class PixelShiftSensor(mi.Sensor):
        def __init__(self, props: Any) -> None:
            super().__init__(props)
            self.inner = props["inner"]
            # The wrapped sensor takes no aperture sample; asking for none keeps the
            # sampler's dimensions (and so zero offsets give the wrapped sensor's image).
            self.m_needs_sample_3 = False
            self.size = (1, 1)
            self.offsets: Any = None

        def set_offsets(self, offsets: np.ndarray) -> None:
            h, w = offsets.shape[:2]
            self.size = (w, h)
            if scalar:
                self.offsets = np.asarray(offsets, np.float64)
            else:
                self.offsets = (mi.Float(np.ascontiguousarray(offsets[..., 0]).ravel()),
                                mi.Float(np.ascontiguousarray(offsets[..., 1]).ravel()))

        def _moved(self, pos: Any) -> Any:
            w, h = self.size
            if scalar:
                x = min(max(int(pos[0] * w), 0), w - 1)
                y = min(max(int(pos[1] * h), 0), h - 1)
                ox, oy = self.offsets[y, x]
                return mi.Point2f(pos[0] + ox / w, pos[1] + oy / h)
            x = dr.clip(mi.Int32(dr.floor(pos.x * w)), 0, w - 1)
            y = dr.clip(mi.Int32(dr.floor(pos.y * h)), 0, h - 1)
            i = mi.UInt32(y * w + x)
            return mi.Point2f(pos.x + dr.gather(mi.Float, self.offsets[0], i) / w,
                              pos.y + dr.gather(mi.Float, self.offsets[1], i) / h)

        def sample_ray(self, time: Any, wavelength: Any, pos: Any, aperture: Any,
                       active: Any = True) -> Any:
            return self.inner.sample_ray(time, wavelength, self._moved(pos), aperture, active)

        def sample_ray_differential(self, time: Any, wavelength: Any, pos: Any,
                                    aperture: Any, active: Any = True) -> Any:
            return self.inner.sample_ray_differential(time, wavelength, self._moved(pos),
                                                      aperture, active)

        def to_string(self) -> str:
            return f"PixelShiftSensor[{self.inner}]"

    mi.register_sensor(PLUGIN, lambda props: PixelShiftSensor(props))
    _REGISTERED.add(variant)


def pixel_shift_sensor(mi: Any, inner: Any, width: int, height: int) -> Any:
    """A sensor that traces `inner`'s rays through per-pixel shifted film positions, onto a
    `width` x `height` film with a box filter (set the offsets with `set_offsets`)."""
    _register(mi)
    return mi.load_dict({
        "type": PLUGIN,
        "inner": inner,
        "sampler": inner.sampler(),
        "film": {"type": "hdrfilm", "width": int(width), "height": int(height),
                 "pixel_format": "rgb", "rfilter": {"type": "box"}},
    })

"""Built-in scenes, as Mitsuba scene dictionaries (no external files needed).

- `cornell`: Mitsuba's own `cornell_box()`.
- `grille`: what the paper's method is for: thin bars in front of a finely textured wall,
  a glossy sphere and a small, bright light (sharp highlights, fireflies, thin geometry
  that sub-pixel shifts hide and reveal).
"""

from __future__ import annotations

import copy
import xml.etree.ElementTree as ET
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["BUILTIN_SCENES", "builtin_scene", "box_filtered_dict", "load_box_filtered_xml"]

_BOX = {"type": "box"}


def _cornell(mi: Any) -> dict[str, Any]:
    return mi.cornell_box()


def _grille(mi: Any) -> dict[str, Any]:
    T = mi.ScalarTransform4f
    scene: dict[str, Any] = {
        "type": "scene",
        "integrator": {"type": "path", "max_depth": 6},
        "sensor": {
            "type": "perspective",
            "fov": 38.0,
            "to_world": T().look_at(origin=[0.0, 1.0, 4.6], target=[0.0, 0.9, 0.0],
                                    up=[0.0, 1.0, 0.0]),
            "sampler": {"type": "independent"},
            "film": {"type": "hdrfilm", "width": 256, "height": 256,
                     "rfilter": {"type": "box"}},
        },
        "wall": {
            "type": "rectangle",
            "to_world": T().translate([0.0, 1.5, -1.0]).scale([2.5, 2.0, 1.0]),
            "bsdf": {
                "type": "diffuse",
                "reflectance": {
                    "type": "checkerboard",
                    "color0": {"type": "rgb", "value": [0.75, 0.7, 0.6]},
                    "color1": {"type": "rgb", "value": [0.15, 0.2, 0.3]},
                    # 48 x 38 checks across the wall: about 4 pixels each at 256 x 256.
                    "to_uv": T().scale([24.0, 19.0, 1.0]),
                },
            },
        },
        "floor": {
            "type": "rectangle",
            "to_world": T().translate([0.0, -0.5, 0.5]).rotate([1.0, 0.0, 0.0], -90.0)
            .scale([2.5, 1.6, 1.0]),
            "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.45}},
        },
        "glossy": {
            "type": "sphere",
            "center": [0.75, -0.05, 0.1],
            "radius": 0.45,
            "bsdf": {"type": "roughconductor", "material": "Cu", "alpha": 0.08},
        },
        "light": {
            "type": "sphere",
            "center": [-0.9, 2.2, 1.2],
            "radius": 0.06,
            "emitter": {"type": "area", "radiance": {"type": "rgb", "value": 900.0}},
        },
        "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 0.08}},
    }
    bar = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.6, 0.1, 0.05]}}
    # Nine bars of 0.016 scene units (about 1.6 pixels at 256 x 256) before the wall.
    for i in range(9):
        x = -1.2 + 0.3 * i
        scene[f"bar{i}"] = {
            "type": "cube",
            "to_world": T().translate([x, 1.0, 0.6]).scale([0.008, 1.5, 0.008]),
            "bsdf": bar,
        }
    return scene


BUILTIN_SCENES: dict[str, Callable[[Any], dict[str, Any]]] = {
    "cornell": _cornell,
    "grille": _grille,
}


def builtin_scene(name: str, mi: Any) -> dict[str, Any]:
    return BUILTIN_SCENES[name](mi)


def box_filtered_dict(scene: dict[str, Any]) -> dict[str, Any]:
    """A copy of a scene dict whose sensors' films have a box reconstruction filter."""
    out = copy.copy(scene)
    for key, value in scene.items():
        if isinstance(value, dict) and isinstance(value.get("film"), dict):
            out[key] = {**value, "film": {**value["film"], "rfilter": dict(_BOX)}}
    return out


def load_box_filtered_xml(mi: Any, path: Path) -> Any:
    """Loads a Mitsuba XML scene with a box reconstruction filter in every film. The file's
    folder is put first on Mitsuba's file resolver while it loads, as `mi.load_file` does,
    so that its meshes and textures are found; the resolver is restored afterwards."""
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise ValueError(f"not valid XML ({e})") from None
    for film in root.iter("film"):
        for old in film.findall("rfilter"):
            film.remove(old)
        ET.SubElement(film, "rfilter", {"type": "box"})
    resolver = mi.file_resolver()
    saved = [resolver[i] for i in range(len(resolver))]
    resolver.prepend(str(path.resolve().parent))
    try:
        return mi.load_string(ET.tostring(root, encoding="unicode"))
    finally:
        resolver.clear()
        for folder in saved:
            resolver.append(folder)

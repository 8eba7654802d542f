"""The Blender side of `--renderer cycles`: run by a Python that has `bpy` (Blender as a
module), as a script, importing nothing of shiftstack (that Python may have other numpy
and OpenEXR versions than shiftstack's own). Its scene settings (`configure`,
`render_to`) are also what the Blender extension applies to the scene open in Blender, so
that both render the same frames.

Protocol: one JSON object per line on stdin, one JSON reply per line on the original
stdout (Blender's own messages are sent to stderr):
  {"cmd": "open", "blend": PATH, "width": W|null, "height": H|null, "threads": N|null,
   "pixel_filter": "scene"|"box"}
  {"cmd": "render", "shift": [SX, SY], "spp": N, "seed": S, "out": EXR_PATH}
Replies: {"ok": true, ...} or {"ok": false, "error": "..."}.
"""

from __future__ import annotations

import json
import os
import sys
import traceback


def configure(bpy, width=None, height=None, threads=None, pixel_filter="scene"):
    """Sets the current scene up for shiftstack's frames (Cycles on the CPU, its denoiser
    off, one fixed seed per frame, the size, a 32-bit multilayer EXR with depth and the
    denoising passes; for pixel_filter "box" a one-pixel box filter in place of the
    scene's); returns the size, Blender's version, the camera's own shift and the view
    layer's name."""
    sc = bpy.context.scene
    if sc.camera is None:
        raise ValueError("the scene has no camera")
    sc.render.engine = "CYCLES"
    sc.cycles.device = "CPU"
    sc.cycles.use_denoising = False
    sc.cycles.use_animated_seed = False
    if pixel_filter == "box":
        # Cycles places samples by the filter (importance sampling): a one-pixel box makes
        # each pixel integrate exactly its own footprint, as Mitsuba's box does.
        sc.cycles.pixel_filter_type = "BOX"
        sc.cycles.filter_width = 1.0
    elif pixel_filter != "scene":
        raise ValueError(f"unknown pixel filter {pixel_filter!r}")
    if threads:
        sc.render.threads_mode = "FIXED"
        sc.render.threads = int(threads)
    w0, h0 = sc.render.resolution_x, sc.render.resolution_y
    if width and not height:
        height = max(1, round(h0 * width / w0))
    sc.render.resolution_x, sc.render.resolution_y = width or w0, height or h0
    sc.render.resolution_percentage = 100
    sc.render.pixel_aspect_x = sc.render.pixel_aspect_y = 1.0
    settings = sc.render.image_settings
    if hasattr(settings, "media_type"):  # Blender 5 groups the formats by media type
        settings.media_type = "MULTI_LAYER_IMAGE"
    else:
        settings.file_format = "OPEN_EXR_MULTILAYER"
    settings.color_depth = "32"
    settings.exr_codec = "ZIP"
    layer = bpy.context.view_layer
    layer.use_pass_z = True
    layer.cycles.denoising_store_passes = True
    cam = sc.camera.data
    return {"width": sc.render.resolution_x, "height": sc.render.resolution_y,
            "version": bpy.app.version_string, "base_shift": [cam.shift_x, cam.shift_y],
            "view_layer": layer.name,
            "pixel_filter": f"{sc.cycles.pixel_filter_type} {sc.cycles.filter_width:g} px"}


def render_to(bpy, shift, spp, seed, base, out, border=None):
    """Renders one frame of the configured scene into the EXR `out`: the camera's shift is
    its own (`base`) plus `shift` (in units of the larger image side, Blender's), with `spp`
    samples and the Cycles seed `seed`. `border`: only the window [x0, y0, x1, y1] (pixels,
    y down) through Blender's render border, the image kept whole; None renders all of it,
    whatever border the .blend file sets."""
    sc = bpy.context.scene
    cam = sc.camera.data
    cam.shift_x = base[0] + float(shift[0])
    cam.shift_y = base[1] + float(shift[1])
    r = sc.render
    r.use_border = border is not None
    if border is not None:
        w, h = r.resolution_x, r.resolution_y
        x0, y0, x1, y1 = (int(v) for v in border)
        r.use_crop_to_border = False
        # Blender's border is in fractions of the image, y up
        r.border_min_x, r.border_max_x = x0 / w, x1 / w
        r.border_min_y, r.border_max_y = 1.0 - y1 / h, 1.0 - y0 / h
    sc.cycles.samples = int(spp)
    sc.cycles.seed = int(seed)
    sc.render.filepath = out
    bpy.ops.render.render(write_still=True)


def _open(bpy, msg):
    bpy.ops.wm.open_mainfile(filepath=msg["blend"])
    return configure(bpy, msg.get("width"), msg.get("height"), msg.get("threads"),
                     msg.get("pixel_filter", "scene"))


def _render(bpy, msg, base):
    render_to(bpy, msg["shift"], msg["spp"], msg["seed"], base, msg["out"], msg.get("border"))
    return {}


def main() -> None:
    # The script's folder (a package folder of shiftstack) must not be on the path: none
    # of its modules may shadow Blender's own (its add-on is named `cycles`).
    here = os.path.dirname(os.path.abspath(__file__))
    sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != here]
    proto = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)  # Blender prints progress on stdout: keep it off the protocol
    try:
        import bpy
    except ImportError as e:
        proto.write(json.dumps({"ok": False, "error": f"no bpy in {sys.executable}: {e}"}) + "\n")
        return
    base = [0.0, 0.0]
    for line in sys.stdin:
        try:
            msg = json.loads(line)
            if msg["cmd"] == "open":
                reply = _open(bpy, msg)
                base = reply["base_shift"]
            elif msg["cmd"] == "render":
                reply = _render(bpy, msg, base)
            else:
                raise ValueError(f"unknown command {msg['cmd']!r}")
            proto.write(json.dumps({"ok": True, **reply}) + "\n")
        except Exception as e:  # reported to the parent, which raises RenderError
            detail = " ".join(str(e).split()) or type(e).__name__
            proto.write(json.dumps({"ok": False, "error": detail,
                                    "trace": traceback.format_exc(limit=3)}) + "\n")


if __name__ == "__main__":
    main()

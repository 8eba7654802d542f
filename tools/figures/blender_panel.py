"""The Shift stack panel of docs/blender.md, drawn from the panel's own `draw()`:

    .venv/bin/python tools/figures/blender_panel.py dist/shiftstack_blender-0.1.0.zip docs/blender-panel.png

The project has Blender as a Python module (`bpy`), which has no window to screenshot. So the
extension is installed headless (into a temporary HOME), its panel's `draw()` runs against a
layout that records every row (property names and values as Blender's RNA gives them, labels
and buttons), and this script draws those rows in the style of Blender's Properties editor.
The rows and values are the panel's; the pixels are this script's, not Blender's.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

from PIL import Image, ImageDraw, ImageFont

from shiftstack.render.cycles import bpy_python

RECORD = textwrap.dedent("""
    import sys, json, importlib, bpy
    bpy.ops.extensions.package_install_files(filepath=sys.argv[1], repo="user_default",
                                             enable_on_install=True)
    ext = importlib.import_module("bl_ext.user_default.shiftstack")
    bpy.ops.wm.read_homefile(use_factory_startup=True)
    bpy.context.scene.render.engine = "CYCLES"
    rows = []

    class Layout:
        use_property_split = False
        def __init__(self, heading=""):
            self.heading = heading
        def column(self, heading=""):
            return Layout(heading)
        def row(self):
            rows.append({"kind": "row"})
            return self
        def prop(self, data, name):
            p = data.bl_rna.properties[name]
            value = getattr(data, name)
            if p.type == "ENUM":
                value = next(i.name for i in p.enum_items if i.identifier == value)
            elif p.type == "FLOAT":
                value = f"{value:.3f}"
            rows.append({"kind": "prop", "heading": self.heading, "name": p.name,
                         "value": str(value), "type": p.type})
            self.heading = ""
        def label(self, text="", icon="NONE"):
            rows.append({"kind": "label", "text": text, "icon": icon})
        def operator(self, idname, icon="NONE"):
            group, op = idname.split(".")
            name = getattr(getattr(bpy.ops, group), op).get_rna_type().name
            rows.append({"kind": "button", "text": name})

    class Panel:
        layout = Layout()
    ext.SHIFTSTACK_PT_panel.draw(Panel(), bpy.context)
    print("ROWS " + json.dumps({"label": ext.SHIFTSTACK_PT_panel.bl_label, "rows": rows}))
""")

BG, PANEL, FIELD, TEXT, DIM, BUTTON = "#303030", "#3d3d3d", "#545454", "#e6e6e6", "#a0a0a0", "#595959"


def record(zip_path: Path) -> dict:
    bpy = bpy_python()
    if bpy is None:
        raise SystemExit("no Python with bpy: run `make cycles`")
    with tempfile.TemporaryDirectory() as home:
        r = subprocess.run([bpy, "-c", RECORD, str(zip_path)], capture_output=True, text=True,
                           env={"HOME": home, "PATH": "/usr/bin:/bin"}, timeout=600)
    line = next((x for x in r.stdout.splitlines() if x.startswith("ROWS ")), None)
    if line is None:
        raise SystemExit(r.stdout[-2000:] + r.stderr[-2000:])
    return json.loads(line[5:])


def draw(panel: dict, out: Path) -> None:
    font = ImageFont.load_default(size=15)
    bold = ImageFont.load_default(size=16)
    width, pad, row_h, split = 520, 14, 30, 210
    rows = [r for r in panel["rows"] if r["kind"] != "row"]
    n_buttons = sum(r["kind"] == "button" for r in rows)
    lines = len(rows) - n_buttons + (n_buttons - 1 if n_buttons > 1 else n_buttons)
    height = 2 * pad + 40 + row_h * lines
    img = Image.new("RGB", (width, height), BG)
    d = ImageDraw.Draw(img)
    d.rounded_rectangle((6, 6, width - 6, height - 6), 6, fill=PANEL)
    d.text((pad + 14, pad + 4), "v  " + panel["label"], font=bold, fill=TEXT)
    y = pad + 40
    buttons: list[dict] = []
    for r in rows:
        if r["kind"] == "button":
            buttons.append(r)
            continue
        if buttons:
            y = _buttons(d, buttons, y, width, pad, row_h, font)
            buttons = []
        if r["kind"] == "prop":
            if r["heading"]:
                d.text((pad + 10, y + 5), r["heading"], font=font, fill=DIM)
            d.text((split - 10, y + 5), r["name"], font=font, fill=TEXT, anchor="ra")
            d.rounded_rectangle((split, y + 2, width - pad - 6, y + row_h - 4), 4, fill=FIELD)
            value = r["value"] + ("   v" if r["type"] == "ENUM" else "")
            anchor_x = split + 10 if r["type"] in ("ENUM", "STRING") else (split + width - pad) // 2
            d.text((anchor_x, y + 5), value, font=font, fill=TEXT,
                   anchor="la" if r["type"] in ("ENUM", "STRING") else "ma")
        else:
            d.text((pad + 10, y + 5), ("(!) " if r["icon"] == "ERROR" else "") + r["text"],
                   font=font, fill=TEXT)
        y += row_h
    if buttons:
        _buttons(d, buttons, y, width, pad, row_h, font)
    out.parent.mkdir(parents=True, exist_ok=True)
    img.save(out)


def _buttons(d, buttons, y, width, pad, row_h, font) -> int:
    """The panel's buttons: the first two side by side in one row, the rest below."""
    rows = [buttons[:2], *[[b] for b in buttons[2:]]]
    for row in rows:
        w = (width - 2 * pad - 12 - 6 * (len(row) - 1)) // len(row)
        for i, b in enumerate(row):
            x0 = pad + 6 + i * (w + 6)
            d.rounded_rectangle((x0, y + 2, x0 + w, y + row_h - 4), 4, fill=BUTTON)
            d.text((x0 + w // 2, y + 5), b["text"], font=font, fill=TEXT, anchor="ma")
        y += row_h
    return y


if __name__ == "__main__":
    if len(sys.argv) != 3:
        raise SystemExit(__doc__)
    draw(record(Path(sys.argv[1])), Path(sys.argv[2]))
    print(sys.argv[2])

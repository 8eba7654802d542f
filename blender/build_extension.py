"""Builds the Blender extension: a zip with `blender_manifest.toml`, the add-on and the
wheels it needs for Blender's own Python (shiftstack's, and OpenEXR's, Pillow's and tqdm's for
CPython 3.11 and 3.13; Blender brings numpy). Run by `make blender-extension`:

    python blender/build_extension.py WHEEL OUT.zip

Install it in Blender with Edit > Preferences > Get Extensions > Install from Disk, or
headless with `bpy.ops.extensions.package_install_files(filepath=ZIP, repo="user_default",
enable_on_install=True)`.
"""

from __future__ import annotations

import re
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
REQUIREMENTS = HERE.parent / "requirements.txt"
#: shiftstack's run-time dependencies other than numpy, which Blender ships.
DEPENDENCIES = ("OpenEXR", "pillow", "tqdm")
#: The Pythons of the Blender versions the extension supports (4.2 to 5.x).
PYTHONS = ("3.11", "3.13")
PLATFORMS = ("manylinux_2_17_x86_64", "manylinux2014_x86_64", "manylinux_2_28_x86_64")

MANIFEST = """schema_version = "1.0.0"
id = "shiftstack"
version = "{version}"
name = "Shift stack"
tagline = "Denoise Cycles renders from a stack of sub-pixel-shifted frames"
maintainer = "The shiftstack developers"
type = "add-on"
tags = ["Render"]
blender_version_min = "4.2.0"
license = ["SPDX:MIT"]
platforms = ["linux-x64"]
wheels = [
{wheels}
]

[permissions]
files = "Writes the stack's frames and the denoised images into the stack folder"
network = "Serves the stack viewer on 127.0.0.1"
"""


def pinned(name: str) -> str:
    """`name==VERSION` as requirements.txt pins it."""
    for line in REQUIREMENTS.read_text(encoding="utf-8").splitlines():
        if re.fullmatch(rf"(?i){re.escape(name)}==\S+", line.strip()):
            return line.strip()
    raise SystemExit(f"{REQUIREMENTS}: no pin for {name}")


def download(folder: Path) -> list[Path]:
    """The dependencies' wheels for every Python of PYTHONS."""
    for py in PYTHONS:
        cmd = [sys.executable, "-m", "pip", "download", "--quiet", "--no-deps",
               "--only-binary=:all:", "--python-version", py, "--dest", str(folder)]
        for p in PLATFORMS:
            cmd += ["--platform", p]
        subprocess.run(cmd + [pinned(n) for n in DEPENDENCIES], check=True)
    return sorted(folder.glob("*.whl"))


def build(wheel: Path, out: Path) -> Path:
    version = wheel.name.split("-")[1]
    with tempfile.TemporaryDirectory() as tmp:
        deps = download(Path(tmp))
        wheels = [wheel, *deps]
        listed = ",\n".join(f'  "./wheels/{w.name}"' for w in wheels)
        out.parent.mkdir(parents=True, exist_ok=True)
        partial = out.with_name(out.name + ".part")
        with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("blender_manifest.toml", MANIFEST.format(version=version, wheels=listed))
            z.write(HERE / "shiftstack_blender" / "__init__.py", "__init__.py")
            for w in wheels:
                z.write(w, f"wheels/{w.name}")
        partial.replace(out)
    return out


if __name__ == "__main__":
    if len(sys.argv) != 3:
        raise SystemExit(__doc__)
    print(build(Path(sys.argv[1]), Path(sys.argv[2])))

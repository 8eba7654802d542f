"""OpenEXR reading and writing of named float channels (through the `OpenEXR` package)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .atomic import write_atomic
from .errors import StackFormatError

__all__ = ["read_channels", "read_all_channels", "write_channels", "write_rgb"]


def read_channels(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """Every float channel of an EXR file as float32 (H, W) arrays (half is widened); see
    `read_all_channels` for multi-part files. A file that cannot be read raises
    `StackFormatError` naming it."""
    return read_all_channels(path)[0]


def read_all_channels(path: str | os.PathLike[str]) -> tuple[dict[str, np.ndarray], dict[str, object]]:
    """Every channel of every part, as float32 (H, W) arrays, and the first part's header.

    In a multi-part file a channel is named `<part>.<channel>` unless its name already
    starts with the part's name (renderers write both forms).
    """
    import OpenEXR

    path = Path(path)
    if not path.is_file():
        raise StackFormatError(f"{path}: file not found")
    out: dict[str, np.ndarray] = {}
    try:
        with OpenEXR.File(str(path), separate_channels=True) as f:
            parts = f.parts
            header = dict(parts[0].header) if parts else {}
            for part in parts:
                pname = part.name() if len(parts) > 1 else ""
                for name, ch in part.channels.items():
                    full = name if not pname or name.startswith(pname + ".") else f"{pname}.{name}"
                    out[full] = ch.pixels
    except StackFormatError:
        raise
    except Exception as e:
        raise StackFormatError(f"{path}: not a readable OpenEXR file ({_one_line(e)})") from None
    clean = {}
    for name, pixels in out.items():
        if pixels is None or getattr(pixels, "ndim", 0) != 2 or pixels.dtype.kind != "f":
            continue  # non-float channels (ids, masks) are not ours to read
        clean[name] = np.ascontiguousarray(pixels, dtype=np.float32)
    return clean, header


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split()) or type(e).__name__


def write_channels(
    path: str | os.PathLike[str],
    channels: dict[str, np.ndarray],
    attributes: dict[str, object] | None = None,
) -> None:
    """Writes float32 (H, W) channels to a ZIP-compressed scanline EXR, atomically."""
    import OpenEXR

    data = {name: np.ascontiguousarray(a, dtype=np.float32) for name, a in channels.items()}
    header: dict[str, object] = {
        "compression": OpenEXR.ZIP_COMPRESSION,
        "type": OpenEXR.scanlineimage,
    }
    if attributes:
        header.update(attributes)

    def _write(tmp: Path) -> None:
        with OpenEXR.File(header, data) as f:
            f.write(str(tmp))

    write_atomic(path, _write)


def write_rgb(path: str | os.PathLike[str], rgb: np.ndarray) -> None:
    """Writes an (H, W, 3) linear image as channels R, G, B."""
    rgb = np.asarray(rgb, dtype=np.float32)
    write_channels(path, {"R": rgb[..., 0], "G": rgb[..., 1], "B": rgb[..., 2]})

"""PNG output: whole images, or row by row for images too large to hold, both atomic."""

from __future__ import annotations

import os
import struct
import zlib
from pathlib import Path

import numpy as np
from PIL import Image

from ..core.images import to_uint8
from .atomic import temporary_for, write_atomic

__all__ = ["write_png", "PngRowWriter"]


def write_png(path: str | os.PathLike[str], ldr: np.ndarray) -> None:
    """Writes an sRGB-encoded [0, 1] (H, W, 3) image as an 8-bit PNG, atomically."""
    data = to_uint8(ldr)

    def _write(tmp: Path) -> None:
        Image.fromarray(data, mode="RGB").save(tmp, format="PNG")

    write_atomic(path, _write)


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


class PngRowWriter:
    """An 8-bit RGB PNG written a few rows at a time, so that a large image is never held
    whole; into a temporary file that `commit` renames onto `path` (`abort` removes it).

    Rows use PNG's "Sub" filter (each byte minus the one 3 to its left), which costs one
    vectorised subtraction and compresses rendered images about as well as adaptive choice.
    """

    def __init__(self, path: str | os.PathLike[str], width: int, height: int) -> None:
        self.path = Path(path)
        self.width, self.height, self.rows_written = width, height, 0
        fd, self._tmp = temporary_for(self.path)
        self._f = os.fdopen(fd, "wb")
        self._z = zlib.compressobj(6)
        ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
        self._f.write(b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr))

    def write(self, ldr: np.ndarray) -> None:
        """Appends rows of an sRGB-encoded [0, 1] (rows, W, 3) image."""
        data = to_uint8(ldr).reshape(ldr.shape[0], self.width * 3)
        if self.rows_written + data.shape[0] > self.height:
            raise ValueError(f"{self.path}: more rows than the image's {self.height}")
        filtered = np.empty((data.shape[0], 1 + self.width * 3), np.uint8)
        filtered[:, 0] = 1  # filter type Sub
        filtered[:, 1:4] = data[:, :3]
        np.subtract(data[:, 3:], data[:, :-3], out=filtered[:, 4:])  # wraps modulo 256
        out = self._z.compress(filtered.tobytes())
        if out:
            self._f.write(_chunk(b"IDAT", out))
        self.rows_written += data.shape[0]

    def commit(self) -> None:
        if self.rows_written != self.height:
            raise ValueError(f"{self.path}: {self.rows_written} of {self.height} rows written")
        self._f.write(_chunk(b"IDAT", self._z.flush()) + _chunk(b"IEND", b""))
        self._f.flush()
        os.fsync(self._f.fileno())
        self._f.close()
        os.replace(self._tmp, self.path)

    def abort(self) -> None:
        if not self._f.closed:
            self._f.close()
        self._tmp.unlink(missing_ok=True)

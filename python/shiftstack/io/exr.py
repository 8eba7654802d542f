"""OpenEXR reading and writing of named float channels (through the `OpenEXR` package)."""

from __future__ import annotations

import contextlib
import ctypes
import errno
import os
import sys
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import Imath
import numpy as np
import OpenEXR

from ..errors import StackFormatError
from .atomic import temporary_for, write_atomic

__all__ = [
    "RowReader",
    "RowWriter",
    "read_channels",
    "read_all_channels",
    "read_rgb",
    "write_channels",
    "write_rgb",
]


_FD_LOCK = threading.Lock()


@contextlib.contextmanager
def _library_messages() -> Iterator[list[str]]:
    """Captures what the OpenEXR library prints on file descriptors 1 and 2 while the block
    runs (it reports damaged files there, besides raising or not), so that our one-line
    errors can quote it and the terminal gets no stray lines."""
    lines: list[str] = []
    with _FD_LOCK, tempfile.TemporaryFile(mode="w+b") as sink:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (AttributeError, ValueError):
                pass
        saved = [os.dup(1), os.dup(2)]
        os.dup2(sink.fileno(), 1)
        os.dup2(sink.fileno(), 2)
        try:
            yield lines
        finally:
            # What the library buffered (in Python's streams, which its bindings may print
            # to, or in C's stdio) must land in the sink now, not on the terminal later.
            for stream in (sys.stdout, sys.stderr):
                try:
                    stream.flush()
                except (AttributeError, ValueError):
                    pass
            _flush_c_stdio()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)
            sink.seek(0)
            text = sink.read(64 * 1024).decode("utf-8", "replace")
            lines.extend(line.strip() for line in text.splitlines() if line.strip())


def _flush_c_stdio() -> None:
    """fflush(NULL): C's stdio buffers (where C++ streams write too) are flushed."""
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):
        pass


def _why(e: BaseException | None, lines: list[str]) -> str:
    """The most specific reason: the library's message where it printed one (a progress
    bar drawn meanwhile by another thread may be among the lines: skip it)."""
    said = ([ln for ln in lines if "EXR_ERR" in ln]
            or [ln for ln in lines if not ln.startswith("Warning:") and "\r" not in ln])
    if said:
        return _one_line(Exception(said[0].split(": ", 1)[-1]))
    return _one_line(e) if e is not None else "unknown error"


#: The most pixels one part of a file may claim before its pixels are read (a 16K x 16K
#: image); larger headers are refused without allocating for them.
MAX_PIXELS = 1 << 28


def check_file(path: Path) -> None:
    """Raises StackFormatError, saying what `path` is instead, unless it is a readable file."""
    try:
        if path.is_file():
            return
        if path.is_dir():
            raise StackFormatError(f"{path}: is a folder, not a file")
        if path.is_symlink():
            path.resolve(strict=True)  # raises for a loop or a missing target
    except FileNotFoundError:
        raise StackFormatError(f"{path}: is a symbolic link to {os.readlink(path)}, which does "
                               "not exist") from None
    except (RuntimeError, OSError) as e:  # Python < 3.13 reports a loop as RuntimeError
        loop = "loop" in str(e).lower() or getattr(e, "errno", None) == errno.ELOOP
        raise StackFormatError(f"{path}: is a symbolic link "
                               + ("loop" if loop else f"that cannot be followed ({e})")) from None
    if path.exists():
        raise StackFormatError(f"{path}: is not a regular file")
    raise StackFormatError(f"{path}: file not found")


def read_channels(path: str | os.PathLike[str], expected: tuple[int, int] | None = None,
                  what: str = "image", expected_from: str = "expected") -> dict[str, np.ndarray]:
    """Every float channel of an EXR file as float32 (H, W) arrays (half is widened); see
    `read_all_channels` for multi-part files and `expected`. A file that cannot be read
    raises `StackFormatError` naming it."""
    return read_all_channels(path, expected, what, expected_from)[0]


def _check_header(path: Path, expected: tuple[int, int] | None, what: str,
                  expected_from: str = "expected") -> list[list[str]]:
    """Reads the header only, and refuses sizes that are not `expected` (width, height) or
    exceed `MAX_PIXELS`: a damaged or hostile header must not make us allocate for it.
    Returns the channel names of each part."""
    try:
        with _library_messages() as said, OpenEXR.File(str(path), header_only=True) as f:
            windows = [p.header.get("dataWindow") for p in f.parts]
            listed = [list(p.header.get("channels", [])) for p in f.parts]
    except Exception as e:
        raise StackFormatError(f"{path}: not a readable OpenEXR file ({_why(e, said)})") from None
    if not windows:
        raise StackFormatError(f"{path}: not a readable OpenEXR file (no parts)")
    for dw in windows:
        try:
            (x0, y0), (x1, y1) = (int(v) for v in dw[0]), (int(v) for v in dw[1])
        except (TypeError, ValueError, IndexError):
            raise StackFormatError(f"{path}: no valid data window in the header") from None
        w, h = x1 - x0 + 1, y1 - y0 + 1
        if w <= 0 or h <= 0:
            raise StackFormatError(f"{path}: the header claims an empty {w}x{h} image")
        if expected is not None and (w, h) != tuple(expected):
            raise StackFormatError(f"{path}: {what} is {w}x{h} pixels, {expected_from} "
                                   f"{expected[0]}x{expected[1]}")
        if w * h > MAX_PIXELS:
            raise StackFormatError(f"{path}: the header claims {w}x{h} pixels, more than the "
                                   f"{MAX_PIXELS} supported")
    return listed


def read_all_channels(path: str | os.PathLike[str], expected: tuple[int, int] | None = None,
                      what: str = "image", expected_from: str = "expected"
                      ) -> tuple[dict[str, np.ndarray], dict[str, object]]:
    """Every channel of every part, as float32 (H, W) arrays, and the first part's header.

    In a multi-part file a channel is named `<part>.<channel>` unless its name already
    starts with the part's name (renderers write both forms). The header is checked
    before any pixel is read: every part must be `expected` = (width, height) where given,
    and at most `MAX_PIXELS`.
    """
    path = Path(path)
    check_file(path)
    listed = _check_header(path, expected, what, expected_from)
    out: dict[str, np.ndarray] = {}
    said: list[str] = []
    try:
        with _library_messages() as said, OpenEXR.File(str(path), separate_channels=True) as f:
            parts = f.parts
            header = dict(parts[0].header) if parts else {}
            got = 0
            for part in parts:
                pname = part.name() if len(parts) > 1 else ""
                for name, ch in part.channels.items():
                    full = name if not pname or name.startswith(pname + ".") else f"{pname}.{name}"
                    out[full] = ch.pixels
                    got += ch.pixels is not None
    except StackFormatError:
        raise
    except Exception as e:
        raise StackFormatError(f"{path}: not a readable OpenEXR file ({_why(e, said)})") from None
    # The library reports damaged pixel data by printing and leaving channels out.
    if got < sum(len(c) for c in listed):
        raise StackFormatError(f"{path}: the pixel data cannot be read, the file is truncated "
                               f"or damaged ({_why(None, said)})")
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


def read_rgb(path: str | os.PathLike[str], expected: tuple[int, int] | None = None) -> np.ndarray:
    """An EXR's channels R, G, B as one (H, W, 3) float32 image (of `expected` (W, H))."""
    ch = read_channels(path, expected)
    missing = [c for c in "RGB" if c not in ch]
    if missing:
        raise StackFormatError(f"{path}: no channel{'s' if len(missing) > 1 else ''} "
                               f"{', '.join(missing)} (the file has {', '.join(sorted(ch))})")
    return np.stack([ch["R"], ch["G"], ch["B"]], axis=-1)


def write_rgb(path: str | os.PathLike[str], rgb: np.ndarray) -> None:
    """Writes an (H, W, 3) linear image as channels R, G, B."""
    rgb = np.asarray(rgb, dtype=np.float32)
    write_channels(path, {"R": rgb[..., 0], "G": rgb[..., 1], "B": rgb[..., 2]})


# Out-of-core access goes through OpenEXR's scanline interface (`InputFile.channels` with a
# row range, `OutputFile.writePixels`), which decodes and encodes only the chunks of the rows
# asked for: 16 rows per chunk for ZIP, the frames' compression. The `File` API of the same
# package reads and writes whole images only. The scanline interface is marked deprecated
# in OpenEXR 3.5; requirements.txt pins the version that has it.


def _float_type():  # the scanline interface's pixel-type object
    return Imath.PixelType(Imath.PixelType.FLOAT)


class RowReader:
    """Rows of named float channels of one scanline or tiled EXR file, read by range.

    Construction checks the size and the channels (no pixels are decoded); `read(y0, y1)`
    returns rows y0..y1 (0-based, top first) of each channel as float32 (rows, W) arrays,
    half channels widened. Errors are `StackFormatError`s naming the file.

    The file is open only while a read runs: an open file keeps decoded chunks in memory,
    which adds up over the K frames of a stack.
    """

    def __init__(self, path: str | os.PathLike[str], channels: tuple[str, ...] | list[str],
                 width: int, height: int, what: str = "frame",
                 expected_from: str = "expected") -> None:
        self.path = Path(path)
        self.channels = list(channels)
        check_file(self.path)
        f = self._open()
        try:
            header = f.header()
        finally:
            f.close()
        dw = header["dataWindow"]
        self._y_min = int(dw.min.y)
        size = (int(dw.max.x) - int(dw.min.x) + 1, int(dw.max.y) - self._y_min + 1)
        have = header.get("channels", {})
        missing = [c for c in self.channels if c not in have]
        if missing:
            raise StackFormatError(
                f"{self.path}: missing channel{'s' if len(missing) > 1 else ''} "
                f"{', '.join(missing)} (the file has {', '.join(sorted(have)) or 'no channels'})"
            )
        if size != (width, height):
            raise StackFormatError(f"{self.path}: {what} is {size[0]}x{size[1]} pixels, "
                                   f"{expected_from} {width}x{height}")
        self.width, self.height = width, height

    def _open(self) -> Any:
        try:
            return OpenEXR.InputFile(str(self.path))
        except Exception as e:
            raise StackFormatError(f"{self.path}: not a readable OpenEXR file ({_one_line(e)})") from None

    def read(self, y0: int, y1: int, channels: list[str] | None = None) -> dict[str, np.ndarray]:
        """Rows y0..y1 of `channels` (default: all the reader's)."""
        names = self.channels if channels is None else channels
        if not 0 <= y0 < y1 <= self.height:
            raise ValueError(f"rows {y0}..{y1} are outside 0..{self.height}")
        f = self._open()
        said: list[str] = []
        try:
            with _library_messages() as said:
                data = f.channels(names, _float_type(), self._y_min + y0, self._y_min + y1 - 1)
        except Exception as e:
            raise StackFormatError(
                f"{self.path}: cannot read rows {y0}..{y1} ({_why(e, said)}; the file may be "
                "truncated or damaged)"
            ) from None
        finally:
            f.close()
        rows = y1 - y0
        out = {}
        for name, raw in zip(names, data):
            a = np.frombuffer(raw, dtype=np.float32)
            if a.size != rows * self.width:
                raise StackFormatError(f"{self.path}: channel {name!r} gave {a.size} values for "
                                       f"{rows} rows of {self.width}")
            out[name] = a.reshape(rows, self.width)
        return out


class RowWriter:
    """Writes a ZIP-compressed scanline EXR of float channels from top to bottom, a few rows
    at a time, into a temporary file that `commit` renames onto `path` (`abort` removes it):
    a reader never sees a partial file and a failure leaves the old one."""

    def __init__(self, path: str | os.PathLike[str], channels: tuple[str, ...] | list[str],
                 width: int, height: int) -> None:
        self.path = Path(path)
        self.channels = list(channels)
        self.width, self.height, self.rows_written = width, height, 0
        fd, self._tmp = temporary_for(self.path)
        os.close(fd)
        header = OpenEXR.Header(width, height)
        header["compression"] = Imath.Compression(Imath.Compression.ZIP_COMPRESSION)
        header["channels"] = {c: Imath.Channel(_float_type()) for c in self.channels}
        try:
            self._file = OpenEXR.OutputFile(str(self._tmp), header)
        except BaseException:
            self._tmp.unlink(missing_ok=True)
            raise

    def write(self, rows: dict[str, np.ndarray]) -> None:
        n = next(iter(rows.values())).shape[0]
        if self.rows_written + n > self.height:
            raise ValueError(f"{self.path}: {self.rows_written + n} rows for an image of {self.height}")
        self._file.writePixels(
            {c: np.ascontiguousarray(rows[c], dtype=np.float32).tobytes() for c in self.channels}, n
        )
        self.rows_written += n

    def commit(self) -> None:
        if self.rows_written != self.height:
            raise ValueError(f"{self.path}: {self.rows_written} of {self.height} rows written")
        self._file.close()
        self._file = None
        os.replace(self._tmp, self.path)

    def abort(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
        self._tmp.unlink(missing_ok=True)

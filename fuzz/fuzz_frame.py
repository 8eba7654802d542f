"""Byte-level fuzzing of the frame and manifest loaders with atheris (libFuzzer).

    python fuzz/fuzz_frame.py frame  CORPUS_DIR [-runs=N] [-max_total_time=S]
    python fuzz/fuzz_frame.py manifest CORPUS_DIR [-runs=N]

Every input must end in a `StackFormatError` or a valid result; any other exception (or a
crash of the OpenEXR library) is a finding, and libFuzzer keeps the input as crash-*.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
from pathlib import Path

import atheris

with atheris.instrument_imports():
    from shiftstack.errors import StackFormatError
    from shiftstack.io.stackdir import load_frame, parse_manifest

WIDTH, HEIGHT = 8, 6
_TMP = Path(tempfile.mkdtemp(prefix="shiftstack-fuzz-")) / "frame.exr"


def frame_input(data: bytes) -> None:
    _TMP.write_bytes(data)
    try:
        out = load_frame(_TMP, WIDTH, HEIGHT)
    except StackFormatError:
        return
    assert out["color"].shape == (HEIGHT, WIDTH, 3)


def manifest_input(data: bytes) -> None:
    try:
        value = json.loads(data.decode("utf-8", errors="replace"))
    except (ValueError, RecursionError):
        return
    try:
        parse_manifest(value, "fuzz")
    except StackFormatError:
        return


def main() -> None:
    target = {"frame": frame_input, "manifest": manifest_input}[sys.argv[1]]
    argv = [sys.argv[0], *sys.argv[2:]]
    atheris.Setup(argv, target)
    atheris.Fuzz()


if __name__ == "__main__":
    os.environ.setdefault("OPENEXR_THREADS", "0")
    main()

"""Frame files under each lossless EXR compression: size on disk, write time, and read time
whole (OpenEXR's `File` API, as `load_stack` reads) and in 64-row strips (the scanline
interface, as `shiftstack denoise` reads), all ten channels as float32.

    .venv/bin/python tools/perf/exr_layout.py [--out out/exr-layout] [--rounds 3]
        [--width 3840 --height 2160] [--json FILE]

Two frames: a real render (bundled classroom, 640 px, 4 spp, box filter, rendered into
OUT once by `shiftstack render`), whose sizes show what compression does on rendered
content, and the synthetic 4K frame `shiftstack bench --out-of-core` streams (noisy colour
over flat buffers), whose times are those of a large frame. Every file is read back and
compared with what was written: a compression that changes a bit is reported as lossy.
Times are the best of the rounds.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import OpenEXR

from shiftstack.bench.out_of_core import write_synthetic_stack
from shiftstack.io.exr import RowReader, read_all_channels
from shiftstack.io.stackdir import FRAME_CHANNELS, frame_file_name

COMPRESSIONS = {
    "none": OpenEXR.NO_COMPRESSION,
    "rle": OpenEXR.RLE_COMPRESSION,
    "zips": OpenEXR.ZIPS_COMPRESSION,
    "zip": OpenEXR.ZIP_COMPRESSION,
    "piz": OpenEXR.PIZ_COMPRESSION,
    "zstd": OpenEXR.ZSTD_COMPRESSION,
}
STRIP_ROWS = 64
CHANNELS = [c for names in FRAME_CHANNELS.values() for c in names]


def _best(rounds: int, f, *args) -> float:
    times = []
    for _ in range(rounds):
        t = time.perf_counter()
        f(*args)
        times.append(time.perf_counter() - t)
    return min(times)


def _write(path: Path, channels: dict[str, np.ndarray], compression: object) -> None:
    header = {"compression": compression, "type": OpenEXR.scanlineimage}
    # The File API replaces the dict's arrays with its channel objects: give it a copy.
    with OpenEXR.File(header, dict(channels)) as f:
        f.write(str(path))


def _read_strips(path: Path, width: int, height: int) -> dict[str, np.ndarray]:
    reader = RowReader(path, CHANNELS, width, height)
    parts = [reader.read(y, min(y + STRIP_ROWS, height)) for y in range(0, height, STRIP_ROWS)]
    return {c: np.concatenate([p[c] for p in parts]) for c in CHANNELS}


def measure(frame: dict[str, np.ndarray], work: Path, rounds: int, log=print,
            compressions: dict[str, object] = COMPRESSIONS) -> list[dict]:
    height, width = frame[CHANNELS[0]].shape
    rows = []
    for name, compression in compressions.items():
        path = work / f"{name}.exr"
        write_s = _best(rounds, _write, path, frame, compression)
        whole, _ = read_all_channels(path)
        strips = _read_strips(path, width, height)
        lossless = all(np.array_equal(whole[c].view(np.uint32), frame[c].view(np.uint32))
                       and np.array_equal(strips[c].view(np.uint32), frame[c].view(np.uint32))
                       for c in CHANNELS)
        row = {
            "compression": name,
            "bytes": path.stat().st_size,
            "write_s": write_s,
            "read_whole_s": _best(rounds, read_all_channels, path),
            "read_strips_s": _best(rounds, _read_strips, path, width, height),
            "lossless": lossless,
        }
        log(f"  {name:5s} {row['bytes'] / 1e6:8.1f} MB  write {row['write_s']:.2f} s  "
            f"read {row['read_whole_s']:.2f} s whole, {row['read_strips_s']:.2f} s in strips"
            + ("" if lossless else "  (LOSSY)"))
        rows.append(row)
        path.unlink()
    return rows


def _frame(path: Path) -> dict[str, np.ndarray]:
    channels, _ = read_all_channels(path)
    return {c: np.ascontiguousarray(channels[c]) for c in CHANNELS}


def rendered_frame(out: Path) -> Path:
    stack = out / "classroom-640"
    path = stack / frame_file_name(0)
    if not path.is_file():
        subprocess.run([sys.executable, "-m", "shiftstack", "render", "scenes/classroom/scene.xml",
                        "--frames", "1", "--spp", "4", "--width", "640", "--pixel-filter", "box",
                        "--out", str(stack), "--no-progress"], check=True)
    return path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("out/exr-layout"))
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--width", type=int, default=3840, help="the synthetic frame's width")
    ap.add_argument("--height", type=int, default=2160)
    ap.add_argument("--json", type=Path, default=None, help="also write the numbers to FILE")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)

    frames = {}
    print("rendered frame (classroom, 640 px, 4 spp)")
    frames["rendered"] = (_frame(rendered_frame(args.out)), "a render of classroom (4 spp, box filter)")
    with tempfile.TemporaryDirectory(dir=args.out) as tmp:
        write_synthetic_stack(Path(tmp), args.width, args.height, 1, log=lambda _: None)
        frames["synthetic"] = (_frame(Path(tmp) / frame_file_name(0)),
                               "the synthetic frame of `shiftstack bench --out-of-core`")
    results = {}
    for key, (frame, what) in frames.items():
        height, width = frame[CHANNELS[0]].shape
        print(f"{key}: {what}")
        with tempfile.TemporaryDirectory(dir=args.out) as tmp:
            results[key] = {"what": what, "width": width, "height": height,
                            "rows": measure(frame, Path(tmp), args.rounds)}
    if args.json is not None:
        data = {"date": time.strftime("%Y-%m-%d"), "openexr": OpenEXR.__version__,
                "cpu": platform.processor() or platform.machine(), "rounds": args.rounds,
                "strip_rows": STRIP_ROWS, "frames": results}
        args.json.write_text(json.dumps(data, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

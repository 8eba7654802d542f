"""`shiftstack bench --device gpu`: every mode on the GPU (adaptive; shift and noshift with
r = 3), next to Open Image Denoise on the same image and (where its CUDA device is there)
the same card, in one run. Each row gives the whole denoise's time, megapixels per second,
its steps apart (the CPU's preparation, the planes' upload, the kernels, the read-back, the
CPU's finish) and the ratio to OIDN's execute (quality high, HDR, albedo + normal; its
upload and read-back apart too). Best of `repeats` after a warm-up run; the stacks are
`bench.filter`'s."""

from __future__ import annotations

import json
import platform
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from .. import _core
from ..core.device import adapters, place
from ..core.params import DEFAULTS, validate_params
from ..core.stack import Stack, core_offsets
from ..io.atomic import write_text_atomic
from .filter import synthetic_stack

__all__ = ["GpuBenchConfig", "run_gpu_bench", "oidn_timed", "main_gpu_bench", "weights"]

#: The sizes the issue's targets name: 1080p and 4K.
SIZES = ((1920, 1080), (3840, 2160))


@dataclass
class GpuBenchConfig:
    sizes: tuple[tuple[int, int], ...] = SIZES
    frames: tuple[int, ...] = (4, 16)
    repeats: int = 3
    oidn: bool = True
    #: Also time the CPU core on the same stack (slow at 4K on few cores).
    cpu: bool = False
    modes: tuple[str, ...] = ("adaptive", "shift", "noshift")
    #: Window radius of modes shift and noshift.
    radius: int = 3


@dataclass
class GpuBenchResult:
    device: str
    oidn_device: str
    machine: dict[str, Any]
    rows: list[dict[str, Any]] = field(default_factory=list)
    seconds: float = 0.0
    date: str = field(default_factory=lambda: time.strftime("%Y-%m-%d"))


def oidn_timed(color: np.ndarray, albedo: np.ndarray, normal: np.ndarray,
               device_type: int, repeats: int = 3) -> dict[str, float]:
    """OIDN (RT, quality high, HDR, albedo + normal) on one device, through its buffers:
    the best upload, execute and read-back seconds of `repeats` runs after a warm-up (the
    filter's commit, which loads its weights, is not counted); and the output."""
    import pyoidn

    h, w, _ = color.shape
    dev = pyoidn.Device(device_type)
    dev.commit()
    names = {"color": color, "albedo": albedo, "normal": normal}
    bufs = {n: pyoidn.Buffer(dev, a.nbytes) for n, a in names.items()}
    out_buf = pyoidn.Buffer(dev, color.nbytes)
    flt = pyoidn.Filter(dev, "RT")
    for n, b in bufs.items():
        flt.set_image(n, b, pyoidn.OIDN_FORMAT_FLOAT3, w, h)
    flt.set_image("output", out_buf, pyoidn.OIDN_FORMAT_FLOAT3, w, h)
    flt.set_bool("hdr", True)
    flt.set_quality(pyoidn.OIDN_QUALITY_HIGH)
    flt.commit()
    out = np.empty_like(color)
    best = {"upload": np.inf, "execute": np.inf, "readback": np.inf}
    for i in range(repeats + 1):
        t = time.perf_counter()
        for n, b in bufs.items():
            b.write(0, names[n].nbytes, np.ascontiguousarray(names[n]))
        dev.wait()
        up = time.perf_counter() - t
        t = time.perf_counter()
        flt.execute()
        dev.wait()
        ex = time.perf_counter() - t
        t = time.perf_counter()
        out_buf.read(0, out.nbytes, out)
        rb = time.perf_counter() - t
        if i:  # the first run warms up
            best = {"upload": min(best["upload"], up), "execute": min(best["execute"], ex),
                    "readback": min(best["readback"], rb)}
    for b in [*bufs.values(), out_buf]:
        b.release()
    flt.release()
    dev.release()
    return {**best, "output": out}  # type: ignore[dict-item]


def _oidn_device() -> tuple[int | None, str]:
    try:
        import pyoidn
    except ImportError as e:
        return None, f"skipped: pyoidn is not installed ({e})"
    if pyoidn.Device.is_cuda_available():
        return pyoidn.OIDN_DEVICE_TYPE_CUDA, "cuda"
    return pyoidn.OIDN_DEVICE_TYPE_CPU, "cpu (no CUDA device)"


def _denoise(stack: Stack, gpu: bool | None, mode: str, radius: int) -> dict[str, Any]:
    offsets, sobol = core_offsets(stack.offsets)
    return _core.denoise(stack.color, stack.albedo, stack.normal, stack.depth, offsets,
                         gpu=gpu, sobol=sobol, keep_frames=False,
                         **validate_params(mode=mode, radius=radius))


def _best_run(stack: Stack, gpu: bool | None, repeats: int, mode: str = "adaptive",
              radius: int = 3) -> tuple[float, dict[str, float], dict[str, Any]]:
    """The best time of `repeats`, its steps' seconds, and how many bands the card took
    with the kernels' seconds by the card's clock (None without timestamps) and the most
    bytes of storage it held at once."""
    _denoise(stack, gpu, mode, radius)  # warm-up: the device, the pipeline, the pages
    best, parts, card = np.inf, {}, {}
    for _ in range(repeats):
        t = time.perf_counter()
        out = _denoise(stack, gpu, mode, radius)
        dt = time.perf_counter() - t
        if dt < best:
            best, parts = dt, dict(out.get("gpu_seconds") or {})
            card = {"bands": out.get("gpu_bands"), "on_card": out.get("gpu_on_card"),
                    "card_bytes": out.get("gpu_card_bytes")}
    return best, parts, card


def run_gpu_bench(cfg: GpuBenchConfig, device: str = "gpu", log: Any = print,
                  on_row: Any = None) -> GpuBenchResult:
    """Times the rows of `cfg` on `device` ("gpu": the best adapter, software included);
    `on_row(result)` after each row, so that a run cut off keeps what it measured."""
    where = place(device, "adaptive")
    if where.gpu is None:
        raise ValueError("the GPU bench needs a GPU: --device gpu (or auto with a card)")
    t0 = time.perf_counter()
    info = _core.gpu_device(where.gpu)
    oidn_type, oidn_name = _oidn_device() if cfg.oidn else (None, "skipped: --no-oidn")
    res = GpuBenchResult(device=info, oidn_device=oidn_name,
                         machine={"platform": platform.platform(), "adapters": adapters()})
    log(f"modes {', '.join(cfg.modes)} on {info}; OIDN on {oidn_name}")
    for w, h in cfg.sizes:
        for k in cfg.frames:
            stack = synthetic_stack(k, h, w, seed=k)
            oidn = None
            if oidn_type is not None:
                color = np.ascontiguousarray(stack.average())
                albedo = np.ascontiguousarray(stack.albedo.mean(0, dtype=np.float32))
                normal = np.ascontiguousarray(stack.normal.mean(0, dtype=np.float32))
                o = oidn_timed(color, albedo, normal, oidn_type, cfg.repeats)
                oidn = {k2: o[k2] for k2 in ("upload", "execute", "readback")}
            for mode in cfg.modes:
                res.rows.append(_row(stack, where.gpu, mode, cfg, oidn, log))
                res.seconds = time.perf_counter() - t0
                if on_row is not None:
                    on_row(res)
            del stack
    res.seconds = time.perf_counter() - t0
    return res


def weights(mode: str, w: int, h: int, k: int, radius: int) -> int:
    """The filter weights the card computes for a W x H image (borders counted as inside):
    mode adaptive's three candidates over its (2R + 1)^2 window, each from a 3 x 3 patch of
    colour terms; the paper's filter's (2r + 1)^2 x K neighbours of each of K frames (one
    averaged frame in mode noshift). Divided by the card's kernel seconds, the rate to hold
    against its peak."""
    if mode == "adaptive":
        r = DEFAULTS["search_radius"]
        return 3 * (2 * r + 1) ** 2 * w * h
    frames = 1 if mode == "noshift" else k
    return (2 * radius + 1) ** 2 * frames * frames * w * h


def _row(stack: Stack, gpu: bool, mode: str, cfg: GpuBenchConfig,
         oidn: dict[str, float] | None, log: Any) -> dict[str, Any]:
    k, h, w = stack.frames, stack.height, stack.width
    row: dict[str, Any] = {"mode": mode, "width": w, "height": h, "frames": k,
                           "radius": None if mode == "adaptive" else cfg.radius}
    what = f"  {mode:8s} {w}x{h} K={k:<2d}"
    try:
        seconds, parts, card = _best_run(stack, gpu, cfg.repeats, mode, cfg.radius)
    except RuntimeError as e:  # over the card's limits in one piece: out of core runs it
        row["error"] = str(e)
        log(f"{what}: {e}")
        return row
    row.update(seconds=seconds, mpix_per_s=w * h / seconds / 1e6, steps=parts, **card)
    if card["on_card"]:
        row["weights_per_s_on_card"] = weights(mode, w, h, k, cfg.radius) / card["on_card"]
    if cfg.cpu:
        row["cpu_seconds"] = _best_run(stack, None, cfg.repeats, mode, cfg.radius)[0]
    if oidn is not None:
        row["oidn"] = oidn
        row["oidn_ratio"] = seconds / oidn["execute"]
    steps = ", ".join(f"{n} {v:.3f}" for n, v in parts.items())
    extra = (f", {row['oidn_ratio']:.2f}x OIDN's execute ({oidn['execute']:.3f} s)"
             if oidn is not None else "")
    if "cpu_seconds" in row:
        extra += f", CPU {row['cpu_seconds']:.3f} s"
    on_card = f", kernels {card['on_card']:.4f} s by the card's clock" if card["on_card"] else ""
    held = card["card_bytes"] / 2**20
    log(f"{what}: {seconds:7.3f} s, {row['mpix_per_s']:7.2f} MP/s ({steps}; {card['bands']} bands"
        f"{on_card}, {held:.0f} MiB on the card at most){extra}")
    return row


def main_gpu_bench(cfg: GpuBenchConfig, device: str, json_path: str | None) -> int:
    """Runs the bench, the JSON (where asked for) rewritten after every row."""
    def save(res: GpuBenchResult) -> None:
        if json_path:
            write_text_atomic(json_path, json.dumps(asdict(res), indent=2) + "\n")

    save(run_gpu_bench(cfg, device, log=lambda m: print(m, flush=True), on_row=save))
    return 0

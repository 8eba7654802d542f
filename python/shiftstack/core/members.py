"""Mode ensemble's members: denoisers that each turn a stack (the whole, or one of its
halves) into one HDR image. Each is a function of the stack and the filter settings; one
whose dependency is missing says so (`MemberUnavailable`) instead of running."""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import _core
from .device import place
from .filter import filter_stack, run_placed
from .nfor import miss_depth_for, nfor
from .params import validate_params
from .stack import Stack, core_offsets

__all__ = ["MEMBERS", "DEFAULT_MEMBERS", "MemberUnavailable", "Settings", "oidn_denoise",
           "oidn_available", "run_member", "Rows", "Exposure", "member_halo", "run_member_rows",
           "OIDN_MARGIN", "member_unavailable"]

#: Rows of context OIDN is given either side of the rows it must deliver, out of core: more
#: than half its network's receptive field (222 px at quality high), the overlap of its own
#: tiles. Its result then differs from the whole image's only by the network's reach.
OIDN_MARGIN = 128


class MemberUnavailable(Exception):
    """A member cannot run on this machine or on this stack (the message says why)."""


@dataclass(frozen=True)
class Settings:
    """What the members share: threads, the adaptive member's filter parameters and device."""

    threads: int = 0
    params: dict[str, Any] = field(default_factory=dict)
    device: str | None = None
    #: Filled by the members that can run on a GPU: where they ran ("cpu", or the card).
    ran_on: dict[str, str] = field(default_factory=dict)


def _average(stack: Stack, s: Settings) -> np.ndarray:
    return stack.average()


def _adaptive(stack: Stack, s: Settings) -> np.ndarray:
    p = {**s.params, "mode": "adaptive"}
    r = filter_stack(stack, threads=s.threads, keep_frames=False, device=s.device, **p)
    s.ran_on["adaptive"] = r.device
    return r.hdr


def member_unavailable(name: str, frames: int) -> str | None:
    """Why member `name` cannot run on a half of `frames` frames here, or None."""
    if name == "nfor" and (frames < 2 or frames % 2):
        return (f"NFOR makes two halves of the frames it is given; a half of this stack has "
                f"{frames} frames (K a multiple of 4 gives every half an even count)")
    if name in ("oidn", "oidn-color"):
        ok, why = oidn_available()
        return None if ok else why
    return None


def _nfor(stack: Stack, s: Settings) -> np.ndarray:
    why = member_unavailable("nfor", stack.frames)
    if why:
        raise MemberUnavailable(why)
    return nfor(stack, threads=s.threads)


def oidn_available() -> tuple[bool, str]:
    """Whether Open Image Denoise (`pyoidn`) can be imported, and why not."""
    try:
        import pyoidn  # noqa: F401
    except ImportError as e:
        return False, f"pyoidn is not installed ({e}; pip install 'shiftstack[oidn]')"
    return True, ""


def oidn_denoise(color: np.ndarray, albedo: np.ndarray | None = None,
                 normal: np.ndarray | None = None, input_scale: float | None = None) -> np.ndarray:
    """Open Image Denoise, quality high, HDR, with the auxiliary images where given:
    (H, W, 3) float32. `input_scale`: the exposure the network sees the colour at (OIDN's
    `inputScale`); None: OIDN's own automatic exposure of `color`."""
    import pyoidn

    color = np.ascontiguousarray(color, np.float32)
    aux: dict[str, np.ndarray] = {}
    if albedo is not None and normal is not None:
        aux = {"albedo": np.ascontiguousarray(albedo, np.float32),
               "normal": np.ascontiguousarray(normal, np.float32)}
    if input_scale is None:
        return np.asarray(pyoidn.denoise(color, hdr=True, quality="high", **aux), np.float32)
    out = np.empty_like(color)
    with _OIDN_LOCK:
        device = _oidn_device()
        flt = pyoidn.Filter(device, pyoidn.OIDN_FILTER_TYPE_RT)
        try:
            flt.set_image(pyoidn.OIDN_IMAGE_COLOR, color, pyoidn.OIDN_FORMAT_FLOAT3)
            for name, img in aux.items():
                flt.set_image(name, img, pyoidn.OIDN_FORMAT_FLOAT3)
            flt.set_image(pyoidn.OIDN_IMAGE_OUTPUT, out, pyoidn.OIDN_FORMAT_FLOAT3)
            flt.set_bool("hdr", True)
            flt.set_float("inputScale", float(input_scale))
            flt.set_quality(pyoidn.OIDN_QUALITY_HIGH)
            flt.commit()
            flt.execute()
            _oidn_check(device)
        finally:
            flt.release()
    return out


_OIDN_LOCK = threading.Lock()
_OIDN: list[Any] = []


def _oidn_device() -> Any:
    """One committed CPU device for the process (creating one costs more than a small
    image's denoise), kept until the process exits."""
    import pyoidn

    if not _OIDN:
        device = pyoidn.Device()
        device.commit()
        _oidn_check(device)
        _OIDN.append(device)
    return _OIDN[0]


def _oidn_check(device: Any) -> None:
    import pyoidn.capi as capi

    message = capi.oidn_ffi.new("const char**")
    code = int(capi.oidn_Capi.oidnGetDeviceError(device._device, message))
    if code:
        text = (capi.oidn_ffi.string(message[0]).decode("utf-8", "replace")
                if message[0] != capi.oidn_ffi.NULL else "no message")
        raise RuntimeError(f"OIDN failed (error {code}): {text}")


class Exposure:
    """OIDN's automatic exposure of an image (H x W), gathered a few rows at a time: the
    image's luminance averaged over bins of at most 16 x 16 pixels, 0.18 over the
    geometric mean of the bins brighter than 1e-8. Strip by strip it gives the whole
    image's exposure, which OIDN on one strip alone cannot know."""

    _BIN, _KEY, _EPS = 16, 0.18, 1e-8

    def __init__(self, height: int, width: int) -> None:
        self.height, self.width = height, width
        nh, nw = -(-height // self._BIN), -(-width // self._BIN)
        self._rows = np.arange(nh + 1) * height // nh
        self._cols = np.arange(nw + 1) * width // nw
        self._sums = np.zeros((nh, nw))

    def add(self, rgb: np.ndarray, first_row: int) -> Exposure:
        """Rows first_row.. of the image, (n, W, 3)."""
        c = np.clip(np.nan_to_num(np.asarray(rgb, np.float64), nan=0.0, posinf=0.0), 0.0, None)
        lum = c @ np.array([0.212671, 0.715160, 0.072169])
        per_col = np.add.reduceat(lum, self._cols[:-1], axis=1)
        bins = np.searchsorted(self._rows, first_row + np.arange(lum.shape[0]), side="right") - 1
        np.add.at(self._sums, bins, per_col)
        return self

    @classmethod
    def of(cls, rgb: np.ndarray) -> float:
        """The exposure of a whole (H, W, 3) image."""
        return cls(rgb.shape[0], rgb.shape[1]).add(rgb, 0).value()

    def value(self) -> float:
        area = np.outer(np.diff(self._rows), np.diff(self._cols))
        mean = self._sums / area
        lit = mean[mean > self._EPS]
        return float(self._KEY / np.exp2(np.log2(lit).mean())) if lit.size else 1.0


def _oidn_inputs(stack: Stack, aux: bool
                 ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    why = member_unavailable("oidn", stack.frames)
    if why:
        raise MemberUnavailable(why)
    if not aux:
        return stack.average(), None, None
    return (stack.average(), np.nan_to_num(stack.albedo.mean(0, dtype=np.float32)),
            np.nan_to_num(stack.normal.mean(0, dtype=np.float32)))


def _oidn(stack: Stack, s: Settings) -> np.ndarray:
    images = _oidn_inputs(stack, True)
    return oidn_denoise(*images, input_scale=Exposure.of(images[0]))


def _oidn_color(stack: Stack, s: Settings) -> np.ndarray:
    color, _, _ = _oidn_inputs(stack, False)
    return oidn_denoise(color, input_scale=Exposure.of(color))


#: Every member by name, in the order the ensemble lists them. OIDN runs twice: with the
#: albedo and normal it keeps their edges, without them it smooths where they mislead
#: (textures under noise, glossy reflections); the ensemble takes each where it is better.
MEMBERS: dict[str, Callable[[Stack, Settings], np.ndarray]] = {
    "average": _average,
    "adaptive": _adaptive,
    "nfor": _nfor,
    "oidn": _oidn,
    "oidn-color": _oidn_color,
}
#: The members that run unless told otherwise (each where it can).
DEFAULT_MEMBERS: tuple[str, ...] = tuple(MEMBERS)


def run_member(name: str, stack: Stack, settings: Settings) -> np.ndarray:
    """Member `name` on `stack`: (H, W, 3) float32, non-finite values as 0."""
    out = np.asarray(MEMBERS[name](stack, settings), np.float32)
    return np.nan_to_num(out, nan=0.0, posinf=0.0, neginf=0.0)


@dataclass(frozen=True)
class Rows:
    """Rows `first .. first + stack.height` of a stack of `image_height` rows, with what a
    part of the image cannot know of the whole: the depth normalisation (`depth_scale`, the
    largest finite depth; mode adaptive's), the depth NFOR gives a miss (`miss_depth`), and
    OIDN's exposure of the whole image (`exposure`). `of_whole` makes them from the whole
    image's largest finite depth and exposure."""

    stack: Stack
    first: int
    image_height: int
    depth_scale: float
    miss_depth: float
    exposure: float

    @classmethod
    def of_whole(cls, stack: Stack, first: int, image_height: int, deepest: float,
                 exposure: float) -> Rows:
        return cls(stack, first, image_height, depth_scale=deepest if deepest > 0 else 1.0,
                   miss_depth=miss_depth_for(deepest), exposure=exposure)


def member_halo(name: str, params: dict[str, Any]) -> int:
    """Rows either side of the rows a member delivers that `run_member_rows` reads."""
    if name == "adaptive":
        p = validate_params(**{**params, "mode": "adaptive"})
        return int(_core.halo("adaptive", p["radius"], p["search_radius"]))
    if name == "nfor":
        return int(_core.NFOR_HALO)
    if name in ("oidn", "oidn-color"):
        return OIDN_MARGIN
    return 0


def run_member_rows(name: str, rows: Rows, out: tuple[int, int], settings: Settings) -> np.ndarray:
    """Member `name`'s result on image rows out[0]..out[1] (inside `rows`, with the
    member's halo around them where the image has it): (n, W, 3) float32, non-finite
    values as 0. Bitwise `run_member` on the whole stack for every member but OIDN's,
    whose network sees `OIDN_MARGIN` rows either side."""
    o0, o1 = out
    st, first = rows.stack, rows.first
    if name in ("oidn", "oidn-color"):
        lo, hi = max(first, o0 - OIDN_MARGIN), min(first + st.height, o1 + OIDN_MARGIN)
        part = _rows_of(st, lo - first, hi - first)
        images = _oidn_inputs(part, name == "oidn")
        img = oidn_denoise(*images, input_scale=rows.exposure)[o0 - lo:o1 - lo]
    elif name == "nfor":
        why = member_unavailable(name, st.frames)
        if why:
            raise MemberUnavailable(why)
        lo, hi = max(first, o0 - int(_core.NFOR_HALO)), min(first + st.height, o1 + int(_core.NFOR_HALO))
        img = nfor(_rows_of(st, lo - first, hi - first), threads=settings.threads,
                   miss_depth=rows.miss_depth)[o0 - lo:o1 - lo]
    elif name == "adaptive":
        img = _adaptive_rows(rows, out, settings)
    elif name == "average":
        img = _rows_of(st, o0 - first, o1 - first).average()
    else:
        raise ValueError(f"unknown ensemble member {name!r}")
    return np.nan_to_num(np.asarray(img, np.float32), nan=0.0, posinf=0.0, neginf=0.0)


def _rows_of(stack: Stack, y0: int, y1: int) -> Stack:
    return Stack(stack.color[:, y0:y1], stack.albedo[:, y0:y1], stack.normal[:, y0:y1],
                 stack.depth[:, y0:y1], stack.offsets)


def _adaptive_rows(rows: Rows, out: tuple[int, int], s: Settings) -> np.ndarray:
    st = rows.stack
    params = validate_params(**{**s.params, "mode": "adaptive"})
    offsets, sobol = core_offsets(st.offsets)
    strip = (rows.first, rows.image_height, out[0], out[1], float(rows.depth_scale))

    def run(gpu: bool | None) -> np.ndarray:
        res = _core.denoise(st.color, st.albedo, st.normal, st.depth, offsets, threads=s.threads,
                            kernel="auto", keep_frames=False, sobol=sobol, strip=strip, gpu=gpu,
                            **params)
        s.ran_on["adaptive"] = str(res.get("device", "cpu"))
        return np.asarray(res["hdr"])

    return run_placed(place(s.device, "adaptive"), run)[0]

"""Choosing and activating a Mitsuba variant.

`auto` takes `cuda_ad_rgb` where the NVIDIA driver reports a CUDA device, else
`llvm_ad_rgb` where an LLVM library is found, else `scalar_rgb`, and says why.
`llvm_ad_rgb` needs an LLVM shared library at run time: Debian's `libllvm19` works with
mitsuba 3.9, LLVM 14 to 16 fail (an "LLVM ERROR" that aborts the process), so `auto` only
picks LLVM 19 or newer.
"""

from __future__ import annotations

import ctypes
import glob
import os
import re
from dataclasses import dataclass

from ...errors import DependencyError, missing_extra

__all__ = ["VARIANTS", "MIN_LLVM", "Choice", "find_llvm", "cuda_devices", "choose_variant",
           "activate"]

VARIANTS = ("auto", "cuda_ad_rgb", "llvm_ad_rgb", "scalar_rgb")
#: Oldest LLVM major version seen to work with the mitsuba/drjit this project pins.
MIN_LLVM = 19
_LLVM_GLOBS = (
    "/usr/lib/*/libLLVM.so.*",
    "/usr/lib/*/libLLVM-*.so*",
    "/usr/lib/llvm-*/lib/libLLVM*.so*",
    "/usr/lib64/libLLVM*.so*",
    "/usr/lib/libLLVM*.so*",
    "/usr/local/lib/libLLVM*.so*",
)
_MAJOR = re.compile(r"libLLVM(?:-|\.so\.)(\d+)")


@dataclass(frozen=True)
class Choice:
    variant: str
    reason: str
    llvm_path: str | None = None


def _major(path: str) -> int | None:
    m = _MAJOR.search(os.path.basename(path))
    return int(m.group(1)) if m else None


def find_llvm() -> str | None:
    """The newest LLVM shared library of version >= MIN_LLVM on this machine, or None."""
    found = []
    for pattern in _LLVM_GLOBS:
        for path in glob.glob(pattern):
            major = _major(path)
            if major is not None and major >= MIN_LLVM and os.path.isfile(path):
                found.append((major, path))
    return max(found)[1] if found else None


def cuda_devices() -> tuple[int, str]:
    """How many CUDA devices the NVIDIA driver reports (0 without one), and why: asked of
    the driver's library (libcuda.so.1) itself, which is what Dr.Jit's CUDA backend loads."""
    try:
        cuda = ctypes.CDLL("libcuda.so.1")
    except OSError:
        return 0, "no NVIDIA driver (libcuda.so.1)"
    count = ctypes.c_int(0)
    if cuda.cuInit(0) != 0:
        return 0, "the NVIDIA driver found no usable device (cuInit failed)"
    if cuda.cuDeviceGetCount(ctypes.byref(count)) != 0 or count.value < 1:
        return 0, "the NVIDIA driver reports no CUDA device"
    return count.value, f"{count.value} CUDA device{'s' if count.value > 1 else ''}"


def choose_variant(requested: str = "auto", gpu: bool = True) -> Choice:
    """Resolves `auto` to a variant, and says why; `gpu=False` keeps `auto` on the CPU."""
    if requested not in VARIANTS:
        raise ValueError(f"unknown variant {requested!r}; expected one of {', '.join(VARIANTS)}")
    if requested == "scalar_rgb":
        return Choice("scalar_rgb", "requested")
    if requested == "cuda_ad_rgb" or (requested == "auto" and gpu):
        n, why = cuda_devices()
        if n:
            return Choice("cuda_ad_rgb", f"found {why}")
        if requested == "cuda_ad_rgb":
            raise DependencyError(f"variant cuda_ad_rgb needs an NVIDIA GPU: {why}")
    return _cpu_choice(requested)


def _cpu_choice(requested: str) -> Choice:
    """`llvm_ad_rgb` where an LLVM library is found (or named), else `scalar_rgb`."""
    env = os.environ.get("DRJIT_LIBLLVM_PATH")
    if env:
        if not os.path.isfile(env):
            if requested == "llvm_ad_rgb":
                raise DependencyError(f"DRJIT_LIBLLVM_PATH={env} does not exist")
            return Choice("scalar_rgb", f"DRJIT_LIBLLVM_PATH={env} does not exist")
        return Choice("llvm_ad_rgb", f"LLVM from DRJIT_LIBLLVM_PATH ({env})", env)
    path = find_llvm()
    if path:
        return Choice("llvm_ad_rgb", f"found LLVM at {path}", path)
    if requested == "llvm_ad_rgb":
        raise DependencyError(
            f"variant llvm_ad_rgb needs an LLVM {MIN_LLVM}+ shared library (Debian: "
            "apt-get install libllvm19) or DRJIT_LIBLLVM_PATH pointing at one"
        )
    return Choice("scalar_rgb", f"no LLVM {MIN_LLVM}+ library found (install libllvm19 for "
                                "the faster llvm_ad_rgb)")


def activate(choice: Choice):
    """Imports mitsuba with the chosen variant and returns the module."""
    if choice.llvm_path:
        os.environ["DRJIT_LIBLLVM_PATH"] = choice.llvm_path
    try:
        import mitsuba as mi
    except ImportError as e:
        raise missing_extra("render", "rendering with Mitsuba 3", e) from None
    try:
        mi.set_variant(choice.variant)
    except Exception as e:
        if choice.variant == "scalar_rgb":
            raise DependencyError(f"mitsuba variant scalar_rgb is unavailable: {e}") from None
        if choice.variant == "cuda_ad_rgb":
            # The GPU's variant failed to start: the CPU's next best, as `auto` would pick.
            mi_, got = activate(_cpu_choice("auto"))
            return mi_, Choice(got.variant, f"cuda_ad_rgb failed to start ({e}); {got.reason}",
                               got.llvm_path)
        mi.set_variant("scalar_rgb")
        return mi, Choice("scalar_rgb", f"{choice.variant} failed to start ({e})")
    return mi, choice

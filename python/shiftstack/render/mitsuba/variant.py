"""Choosing and activating a Mitsuba variant.

`llvm_ad_rgb` needs an LLVM shared library at run time: Debian's `libllvm19` works with
mitsuba 3.9, LLVM 14 to 16 fail (an "LLVM ERROR" that aborts the process), so `auto` only
picks LLVM 19 or newer and falls back to `scalar_rgb`.
"""

from __future__ import annotations

import glob
import os
import re
from dataclasses import dataclass

from ...errors import DependencyError, missing_extra

__all__ = ["VARIANTS", "MIN_LLVM", "Choice", "find_llvm", "choose_variant", "activate"]

VARIANTS = ("auto", "llvm_ad_rgb", "scalar_rgb")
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


def choose_variant(requested: str = "auto") -> Choice:
    """Resolves `auto` to a variant, and says why."""
    if requested not in VARIANTS:
        raise ValueError(f"unknown variant {requested!r}; expected one of {', '.join(VARIANTS)}")
    env = os.environ.get("DRJIT_LIBLLVM_PATH")
    if requested == "scalar_rgb":
        return Choice("scalar_rgb", "requested")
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
        mi.set_variant("scalar_rgb")
        return mi, Choice("scalar_rgb", f"{choice.variant} failed to start ({e})")
    return mi, choice

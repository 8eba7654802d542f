"""One exception hierarchy for everything shiftstack refuses to do."""

from __future__ import annotations

__all__ = ["ShiftstackError", "StackFormatError", "RenderError", "DependencyError",
           "DeviceError", "missing_extra"]


class ShiftstackError(Exception):
    """Root of shiftstack's own errors: bad input or an unmet requirement, never a bug."""


class StackFormatError(ShiftstackError, ValueError):
    """A stack directory, manifest or frame file is missing, malformed or inconsistent."""


class RenderError(ShiftstackError):
    """The renderer could not load a scene or render a frame."""


class DeviceError(ShiftstackError):
    """The device asked for (`device="gpu"`) cannot be had, or failed while denoising."""


class DependencyError(ShiftstackError, ImportError):
    """An optional dependency (Mitsuba 3, an LLVM library) is missing."""


def missing_extra(extra: str, what: str, error: ImportError) -> DependencyError:
    """The error for an optional dependency that is not installed: which extra of the
    package brings it (`pip install 'shiftstack[EXTRA]'`)."""
    return DependencyError(f"{what} needs the optional dependencies of shiftstack[{extra}]: "
                           f"pip install 'shiftstack[{extra}]' ({error})")

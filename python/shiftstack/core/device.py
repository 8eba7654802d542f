"""Which device a denoise runs on: the CPU, or a GPU through wgpu (docs/gpu.md).

`auto` (the default, or $SHIFTSTACK_DEVICE) takes a graphics card where one is found and
the work runs there, else the CPU; it never takes a software adapter (lavapipe) by itself.
`gpu` takes the best adapter, software ones included, and fails where there is none.
`cpu` is the core's CPU kernels.
"""

from __future__ import annotations

import atexit
import os
import shutil
import sys
import tempfile
from dataclasses import dataclass

from .. import _core
from ..errors import DeviceError

__all__ = ["DEVICES", "DEVICE_ENV", "GPU_MODES", "Placement", "place", "adapters", "describe"]

DEVICES = ("auto", "cpu", "gpu")
#: The environment variable that sets the default device.
DEVICE_ENV = "SHIFTSTACK_DEVICE"
#: The modes that run on a GPU: every one.
GPU_MODES = ("adaptive", "shift", "noshift")


@dataclass(frozen=True)
class Placement:
    """Where a denoise runs: `gpu` is the core's argument (None: the CPU; True: any
    adapter; False: hardware only), `fallback` whether a failure there may retry on the
    CPU (for `auto`)."""

    gpu: bool | None
    fallback: bool = False


def _quiet_mesa() -> None:
    """Mesa's Vulkan drivers print "XDG_RUNTIME_DIR is invalid" on stderr, several times,
    whenever an instance is made where the variable is unset (a server, a container):
    give this process a private one first."""
    if not os.environ.get("XDG_RUNTIME_DIR"):
        folder = tempfile.mkdtemp(prefix="shiftstack-xdg-")
        atexit.register(shutil.rmtree, folder, True)
        os.environ["XDG_RUNTIME_DIR"] = folder


def adapters() -> list[tuple[str, str, str]]:
    """Every adapter wgpu sees, best first: (name, backend, "hardware" or "software")."""
    _quiet_mesa()
    return [tuple(a) for a in _core.gpu_adapters()]  # type: ignore[misc]


def _open(allow_software: bool) -> str:
    _quiet_mesa()
    return _core.gpu_device(allow_software)


def describe(allow_software: bool) -> tuple[str | None, str | None]:
    """The device a denoise would open (hardware only, or software adapters too), as the
    result names it, or None and why not."""
    try:
        return _open(allow_software), None
    except RuntimeError as e:
        return None, str(e)


def _requested(device: str | None) -> str:
    name = device if device is not None else os.environ.get(DEVICE_ENV, "auto")
    if name not in DEVICES:
        where = "device" if device is not None else f"${DEVICE_ENV}"
        raise ValueError(f"{where} must be one of {', '.join(DEVICES)}, got {name!r}")
    return name


def notice(msg: str) -> None:
    print(f"shiftstack: {msg}", file=sys.stderr)


def place(device: str | None, mode: str) -> Placement:
    """Resolves `device` (None: $SHIFTSTACK_DEVICE, else auto) for a denoise in `mode`."""
    name = _requested(device)
    if name == "cpu":
        return Placement(None)
    if mode not in GPU_MODES:
        raise ValueError(f"mode must be one of {', '.join(GPU_MODES)}, got {mode!r}")
    if name == "gpu":
        try:
            _open(True)
        except RuntimeError as e:
            raise DeviceError(f"--device gpu: {e}") from None
        return Placement(True)
    try:
        _open(False)
    except RuntimeError as e:
        if any(kind == "hardware" for _, _, kind in adapters()):
            notice(f"a GPU is present but cannot be used ({e}); denoising on the CPU")
        return Placement(None)
    return Placement(False, fallback=True)

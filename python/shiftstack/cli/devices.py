"""`shiftstack devices`: where a denoise can run on this machine (the CPU's kernels, the
adapters wgpu sees, what `--device auto` and `--device gpu` would take) and which Mitsuba
variant `render --variant auto` would render with."""

from __future__ import annotations

import argparse
import json
import os
from typing import Any

from ..core.device import DEVICE_ENV, adapters, describe
from ..core.params import kernels
from ..render.mitsuba.variant import choose_variant
from .common import EXIT_OK


def add_parser(sub: Any) -> None:
    d = sub.add_parser("devices", help="the CPU kernels and GPU adapters a denoise can use here")
    d.add_argument("--json", action="store_true", help="machine-readable output")


def run(a: argparse.Namespace) -> int:
    names, best = kernels()
    auto, auto_why = describe(allow_software=False)
    gpu, gpu_why = describe(allow_software=True)
    variant = choose_variant("auto")
    info: dict[str, Any] = {
        "cpu": {"kernels": names, "auto": best},
        "adapters": [{"name": n, "backend": b, "kind": k} for n, b, k in adapters()],
        "auto": auto or "cpu",
        "auto_why": auto_why,
        "gpu": gpu,
        "gpu_why": gpu_why,
        "env": os.environ.get(DEVICE_ENV),
        "mitsuba_variant": {"variant": variant.variant, "reason": variant.reason},
    }
    if a.json:
        print(json.dumps(info, indent=2))
        return EXIT_OK
    print(f"CPU: kernels {', '.join(names)} (auto takes {best})")
    if info["adapters"]:
        for ad in info["adapters"]:
            print(f"GPU adapter: {ad['name']} ({ad['backend']}, {ad['kind']})")
    else:
        print("GPU adapter: none")
    print(f"--device auto: {info['auto']}" + (f" ({auto_why})" if auto is None else ""))
    print(f"--device gpu:  {gpu or f'unavailable ({gpu_why})'}")
    print(f"${DEVICE_ENV}: {info['env'] or 'unset (auto)'}")
    print(f"render --variant auto: {variant.variant} ({variant.reason})")
    return EXIT_OK

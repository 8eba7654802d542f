"""What the subcommands share: exit codes, the usage error, argument types, and the filter
and cluster options."""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

from ..core.device import DEVICE_ENV, DEVICES
from ..core.ensemble import ENSEMBLE_DEFAULTS, check_members, validate_ensemble_params
from ..core.members import MEMBERS
from ..core.params import COLOR_SPACES, CORE_MODES, DEFAULTS, FILTER_PARAMS, MODES, TONEMAPS
from ..distributed import TRANSFERS

__all__ = ["CORE_MODES", "MODES", "EXIT_OK", "EXIT_INTERNAL", "EXIT_USAGE", "UsageError",
           "positive_int", "nonneg_int", "positive_float", "add_filter_args", "add_ensemble_args",
           "ensemble_args", "add_device_arg", "add_cluster_args", "filter_params", "check_writable"]

EXIT_OK, EXIT_INTERNAL, EXIT_USAGE = 0, 1, 2


class UsageError(Exception):
    """Bad command-line input found after argument parsing."""


def _int_at_least(lo: int):
    """An argparse type: an integer >= lo."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"expected an integer >= {lo}, got {v}")
        return v

    return parse


positive_int = _int_at_least(1)
nonneg_int = _int_at_least(0)


def positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (v > 0 and v < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text}")
    return v


def add_filter_args(p: argparse.ArgumentParser, modes: tuple[str, ...] = MODES) -> None:
    """The filter options; `modes` those the command offers (previews: the core's filters)."""
    g = p.add_argument_group("filter parameters")
    g.add_argument("--mode", choices=modes, default=DEFAULTS["mode"],
                   help="adaptive: beyond the paper, noise-aware non-local means on the "
                        "albedo-demodulated average, filter chosen per pixel; shift: the "
                        "paper's 3D window over the shifted frames; noshift: the paper's 2D "
                        "filter of the frame average with the spread weight"
                        + ("; ensemble: several denoisers blended per pixel by weights "
                           "cross-validated on the stack's two halves (docs/ensemble.md)"
                           if "ensemble" in modes else "") + " (default: %(default)s)")
    g.add_argument("--radius", type=nonneg_int, default=DEFAULTS["radius"],
                   help="window radius r in pixels of modes shift and noshift: (2r + 1)^2 "
                        "pixels in each frame (default: %(default)s)")
    g.add_argument("--search-radius", dest="search_radius", type=nonneg_int,
                   default=DEFAULTS["search_radius"],
                   help="window radius R in pixels of mode adaptive: (2R + 1)^2 neighbours "
                        "(default: %(default)s)")
    g.add_argument("--sigma", type=positive_float, default=DEFAULTS["sigma"],
                   help="standard deviation in pixels of the spatial weight of modes shift "
                        "and noshift (default: (2r + 1) / 4)")
    for name, meaning in RANGE_SCALES.items():
        g.add_argument(f"--{name.replace('_', '-')}", dest=name, type=positive_float,
                       default=DEFAULTS[name], help=f"{meaning} (default: %(default)s)")
    g.add_argument("--tonemap", choices=TONEMAPS, default=DEFAULTS["tonemap"],
                   help="tone-mapping operator, then the sRGB curve: srgb clamps to [0, 1], "
                        "reinhard c / (1 + c), aces Narkowicz's ACES fit (default: %(default)s)")
    g.add_argument("--exposure", type=positive_float, default=DEFAULTS["exposure"],
                   help="linear multiplier of the radiance before the tone map "
                        "(default: %(default)s)")
    g.add_argument("--color-space", dest="color_space", choices=COLOR_SPACES,
                   default=DEFAULTS["color_space"],
                   help="values the colour distance (and mode noshift's spread) is measured "
                        "on: hdr radiance, or tonemapped values (default: %(default)s)")
    g.add_argument("--threads", type=nonneg_int, default=0,
                   help="worker threads, 0 = all cores (default: %(default)s)")
    add_device_arg(g)


#: The meaning of each range scale and cut-off of the paper's weights (docs/method.md
#: section 2), for their help.
RANGE_SCALES = {
    "k_tex": "albedo (texture) range scale of modes shift and noshift: the weight "
             "exp(-d / (2 k_tex^2)) of a neighbour whose albedo differs by d (squared, summed "
             "over RGB)",
    "k_col": "colour range scale of modes shift and noshift: the weight exp(-d / (2 k_col^2)) "
             "of a neighbour whose colour differs by d (squared, summed over RGB)",
    "z_max": "cut-off of the depth difference (depths over the stack's largest): neighbours "
             "further apart get no weight; modes shift, noshift and adaptive",
    "n_max": "cut-off of the distance between normals: neighbours whose normals differ more "
             "get no weight; modes shift and noshift",
    "k_s": "spread scale of mode noshift: the weight exp(-s / (2 k_s^2)) of a neighbour "
           "whose frames disagree by s",
}


def add_device_arg(g: Any) -> None:
    g.add_argument("--device", choices=DEVICES, default=None,
                   help="where the filter runs: auto: a graphics card where one is found, else "
                        "the CPU; gpu: the best adapter, software ones included, or exit 2; "
                        "cpu: the CPU. On a card run modes adaptive, shift and noshift, and "
                        "mode ensemble's adaptive member (its other members and the blend run "
                        f"on the CPU) (default: ${DEVICE_ENV}, else auto)")


def add_cluster_args(p: argparse.ArgumentParser, what: str, default: str | None = None) -> None:
    g = p.add_argument_group("scale-out on Dask")
    g.add_argument("--cluster", default=default, metavar="local[:N]|ADDRESS",
                   help=f"run the {what} as Dask tasks: on a local cluster of N worker "
                        "processes, or on the scheduler at ADDRESS"
                        + (" (default: %(default)s)" if default else ""))
    g.add_argument("--transfer", choices=TRANSFERS, default="shared",
                   help="shared: workers read and write the stack directory under the same "
                        "path; send: data travels through the scheduler (default: %(default)s)")


def filter_params(a: argparse.Namespace) -> dict[str, Any]:
    """The filter parameters of `add_filter_args`, and the device, as keyword arguments."""
    return {**{k: getattr(a, k) for k in FILTER_PARAMS}, "device": a.device}


def check_writable(path: str | None) -> None:
    if path is None:
        return
    parent = Path(path).resolve().parent
    if not parent.is_dir():
        raise UsageError(f"{path}: output folder {parent} does not exist")
    if Path(path).is_dir():
        raise UsageError(f"{path}: is a folder, expected a file name")
    if not os.access(parent, os.W_OK):
        raise UsageError(f"{path}: cannot write into {parent}")




def add_ensemble_args(p: argparse.ArgumentParser, weights_out: bool = True) -> None:
    """Mode ensemble's options (docs/ensemble.md)."""
    e = p.add_argument_group("mode ensemble (docs/ensemble.md)")
    e.add_argument("--members", default=None, metavar="NAME,...",
                   help=f"the denoisers blended, each run on the whole stack and on its two "
                        f"halves (default: every one that can run here: {', '.join(MEMBERS)}; "
                        f"oidn needs pip install 'shiftstack[oidn]')")
    if weights_out:
        e.add_argument("--weights-out", default=None,
                       help="also write the per-pixel weights as an EXR: one channel per "
                            "member and 'chosen', the index of the member of largest weight")
    e.add_argument("--ensemble-sigma", dest="ensemble_sigma", type=positive_float, default=None,
                   help="standard deviation in pixels of the Gaussian window whose "
                        "dual-buffer errors a pixel's weights minimise (default: "
                        f"{ENSEMBLE_DEFAULTS['ensemble_sigma']:g})")


def ensemble_args(a: argparse.Namespace) -> dict[str, Any]:
    """Mode ensemble's keywords of `denoise_stack_dir`; its options refused in other modes."""
    weights_out = getattr(a, "weights_out", None)
    given = [o for o, v in (("--members", a.members), ("--weights-out", weights_out),
                            ("--ensemble-sigma", a.ensemble_sigma)) if v is not None]
    if a.mode != "ensemble":
        if given:
            raise UsageError(f"{' and '.join(given)}: mode ensemble's (add --mode ensemble)")
        return {}
    try:
        members = check_members(a.members)
    except ValueError as e:
        raise UsageError(f"--members: {e}") from None
    try:
        params = validate_ensemble_params(
            **({} if a.ensemble_sigma is None else {"ensemble_sigma": a.ensemble_sigma}))
    except ValueError as e:
        raise UsageError(f"--ensemble-sigma: {e}") from None
    out: dict[str, Any] = {"members": members, "ensemble_params": params}
    if hasattr(a, "weights_out"):
        out["weights_out"] = weights_out
    return out

"""shiftstack: a Monte Carlo denoiser for stacks of sub-pixel-shifted frames.

Render K frames of N/K samples, each with the image plane shifted by a sub-pixel offset,
then filter every frame with a cross-bilateral filter whose window spans all K frames,
tone-map and average (Nikerova, Frolov, Voloboy).

    >>> import shiftstack
    >>> stack = shiftstack.load_stack("out/demo/stack")
    >>> result = shiftstack.denoise(stack, radius=3)
    >>> result.ldr.shape
"""

from __future__ import annotations

from ._core import WEIGHT_MIN
from .denoise import DEFAULTS, Result, denoise, kernels
from .errors import DependencyError, RenderError, ShiftstackError, StackFormatError
from .images import tonemap, write_png
from .stack import Stack, hammersley, make_offsets, none_offsets
from .stackdir import load_stack

__version__ = "0.1.0"

__all__ = [
    "DEFAULTS",
    "WEIGHT_MIN",
    "DependencyError",
    "RenderError",
    "Result",
    "ShiftstackError",
    "Stack",
    "StackFormatError",
    "denoise",
    "hammersley",
    "kernels",
    "load_stack",
    "make_offsets",
    "none_offsets",
    "tonemap",
    "write_png",
    "__version__",
]

"""shiftstack: a Monte Carlo denoiser for stacks of sub-pixel-shifted frames.

Render K frames of N/K samples, each with the image plane shifted by a sub-pixel offset,
then denoise them together: mode "adaptive" (the default) uses the K frames as independent
estimates for a noise-aware filter chosen per pixel; mode "shift" is the paper's 3D-window
cross-bilateral filter (Nikerova, Frolov, Voloboy).

    >>> import shiftstack
    >>> stack = shiftstack.load_stack("out/demo/stack")
    >>> result = shiftstack.denoise(stack)                  # mode "adaptive"
    >>> paper = shiftstack.denoise(stack, mode="shift", radius=3)
    >>> result.ldr.shape
"""

from __future__ import annotations

from ._core import WEIGHT_MIN
from .core.denoise import Result, denoise
from .core.images import tonemap
from .core.params import DEFAULTS, kernels
from .core.stack import SobolOffsets, Stack, hammersley, make_offsets, none_offsets
from .errors import DependencyError, RenderError, ShiftstackError, StackFormatError
from .io.png import write_png
from .io.stackdir import load_stack, save_stack

__version__ = "0.1.0"

__all__ = [
    "DEFAULTS",
    "WEIGHT_MIN",
    "DependencyError",
    "RenderError",
    "Result",
    "ShiftstackError",
    "SobolOffsets",
    "Stack",
    "StackFormatError",
    "denoise",
    "hammersley",
    "kernels",
    "load_stack",
    "make_offsets",
    "none_offsets",
    "save_stack",
    "tonemap",
    "write_png",
    "__version__",
]

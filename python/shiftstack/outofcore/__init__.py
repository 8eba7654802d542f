"""Out-of-core denoising: stack directories read and outputs written in strips of rows, so
that memory is bounded by the strip, not the image (docs/out-of-core.md)."""

from .stream import LocalStrips, StripResult, StripRunner, default_tile_rows, denoise_stack_dir
from .strips import StackFiles, Strip, filter_strip, filter_strip_from_files

__all__ = ["LocalStrips", "StackFiles", "Strip", "StripResult", "StripRunner", "default_tile_rows",
           "denoise_stack_dir", "filter_strip", "filter_strip_from_files"]

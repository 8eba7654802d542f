"""The local viewer of a stack (`shiftstack view`)."""

from .server import Viewer, serve

__all__ = ["Viewer", "serve"]

"""Blender Cycles through `bpy`, which runs in its own Python (`worker.py`, spoken to over
pipes) because it pins its own numpy: `driver.CyclesRenderer` is shiftstack's side."""

from .driver import BPY_PYTHON_COMMAND, BPY_PYTHON_ENV, CyclesRenderer, bpy_python

__all__ = ["BPY_PYTHON_COMMAND", "BPY_PYTHON_ENV", "CyclesRenderer", "bpy_python"]

"""Rendering stacks: a renderer-neutral base (frames, seeds, plans), the render loop that
writes a stack directory frame by frame (`job`), and the drivers (`mitsuba`, `cycles`)."""

from .base import REFERENCE_FILE, Frame, Renderer, RenderPlan, RenderSummary
from .job import (
                  RENDERERS,
                  RenderJob,
                  make_renderer,
                  reference_timing,
                  render_reference,
                  render_stack,
                  renderer_for,
)

__all__ = ["REFERENCE_FILE", "RENDERERS", "Frame", "RenderJob", "RenderPlan", "RenderSummary",
           "Renderer", "make_renderer", "reference_timing", "render_reference", "render_stack",
           "renderer_for"]

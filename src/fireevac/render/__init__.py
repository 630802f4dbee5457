"""Rendering: frames in the paper's colours, GIF animations, recorded episodes."""

from fireevac.render.episode import Episode, run_episode
from fireevac.render.frame import FrameLayout, RenderConfig, frame_layout, render_frame
from fireevac.render.gif import write_gif

__all__ = ["Episode", "FrameLayout", "RenderConfig", "frame_layout", "render_frame", "run_episode", "write_gif"]

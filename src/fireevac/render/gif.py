"""Animated GIFs of rendered frames, written atomically."""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from PIL import Image
from tqdm import tqdm

from fireevac.atomic import atomic_write


def _check_frames(frames: Sequence[np.ndarray]) -> None:
    if len(frames) == 0:
        raise ValueError("write_gif needs at least one frame")
    shape = None
    for i, f in enumerate(frames):
        a = np.asarray(f)
        if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3:
            raise ValueError(f"frame {i} must be an (H, W, 3) uint8 array, got {a.dtype} {a.shape}")
        if shape is None:
            shape = a.shape
        elif a.shape != shape:
            raise ValueError(f"frame {i} has shape {a.shape}, frame 0 has {shape}")


def write_gif(frames: Sequence[np.ndarray], path: str | Path, fps: float = 4.0, progress: bool | None = False) -> Path:
    """Write ``frames`` (each H x W x 3 uint8) as a looping GIF at ``fps`` frames per second.

    The file is written to a temporary file in the same directory and moved
    into place with ``os.replace``, so ``path`` is either the old file or the
    complete new one, never a torn one.  GIF stores delays in hundredths of a
    second, so the delay is rounded to 10 ms; Pillow merges identical
    consecutive frames into one longer frame.  ``progress``: show a tqdm bar
    (None shows it only on a terminal).
    """
    if not (isinstance(fps, numbers.Real) and math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be a positive number, got {fps!r}")
    _check_frames(frames)
    path = Path(path)
    bar = tqdm(
        frames, desc="writing gif", unit="frame", leave=False, disable=None if progress is None else not progress
    )
    images = [
        Image.fromarray(np.asarray(f)).quantize(colors=256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
        for f in bar
    ]
    delay = max(10, int(round(1000.0 / fps / 10.0)) * 10)
    return atomic_write(
        path,
        lambda fh: images[0].save(
            fh, format="GIF", save_all=True, append_images=images[1:], duration=delay, loop=0, optimize=False
        ),
    )

"""Frames of an episode for `render_mode="rgb_array"` and `"human"`.

A frame is one period (2π × 2π) of the flow's x–z plane centred on the
swimmer: the vorticity normal to that plane (`∂w/∂x − ∂u/∂z`, computed in
Rust on a grid; in ABC the slice through the swimmer's y) in blue
(negative) through white to red (positive), the trajectory since the reset
as a dark line, the swimmer as a black disc and its swimming direction as a
green segment. Up (+z) is up in the image. Nothing is computed unless a
frame is asked for, so an environment that does not render pays nothing.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from . import _rlflow

#: Vorticity samples per side of the frame, and pixels per sample.
GRID = 96
ZOOM = 4
SIZE = GRID * ZOOM
#: Frames per second that `human` rendering (and video wrappers) assume.
RENDER_FPS = 10
RENDER_MODES = ["rgb_array", "human"]


def check_render_mode(render_mode: str | None) -> str | None:
    """`render_mode` if Gymnasium defines it and rlflow renders it."""
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ValueError(f"render_mode={render_mode!r}: expected None, 'rgb_array' or 'human'")
    if render_mode == "human":
        try:
            import matplotlib.pyplot  # noqa: F401
        except ImportError as e:
            raise ValueError("render_mode='human' shows frames with matplotlib: pip install matplotlib") from e
    return render_mode


def _colour(w: np.ndarray) -> np.ndarray:
    """Blue–white–red for vorticity scaled to [-1, 1]; uint8 RGB."""
    v = np.clip(w, -1.0, 1.0)
    rgb = np.empty(v.shape + (3,))
    rgb[..., 0] = 1.0 - np.clip(-v, 0.0, 1.0) * 0.85
    rgb[..., 1] = 1.0 - np.abs(v) * 0.85
    rgb[..., 2] = 1.0 - np.clip(v, 0.0, 1.0) * 0.85
    return (rgb * 255.0 + 0.5).astype(np.uint8)


def _plot(img: np.ndarray, px: np.ndarray, pz: np.ndarray, colour: tuple[int, int, int], radius: int) -> None:
    """Discs of `radius` pixels at (px, pz) (pixel coordinates, z up) that fall in the image."""
    for dx in range(-radius, radius + 1):
        for dz in range(-radius, radius + 1):
            if dx * dx + dz * dz > radius * radius:
                continue
            x = np.round(px).astype(np.int64) + dx
            row = SIZE - 1 - (np.round(pz).astype(np.int64) + dz)
            keep = (x >= 0) & (x < SIZE) & (row >= 0) & (row < SIZE)
            img[row[keep], x[keep]] = colour


def frame(handle: _rlflow.EnvHandle, trail: list[np.ndarray], t: float, direction: np.ndarray | None) -> np.ndarray:
    """One frame, `(SIZE, SIZE, 3)` uint8: the flow around the last point of
    `trail` (unwrapped positions, oldest first) at time `t`."""
    here = trail[-1]
    dim = len(here)
    cx, cz = float(here[0]), float(here[dim - 1])
    y = float(here[1]) if dim == 3 else 0.0
    half = math.pi
    # Sample centres of a GRID × GRID grid over [c − π, c + π).
    offsets = (np.arange(GRID) + 0.5) / GRID * 2.0 * half - half
    w = np.asarray(handle.vorticity_slice(t, list(cx + offsets), list(cz + offsets), y))
    scale = float(np.max(np.abs(w))) or 1.0
    img = _colour(w / scale)[::-1]  # row 0 at the top: the highest z
    img = np.repeat(np.repeat(img, ZOOM, axis=0), ZOOM, axis=1)

    # The trajectory, dense enough to read as a line: every point and
    # fifteen between each pair.
    pts = np.array([[p[0], p[dim - 1]] for p in trail], dtype=np.float64)
    if len(pts) > 1:
        s = np.linspace(0.0, 1.0, 16, endpoint=False)
        seg = pts[:-1, None, :] + (pts[1:, None, :] - pts[:-1, None, :]) * s[None, :, None]
        pts = np.concatenate([seg.reshape(-1, 2), pts[-1:]])
    to_px = SIZE / (2.0 * half)
    _plot(img, (pts[:, 0] - cx + half) * to_px, (pts[:, 1] - cz + half) * to_px, (40, 40, 40), 1)

    centre = np.array([SIZE / 2.0]), np.array([SIZE / 2.0])
    if direction is not None:
        d = np.array([direction[0], direction[dim - 1]], dtype=np.float64)
        n = float(np.hypot(d[0], d[1]))
        if n > 0.0 and math.isfinite(n):
            s = np.linspace(0.0, 0.09 * SIZE, 40)
            _plot(img, SIZE / 2.0 + s * d[0] / n, SIZE / 2.0 + s * d[1] / n, (0, 150, 0), 2)
    _plot(img, centre[0], centre[1], (0, 0, 0), 5)
    return img


class HumanWindow:
    """A matplotlib window that shows frames as they come."""

    def __init__(self, title: str) -> None:
        import matplotlib.pyplot as plt

        self._plt = plt
        self._fig, self._ax = plt.subplots(figsize=(5, 5))
        if self._fig.canvas.manager is not None:
            self._fig.canvas.manager.set_window_title(title)
        self._ax.set_axis_off()
        self._image: Any = None

    def show(self, img: np.ndarray) -> None:
        if self._image is None:
            self._image = self._ax.imshow(img)
        else:
            self._image.set_data(img)
        self._plt.pause(1.0 / RENDER_FPS)

    def close(self) -> None:
        self._plt.close(self._fig)

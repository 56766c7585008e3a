"""Drawing primitives for the panel's canvas, in compiled batches (`lab.renderer` draws the scene with them).

Contract: the canvas maps world (x, y) to pixel (col, row) = ((x - x0) * scale, (y_top - y) * scale), y up
(`View`: the window onto the world, zoomed, panned and resized by the panel).
`draw_discs` paints every particle in one compiled call (no draw item per particle); `draw_line` and
`draw_rect_outline` paint the static scene, the partition grid and the drag spring. All functions write into an
existing (H, W, 3) float32 RGB image with values in [0, 1] and clip at its edges.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from sim.kernel_cache import use_source_keyed_cache

use_source_keyed_cache()  # before the kernels below are defined (sim.kernel_cache)


HOME = (-0.04, -0.04, 1.04, 1.04)  # the box and a margin that holds the surfaces drawn a disc radius out of it
MIN_SPAN = 1e-3                   # world units: the narrowest window a zoom or a fit may show...
MAX_SPAN = 1e4                    # ...and the widest


class View:
    """The world window shown on a canvas of `width` x `height` pixels (square if `height` is None), y up:
    pixel (col, row) = ((x - x0) * scale, (y_top - y) * scale), one scale for both axes (discs stay round).

    It starts on HOME; `fit(rect)` shows a world rectangle whole and centred, `zoom_at(col, row, factor)` keeps
    the world point under that pixel where it is, `pan(dcol, drow)` moves the picture with the pointer, and
    `resize(width, height)` keeps the centre and what the shorter side shows."""

    def __init__(self, width: int, height: int | None = None, lo: float = HOME[0], hi: float = HOME[2]):
        self.width = int(width)
        self.height = int(self.width if height is None else height)
        self.fit(lo, lo, hi, hi)

    def to_pixel(self, x, y):
        return (x - self.x0) * self.scale, (self.y_top - y) * self.scale

    def to_world(self, col, row):
        return self.x0 + col / self.scale, self.y_top - row / self.scale

    def contains(self, col, row) -> bool:
        return 0 <= col < self.width and 0 <= row < self.height

    def world_rect(self):
        """(xmin, ymin, xmax, ymax) of what the canvas shows."""
        xmax, ymin = self.to_world(self.width, self.height)
        return self.x0, ymin, xmax, self.y_top

    def fit(self, xmin, ymin, xmax, ymax):
        span_x = min(max(xmax - xmin, MIN_SPAN), MAX_SPAN)
        span_y = min(max(ymax - ymin, MIN_SPAN), MAX_SPAN)
        self.scale = min(self.width / span_x, self.height / span_y)
        self._centre_on(0.5 * (xmin + xmax), 0.5 * (ymin + ymax))

    def home(self):
        self.fit(*HOME)

    def zoom_at(self, col, row, factor):
        x, y = self.to_world(col, row)
        short = min(self.width, self.height)
        self.scale = min(max(self.scale * factor, short / MAX_SPAN), short / MIN_SPAN)
        self.x0 = x - col / self.scale
        self.y_top = y + row / self.scale

    def pan(self, dcol, drow):
        self.x0 -= dcol / self.scale
        self.y_top += drow / self.scale

    def resize(self, width: int, height: int):
        xmin, ymin, xmax, ymax = self.world_rect()
        self.scale *= min(width, height) / min(self.width, self.height)
        self.width, self.height = int(width), int(height)
        self._centre_on(0.5 * (xmin + xmax), 0.5 * (ymin + ymax))

    def state(self):
        """What a picture drawn through this view depends on (the renderer redraws its static scene on a change)."""
        return self.width, self.height, self.x0, self.y_top, self.scale

    def _centre_on(self, x, y):
        self.x0 = x - 0.5 * self.width / self.scale
        self.y_top = y + 0.5 * self.height / self.scale


@njit(cache=True, parallel=True)
def draw_discs(img, pos, colors, radius_px, x0, y_top, scale):
    h, w = img.shape[0], img.shape[1]
    r = max(radius_px, 0.5)
    r2 = r * r
    reach = int(math.ceil(r))
    for i in prange(pos.shape[0]):
        cx = (pos[i, 0] - x0) * scale
        cy = (y_top - pos[i, 1]) * scale
        if not (cx > -reach - 1 and cx < w + reach + 1 and cy > -reach - 1 and cy < h + reach + 1):
            continue
        c0 = colors[i, 0] / 255.0
        c1 = colors[i, 1] / 255.0
        c2 = colors[i, 2] / 255.0
        ix = int(cx)
        iy = int(cy)
        for yy in range(max(iy - reach, 0), min(iy + reach + 1, h)):
            dy = yy + 0.5 - cy
            for xx in range(max(ix - reach, 0), min(ix + reach + 1, w)):
                dx = xx + 0.5 - cx
                if dx * dx + dy * dy <= r2 or reach <= 1:
                    img[yy, xx, 0] = c0
                    img[yy, xx, 1] = c1
                    img[yy, xx, 2] = c2


@njit(cache=True)
def draw_line(img, x0, y0, x1, y1, rgba):
    """A 1-pixel line between two pixel positions, alpha-blended; rgba = (r, g, b, alpha) in [0, 1]."""
    r, g, b, a = rgba
    h, w = img.shape[0], img.shape[1]
    n = int(max(abs(x1 - x0), abs(y1 - y0))) + 1
    for k in range(n + 1):
        t = k / n
        x = int(x0 + (x1 - x0) * t)
        y = int(y0 + (y1 - y0) * t)
        if 0 <= x < w and 0 <= y < h:
            img[y, x, 0] = img[y, x, 0] * (1 - a) + r * a
            img[y, x, 1] = img[y, x, 1] * (1 - a) + g * a
            img[y, x, 2] = img[y, x, 2] * (1 - a) + b * a


@njit(cache=True)
def draw_grid(img, x_start, y_start, step, count_x, count_y, rgba):
    """Faint partition grid: count_x + 1 vertical and count_y + 1 horizontal lines, in pixels."""
    h = img.shape[0]
    w = img.shape[1]
    for k in range(count_x + 1):
        x = x_start + k * step
        draw_line(img, x, max(y_start - count_y * step, 0.0), x, min(y_start, h - 1.0), rgba)
    for k in range(count_y + 1):
        y = y_start - k * step
        draw_line(img, max(x_start, 0.0), y, min(x_start + count_x * step, w - 1.0), y, rgba)


def draw_rect_outline(img, view: View, xmin, ymin, xmax, ymax, color, fill=None):
    c0, r0 = view.to_pixel(xmin, ymax)
    c1, r1 = view.to_pixel(xmax, ymin)
    if fill is not None:
        a, b = int(max(c0, 0)), int(min(c1, img.shape[1]))
        c, d = int(max(r0, 0)), int(min(r1, img.shape[0]))
        if a < b and c < d:
            img[c:d, a:b, :3] = fill
    for (xa, ya, xb, yb) in ((c0, r0, c1, r0), (c1, r0, c1, r1), (c1, r1, c0, r1), (c0, r1, c0, r0)):
        draw_line(img, xa, ya, xb, yb, (*color, 1.0))


def blank(width: int, height: int | None = None, background=(0.08, 0.08, 0.1)) -> np.ndarray:
    """An opaque RGB canvas (no alpha channel: a quarter less to upload every frame), square if height is None."""
    img = np.empty((width if height is None else height, width, 3), np.float32)
    img[...] = background
    return img

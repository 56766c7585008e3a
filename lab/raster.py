"""Drawing primitives for the panel's canvas, in compiled batches (`lab.renderer` draws the scene with them).

Contract: the canvas maps world (x, y) to pixel (col, row) = ((x - x0) * scale, (y_top - y) * scale), y up
(`View`: the window onto the world, zoomed, panned and resized by the panel).
`draw_discs` paints every particle in one compiled call (no draw item per particle), `draw_speed_discs` the same with
the colour by speed looked up in the same pass; `draw_line` and
`draw_rect_outline` paint the static scene, the partition grid and the drag spring; `carry_over` fills a canvas
with a picture drawn under another view (resampled: what a resized canvas shows before it is drawn again). All
functions write into an existing (H, W, 3) float32 RGB image with values in [0, 1] and clip at its edges.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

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


def carry_over(canvas: np.ndarray, view: View, old: np.ndarray, old_state) -> None:
    """Paint into `canvas` (drawn through `view`) the picture `old` drawn through the view whose `View.state()`
    was `old_state`, each pixel from the old pixel under its centre; pixels the old view did not show are left
    as they are. Why: after a resize the panel has a new, blank canvas, and while a step runs in the background
    (1M particles: a second or more) nothing draws it; the old picture, moved to where the new view shows it,
    stands in until the step ends (it was blank)."""
    old_width, old_height, old_x0, old_top, old_scale = old_state
    x = view.x0 + (np.arange(view.width) + 0.5) / view.scale
    y = view.y_top - (np.arange(view.height) + 0.5) / view.scale
    cols = np.floor((x - old_x0) * old_scale).astype(np.int64)
    rows = np.floor((old_top - y) * old_scale).astype(np.int64)
    col_in = (cols >= 0) & (cols < min(old_width, old.shape[1]))
    row_in = (rows >= 0) & (rows < min(old_height, old.shape[0]))
    canvas[np.ix_(row_in, col_in)] = old[np.ix_(rows[row_in], cols[col_in])]


@njit(cache=True, inline="always")
def _paint_disc(img, cx, cy, r, c0, c1, c2):
    """The pixels whose centres are within r of (cx, cy), and always the pixel that holds (cx, cy) (a disc
    smaller than a pixel is that one pixel)."""
    h, w = img.shape[0], img.shape[1]
    ix = int(math.floor(cx))
    iy = int(math.floor(cy))
    if r <= 0.5:  # no other pixel's centre is within half a pixel: the holding pixel alone (1M at 600 px)
        if 0 <= ix < w and 0 <= iy < h:
            img[iy, ix, 0] = c0
            img[iy, ix, 1] = c1
            img[iy, ix, 2] = c2
        return
    reach = int(math.ceil(r))
    r2 = r * r
    for yy in range(max(iy - reach, 0), min(iy + reach + 1, h)):
        dy = yy + 0.5 - cy
        for xx in range(max(ix - reach, 0), min(ix + reach + 1, w)):
            dx = xx + 0.5 - cx
            if dx * dx + dy * dy <= r2 or (xx == ix and yy == iy):
                img[yy, xx, 0] = c0
                img[yy, xx, 1] = c1
                img[yy, xx, 2] = c2


# Serial on purpose: overlapping discs drawn by two threads would interleave their channels in a pixel, and one
# thread draws a million sub-pixel discs in about 10 ms.
@njit(cache=True)
def draw_discs(img, pos, colors, radius_px, x0, y_top, scale):
    """Discs of radius_px pixels in the (N, 4) uint8 `colors`, later particles on top."""
    h, w = img.shape[0], img.shape[1]
    reach = math.ceil(radius_px) + 1
    for i in range(pos.shape[0]):
        cx = (pos[i, 0] - x0) * scale
        cy = (y_top - pos[i, 1]) * scale
        if cx > -reach and cx < w + reach and cy > -reach and cy < h + reach:
            _paint_disc(img, cx, cy, radius_px, colors[i, 0] / 255.0, colors[i, 1] / 255.0, colors[i, 2] / 255.0)


@njit(cache=True)
def draw_speed_discs(img, pos, vel, inv_scale2, rgb_table, radius_px, x0, y_top, scale):
    """draw_discs with each particle's colour looked up by speed in the same pass: `rgb_table` is lab.palette's
    ramp as float RGB rows by |v|^2 * inv_scale2 in [0, 1] (SPEED_RGB), so no colour array is made; sub-pixel
    discs (1M particles at 600 px) take a loop of their own, one pixel each (13 ms at 1M, against 26)."""
    h, w = img.shape[0], img.shape[1]
    top = rgb_table.shape[0] - 1
    if radius_px <= 0.5:
        for i in range(pos.shape[0]):
            ix = int(math.floor((pos[i, 0] - x0) * scale))
            iy = int(math.floor((y_top - pos[i, 1]) * scale))
            if 0 <= ix < w and 0 <= iy < h:
                k = min(int((vel[i, 0] * vel[i, 0] + vel[i, 1] * vel[i, 1]) * inv_scale2 * top + 0.5), top)
                img[iy, ix, 0] = rgb_table[k, 0]
                img[iy, ix, 1] = rgb_table[k, 1]
                img[iy, ix, 2] = rgb_table[k, 2]
        return
    reach = math.ceil(radius_px) + 1
    for i in range(pos.shape[0]):
        cx = (pos[i, 0] - x0) * scale
        cy = (y_top - pos[i, 1]) * scale
        if cx > -reach and cx < w + reach and cy > -reach and cy < h + reach:
            k = min(int((vel[i, 0] * vel[i, 0] + vel[i, 1] * vel[i, 1]) * inv_scale2 * top + 0.5), top)
            _paint_disc(img, cx, cy, radius_px, rgb_table[k, 0], rgb_table[k, 1], rgb_table[k, 2])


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
    """Faint partition grid: count_x + 1 vertical and count_y + 1 horizontal lines, in pixels, from the corner
    (x_start, y_start) right and up. Only what is on the canvas is drawn: each line clipped to it on both axes,
    and only the lines that cross it (a deep zoom has most of a large grid off the canvas, and a line beside the
    canvas clipped along its own length alone left stray pixels on its edge)."""
    h = img.shape[0]
    w = img.shape[1]
    top, bottom = max(y_start - count_y * step, 0.0), min(y_start, h - 1.0)
    left, right = max(x_start, 0.0), min(x_start + count_x * step, w - 1.0)
    if top > bottom or left > right or not step > 0.0:
        return
    first, last = max(0, int(math.ceil(-x_start / step))), min(count_x, int(math.floor((w - 1.0 - x_start) / step)))
    for k in range(first, last + 1):
        x = x_start + k * step
        draw_line(img, x, top, x, bottom, rgba)
    first, last = max(0, int(math.ceil((y_start - (h - 1.0)) / step))), min(count_y, int(math.floor(y_start / step)))
    for k in range(first, last + 1):
        y = y_start - k * step
        draw_line(img, left, y, right, y, rgba)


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

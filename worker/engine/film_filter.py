"""The film's reconstruction filter, applied to samples exactly as Mitsuba's ``hdrfilm`` weighs them.

A Mitsuba film does not put a sample into the one pixel it was drawn in: ``ImageBlock.put``
splats it into every pixel whose centre lies within the filter's radius, weighted by the
separable filter, and developing the film divides each pixel's weighted sum by its sum of
weights. For a sample at film position x (in pixels) and a pixel p (centre p + 1/2):

    weight(x, p) = f(p_x + 1/2 - x_x) * f(p_y + 1/2 - x_y)
    pixel(p)     = sum_s weight(x_s, p) v_s / sum_s weight(x_s, p)

with f the filter's 1D ``eval`` (what Mitsuba's JIT variants call; ``box`` is the special case
"the pixel the sample is in, weight 1"). Mitsuba's coalesced splat visits, per axis, the
2n + 1 pixels from floor(x) - n on, n = ceil(radius - 1/2): :attr:`FilmFilter.margin`. Samples
are drawn in the frame's pixels only (``sample_border`` false, Mitsuba's default), and what they
splat beyond the frame is dropped, as Mitsuba drops its block's border.

A tile therefore returns its sums over its own pixels and a margin of n pixels around them
(:class:`FilteredSums`); the compositor adds the tiles' blocks in a fixed order and divides once,
so a frame has no seams and stays bit-identical whatever workers rendered its tiles.

Samples arrive ordered by pixel (``spp`` each, as the wavefront traces them), so a pixel's
contribution to its (2n+1)^2 neighbourhood is one small matrix product, sum_s wy_s (v_s wx_s)^T,
batched over pixels: for the gaussian filter (n = 2) that is 25 taps a sample at the cost of a
few NumPy calls per band, not a scatter of 25 entries per sample.
"""

from __future__ import annotations

import math
import time

import numpy as np

# Samples whose filter weights are evaluated in one Dr.Jit call, and whose taps are multiplied out
# at once (small enough to stay in cache: multiplying out the taps of 4M gaussian-filtered samples
# took 0.8 s as one batch, 0.2 s in batches of 32K, in a throw-away timing on random samples).
_WEIGHT_SAMPLES = 1 << 19
_SPLAT_SAMPLES = 1 << 15


class FilmFilter:
    """A film's ``rfilter``: its radius, the margin a tile's block needs, and its weights."""

    def __init__(self, rfilter=None):
        import mitsuba as mi

        self._mi = mi
        self._rfilter = rfilter
        self.box = rfilter is None or rfilter.is_box_filter()
        self.radius = 0.5 if rfilter is None else float(rfilter.radius())
        self.margin = 0 if self.box else math.ceil(self.radius - 0.5)
        # Mitsuba prints a filter as e.g. "GaussianFilter[stddev=0.50, radius=2.00]".
        self.name = "BoxFilter" if rfilter is None else str(rfilter).split("[")[0].strip()

    @classmethod
    def of_film(cls, film) -> "FilmFilter":
        return cls(film.rfilter())

    @property
    def taps(self) -> int:
        """Pixels a sample reaches along each axis."""
        return 2 * self.margin + 1

    def weights(self, offsets: np.ndarray) -> np.ndarray:
        """(2, taps, N) float32: the filter's weights along x (row 0) and y (row 1) of samples at
        sub-pixel ``offsets`` (N, 2) in [0, 1), for the pixels from the sample's own minus
        ``margin`` on: f(k - margin + 1/2 - offset), k = 0 .. 2 margin (Mitsuba's coalesced
        ``ImageBlock.put``, with the sample's pixel taken out of its position: the same numbers
        up to the float32 rounding of pixel + offset)."""
        offsets = np.asarray(offsets, dtype=np.float32)
        if self.box:
            return np.ones((2, 1, len(offsets)), np.float32)
        first = np.float32(0.5 - self.margin) - np.ascontiguousarray(offsets.T)     # (2, N)
        steps = first[:, None, :] + np.arange(self.taps, dtype=np.float32)[None, :, None]
        values = self._rfilter.eval(self._mi.Float(steps.ravel()))
        return np.asarray(values, dtype=np.float32).reshape(steps.shape)


class FilteredSums:
    """Weighted sums of samples over a rectangle of the frame plus the filter's margin:
    ``rgb`` (height + 2n, width + 2n, 3), ``alpha`` and ``weight`` (height + 2n, width + 2n), float64,
    index [n + y, n + x] for the rectangle's pixel (x, y). Samples of the rectangle's own pixels
    only; the margin holds what they splat onto the neighbours' pixels. (The beauty's
    :class:`ChannelSums`: ``rgb`` and ``alpha`` are views of its four channels.)"""

    def __init__(self, film_filter: FilmFilter, x0: int, y0: int, width: int, height: int):
        self.filter = film_filter
        self.x0, self.y0, self.width, self.height = x0, y0, width, height
        self._sums = ChannelSums(film_filter, width, height, 4)  # R, G, B, alpha
        self.rgb, self.alpha = self._sums.values[..., :3], self._sums.values[..., 3]
        self.weight = self._sums.weight
        self.seconds = 0.0  # spent splatting (the tile's ``filter_s``)

    def add_rows(self, first_row: int, rgb: np.ndarray, spp: int, offsets: np.ndarray,
                 keep: np.ndarray | None = None, alpha: np.ndarray | None = None) -> None:
        """Splat ``spp`` samples of each pixel of the rectangle's rows from ``first_row`` on
        (``rgb`` (pixels * spp, 3) ordered by pixel, row-major; ``offsets`` (pixels * spp, 2)
        their sub-pixel positions; ``alpha`` (pixels * spp,) theirs, 1 if not given), or of them
        those ``keep`` (pixels, spp) marks. (The box filter is one tap of weight 1; the farm
        keeps it out of here: PixelSums' own per-pixel sums are its image.)"""
        start_time = time.perf_counter()
        try:
            values = np.empty((len(rgb), 4), np.float32)
            values[:, :3] = rgb
            values[:, 3] = 1.0 if alpha is None else alpha
            self._sums.add_rows(first_row, values, spp, offsets, keep)
        finally:
            self.seconds += time.perf_counter() - start_time

    def merge(self, other: "FilteredSums", scale: float = 1.0) -> None:
        self.rgb += scale * other.rgb
        self.alpha += scale * other.alpha
        self.weight += scale * other.weight

    def merge_rows(self, other: "FilteredSums", first_row: int) -> None:
        """Add ``other``, the sums of this rectangle's rows from ``first_row`` on (same width), its
        margin included: the margins of neighbouring row blocks overlap, and add."""
        rows = slice(first_row, first_row + other._sums.values.shape[0])
        self._sums.values[rows] += other._sums.values
        self._sums.weight[rows] += other._sums.weight

    def interior(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rgb, alpha, weight) of the rectangle's own pixels (no margin)."""
        m = self.filter.margin
        window = (slice(m, m + self.height), slice(m, m + self.width))
        return self.rgb[window], self.alpha[window], self.weight[window]


def splat_patches(film_filter: FilmFilter, values: np.ndarray, spp: int, offsets: np.ndarray,
                  width: int) -> np.ndarray:
    """What ``spp`` samples of each pixel of whole rows ``width`` wide bring to the pixels around
    it: (rows, width, taps, taps, channels) float32, tap (dy, dx) the filter-weighted sum of the
    pixel's ``values`` (pixels * spp, channels), ordered by pixel, for the pixel dy - margin rows
    and dx - margin columns away. ``offsets`` (pixels * spp, 2) are the samples' sub-pixel
    positions."""
    taps, channels = film_filter.taps, values.shape[1]
    pixels = len(values) // spp
    rows = pixels // width
    if rows * width != pixels:
        raise ValueError(f"{pixels} pixels are not whole rows of {width}")
    patches = np.empty((pixels, taps * taps, channels), np.float32)  # [pixel, dy * taps + dx, channel]
    chunk = max(1, _WEIGHT_SAMPLES // spp)   # pixels whose weights are evaluated at once
    batch = max(1, _SPLAT_SAMPLES // spp)    # ... and splatted at once
    taps_2d = np.empty((taps * taps, batch * spp), np.float32)
    for chunk_start in range(0, pixels, chunk):
        chunk_stop = min(chunk_start + chunk, pixels)
        w = film_filter.weights(offsets[chunk_start * spp:chunk_stop * spp])
        for start in range(chunk_start, chunk_stop, batch):
            stop = min(start + batch, chunk_stop)
            n, at = stop - start, slice((start - chunk_start) * spp, (stop - chunk_start) * spp)
            for dy in range(taps):   # wy * wx of every sample, one tap at a time (long loops)
                for dx in range(taps):
                    np.multiply(w[1, dy, at], w[0, dx, at], out=taps_2d[dy * taps + dx, :n * spp])
            # Per pixel (taps^2, spp) @ (spp, channels): each tap's weighted sums of the pixel's samples.
            patches[start:stop] = np.matmul(taps_2d[:, :n * spp].reshape(taps * taps, n, spp).transpose(1, 0, 2),
                                            values[start * spp:stop * spp].reshape(n, spp, channels))
    return patches.reshape(rows, width, taps, taps, channels)


class ChannelSums:
    """Filter-weighted sums of any channels over a rectangle and the filter's margin (the beauty's
    in :class:`FilteredSums`, the AOVs' in worker/engine/aov_pass.py): ``values`` (height + 2n, width +
    2n, channels) and ``weight`` (height + 2n, width + 2n), float64."""

    def __init__(self, film_filter: FilmFilter, width: int, height: int, channels: int):
        self.filter, self.width, self.height = film_filter, width, height
        m = film_filter.margin
        self.values = np.zeros((height + 2 * m, width + 2 * m, channels))
        self.weight = np.zeros((height + 2 * m, width + 2 * m))

    def add_rows(self, first_row: int, values: np.ndarray, spp: int, offsets: np.ndarray,
                 keep: np.ndarray | None = None) -> None:
        """Splat ``spp`` samples (``values`` (pixels * spp, channels), by pixel, row-major) of each
        pixel of the rectangle's rows from ``first_row`` on, or of them those ``keep`` (pixels,
        spp) marks."""
        channels = values.shape[1]
        with_one = np.empty((len(values), channels + 1), np.float32)  # the values and 1, for the weights
        with_one[:, :channels] = values
        with_one[:, channels] = 1.0
        if keep is not None:
            with_one *= keep.reshape(-1, 1)
        patches = splat_patches(self.filter, with_one, spp, offsets, self.width)
        rows, taps = patches.shape[0], self.filter.taps
        # Tap (dy, dx) of the pixel at block row r, column c lands on block pixel (r + dy, c + dx)
        # (the block's index is the rectangle's shifted by the margin): one shifted add per tap.
        for dy in range(taps):
            for dx in range(taps):
                target = (slice(first_row + dy, first_row + dy + rows), slice(dx, dx + self.width))
                self.values[target] += patches[:, :, dy, dx, :channels]
                self.weight[target] += patches[:, :, dy, dx, channels]

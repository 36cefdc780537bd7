"""Where a tile's samples come from: their seeds, their guiding regions, their wavefronts.

Every random number of a frame is seeded from a key (job, frame, tile, iteration, pass), so the
same tile gives the same bytes on any worker, in any order, after any retry; the tile runner,
the frame's learning pass and the AOV pass all lay their samples out with these helpers.
"""

from __future__ import annotations

import hashlib
import math

import numpy as np

# Largest wavefront traced at once (samples); bigger tiles * spp go in passes.
MAX_WAVEFRONT = 1 << 22
# ... and at once in a collection iteration with the world guide (K = 4 vertices of 20 bytes of
# records a sample: 40 MB a pass).
MAX_RECORD_WAVEFRONT = 1 << 19


def derive_seed(*key) -> int:
    """A 64-bit seed from any tuple of ints and strings, stable across processes and machines."""
    digest = hashlib.blake2b(repr(tuple(key)).encode(), digest_size=8).digest()
    return int.from_bytes(digest, "little")


def pixel_regions(width: int, height: int, region_size: int) -> tuple[np.ndarray, int]:
    """(guiding region of each pixel of a width x height rectangle, row-major, in regions of
    region_size x region_size pixels, also row-major; the number of regions)."""
    regions_x = math.ceil(width / region_size)
    pix_y, pix_x = np.divmod(np.arange(width * height), width)
    return (pix_y // region_size) * regions_x + pix_x // region_size, \
        regions_x * math.ceil(height / region_size)


def split_spp(spp: int, passes: int) -> list[int]:
    """``spp`` spread over ``passes`` wavefronts as evenly as possible (the first ones get the rest)."""
    return [spp // passes + (1 if index < spp % passes else 0) for index in range(passes)]


def half_of_lanes(lanes: np.ndarray) -> np.ndarray:
    """Of a pass's lanes of one kind per pixel (``lanes`` (pixels, pass_spp) bool: every other lane,
    the halves a ``GainMeter`` compares), the first pass_spp // 2: the same number from every pixel
    (an odd pass_spp would give every other pixel one more)."""
    return lanes & (np.cumsum(lanes, axis=1) <= lanes.shape[1] // 2)


def half_of_lanes_spp(spp: int, passes: int) -> int:
    """Samples per pixel :func:`half_of_lanes` keeps of ``spp`` traced in ``passes`` passes."""
    return sum(pass_spp // 2 for pass_spp in split_spp(spp, passes))


class TileRegions:
    """A tile's guiding regions: ``size`` x ``size`` pixel squares (the paper's tile, one k-d tree
    each), row-major, the last row and column cut by the tile's edge."""

    def __init__(self, width: int, height: int, size: int):
        self.width, self.height, self.size = width, height, size
        self.across = math.ceil(width / size)
        #: the region of each pixel of the tile (row-major), and the number of regions
        self.of_pixel, self.count = pixel_regions(width, height, size)
        self.pixels = np.bincount(self.of_pixel, minlength=self.count)  # pixels in each region

    def of_rectangle(self, x0: int, y0: int, w: int, h: int) -> np.ndarray:
        """The region of each pixel of a rectangle of the tile (tile coordinates, row-major)."""
        if (w, h) == (self.width, self.height):
            return self.of_pixel
        return self.of_pixel.reshape(self.height, self.width)[y0:y0 + h, x0:x0 + w].ravel()

    def sums(self, values: np.ndarray, spp: int) -> np.ndarray:
        """Sums over each region of per-sample values ordered by pixel (``pixels * spp``)."""
        per_pixel = values.reshape(self.width * self.height, spp).sum(axis=1, dtype=np.float64)
        return np.bincount(self.of_pixel, weights=per_pixel, minlength=self.count)

    def rectangle(self, region: int) -> tuple[int, int, int, int]:
        """(x0, y0, width, height) of ``region`` in tile coordinates."""
        ry, rx = divmod(region, self.across)
        return rx * self.size, ry * self.size, min(self.size, self.width - rx * self.size), \
            min(self.size, self.height - ry * self.size)

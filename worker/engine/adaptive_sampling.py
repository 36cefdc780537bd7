"""Adaptive sampling (``RenderSpec.noise_threshold``): samples go where the noise is.

A tile's render iteration first gives every pixel ``min_spp`` samples (with the iterations
before it); then, in passes, each guiding region (16x16 pixels) whose estimated relative
standard error of its pixels' means is above the threshold gets as many samples again per pixel
as it has (doubling), until it has been below the threshold at two checks in a row (or under
a hundredth of it at one: a flat region stops at once) or its pixels reach ``spp``. Regions that
stopped take no more samples, so a flat wall stops early and a caustic takes the budget.

**The error estimate.** For region r of pixels p with n_p samples, per-sample luminance
variance s_p^2 and mean luminance m_r over the region,

    e_r^2 = mean_p( (s_p^2 / n_p) / (m_p^2 + 0.01) )

with m_p the pixel's mean luminance so far: the relMSE that the region's pixels would have
against their expectation (relMSE's own 0.01 keeps black pixels from looking infinitely noisy),
so a threshold t aims at a relMSE of about t^2. (Over the region's mean instead, a region of
dark and bright pixels stopped while its dark ones were still noisy: on mitsuba-matpreview the
frame's relMSE at 237 spp per pixel on average was 1.2x a fixed 256 spp frame's.)

**What the estimate of a pixel is, and its bias.** Every pass draws from the same sampler (the
render iteration's trees and guide, fixed before the iteration), so each sample is an unbiased
estimate of the pixel; the pixel is the mean of all of them (count weights, as ``combine`` all).
The decision to take a pass uses only passes already taken, but the number of samples N is a
stopping time, and the mean of a sample of random size N is not exactly unbiased: a region whose
first samples happened to miss a rare bright path looks smooth and stops, one that caught it
looks noisy and is diluted by more samples. The bias is of the order of the noise at stopping
(below the threshold by construction) and falls as 1/N; ``tests/worker/test_adaptive_sampling.py``
measures it against Mitsuba's ``path`` in the mean, and BENCHMARKS.md on real scenes
(``benchmarks/experiments/adaptive_bias.py``: over 32 seeds, door-gap +0.60 ± 0.46% and veach-ajar
-0.20 ± 0.28% of the frame's mean with regions stopping at a fifth of the cap, no block past
|z| 3: nothing measurable, against one frame's noise of 1.3-2%). A strictly
unbiased variant (decisions from a separate pilot whose samples are then discarded) would pay
the pilot's samples in every region; Cycles and Arnold make the same choice as here.

Decisions depend on samples only (never time or the worker), so a tile is bit-identical on any
worker.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from worker.engine.accumulate import LUMINANCE, PixelSums
from worker.engine.adaptive import RELMSE_EPSILON


#: A region whose error is under this fraction of the threshold stops at its first check (all but
#: flat); others need two checks in a row below it (``sample_adaptively``).
STOP_AT_ONCE_BELOW = 0.01


def region_relative_error(sums: PixelSums, pixel_region: np.ndarray, num_regions: int) -> np.ndarray:
    """e_r (module docstring) of each region from one iteration's samples."""
    counts = np.maximum(np.broadcast_to(sums.pixel_count, (len(pixel_region),)), 1)
    variance_of_mean = sums.sample_variance() / counts
    relative = variance_of_mean / ((sums.mean() @ LUMINANCE) ** 2 + RELMSE_EPSILON)
    pixels = np.maximum(np.bincount(pixel_region, minlength=num_regions), 1)
    return np.sqrt(np.bincount(pixel_region, weights=relative, minlength=num_regions) / pixels)


@dataclass
class AdaptiveResult:
    """What the passes did: samples per pixel each region got beyond the first ones, the error
    each region ended with, and how many passes there were."""

    added_spp: np.ndarray       # (regions,) int
    relative_error: np.ndarray  # (regions,) e_r after the last pass
    passes: int


def sample_adaptively(sums: PixelSums, budget: int, tile_width: int, tile_height: int, region_size: int,
                      pixel_region: np.ndarray, num_regions: int, threshold: float, trace,
                      max_samples: int) -> AdaptiveResult:
    """Add up to ``budget`` samples per pixel to ``sums`` (a tile's render iteration), region by
    region, while a region's error is above ``threshold``. ``trace(x0, y0, w, h, spp, wavefront)``
    traces a rectangle of the tile (tile coordinates) and returns its samples
    (``WavefrontOutput``: ordered by pixel, ``spp`` each); ``wavefront`` numbers the calls (for
    seeds), each at most ``max_samples`` samples."""
    regions_x = -(-tile_width // region_size)
    added = np.zeros(num_regions, dtype=np.int64)
    taken = 0  # samples per pixel every still-active region has been given by the passes
    error = region_relative_error(sums, pixel_region, num_regions)
    passes = wavefronts = 0
    regions_y = -(-tile_height // region_size)
    below_before = np.zeros(num_regions, dtype=bool)  # under the threshold at the last check
    while taken < budget:
        below = error <= threshold
        # A region stops once it is below the threshold at two checks in a row, or at once when
        # it is all but flat (an environment: error 0). One check alone stopped regions whose
        # first samples missed the rare bright paths (their sample variance looks small). (Half
        # the threshold for "at once" stopped most of veach-ajar's regions after one check.)
        active = ~((below & below_before) | (error <= threshold * STOP_AT_ONCE_BELOW))
        below_before = below
        if not active.any():
            break
        spp = min(sums.count + taken, budget - taken)  # doubling
        # One wavefront per row of regions, over the span from its first active region to its
        # last (a region of 16 x 16 pixels alone makes too small a wavefront: on matpreview they
        # cost 1.6x a fixed frame's time per sample); the regions inside a span take the pass too.
        rows = active.reshape(regions_y, regions_x)
        for ry in np.flatnonzero(rows.any(axis=1)):
            columns = np.flatnonzero(rows[ry])
            x0, y0 = int(columns[0]) * region_size, int(ry) * region_size
            w = min(tile_width, (int(columns[-1]) + 1) * region_size) - x0
            h = min(region_size, tile_height - y0)
            left = spp
            while left > 0:
                chunk = min(left, max(1, max_samples // (w * h)))
                out = trace(x0, y0, w, h, chunk, wavefronts)
                wavefronts += 1
                _add_rectangle(sums, out, x0, y0, w, h, chunk, tile_width)
                left -= chunk
            added[ry * regions_x + columns[0]: ry * regions_x + columns[-1] + 1] += spp
        taken += spp
        passes += 1
        error = region_relative_error(sums, pixel_region, num_regions)
    return AdaptiveResult(added, error, passes)


def _add_rectangle(sums: PixelSums, out, x0: int, y0: int, w: int, h: int, spp: int, tile_width: int) -> None:
    """A rectangle's samples into whole rows of the tile, its other pixels kept out."""
    band_pixels = (np.arange(h)[:, None] * tile_width + x0 + np.arange(w)[None, :]).ravel()
    samples = (band_pixels[:, None] * spp + np.arange(spp)[None, :]).ravel()
    rgb = np.zeros((h * tile_width * spp, 3))
    offsets = np.zeros((h * tile_width * spp, 2), dtype=np.float32)
    alpha = np.zeros(h * tile_width * spp, dtype=np.float32)
    rgb[samples], offsets[samples], alpha[samples] = out.rgb, out.film_offset, out.alpha
    keep = np.zeros((h * tile_width, spp), dtype=bool)
    keep[band_pixels] = True
    sums.add_extra_band(y0 * tile_width, rgb, spp, keep, offsets, alpha)

"""Adaptive guiding: keep a region's tree only where guided samples measured a gain.

Guiding is not free: a guided sample costs ``c`` (about 1.25) times one of
Mitsuba's ``path`` (tree draws, records, the Python side), and a tree learnt
from a few noisy records can raise the variance as easily as lower it. Rather
than assume, the runner measures. With ``GuidingSpec.adaptive`` the schedule has
two collection iterations: the first is uniform (no tree yet), the second is
drawn from the tree the first built. Both are unbiased estimates of the same
pixels, drawn from different densities, so their per-sample variances compare
the two samplers on fresh samples (the tree did not see the second iteration's
samples, so the comparison is not flattered by overfitting).

For guiding region r, with V_k(p) the per-sample variance of pixel p's
luminance in iteration k and M(r) the region's mean luminance (over its pixels
and both iterations),

    E_k(r) = sum over pixels p of r of  V_k(p) / (M(r)^2 + 0.01)

is the region's relative variance per sample (epsilon 0.01, as the benchmarks'
relMSE). The denominator is the region's mean, not each pixel's own: a pixel's
mean is made of the same samples as its variance, so dividing by it damps
exactly the bright outliers that dominate the error (on veach-ajar that made a
uniform iteration look 4x worse than a guided one whose true gain was 7%). At
equal time a guided sample is worth it when ``c * E_guided < E_uniform``; the
region then keeps its tree for the render iteration, otherwise it is rendered
with uniform numbers.

The guided kernel's cost is paid by the whole tile, though, not by the regions
that gain: its other regions would be rendered with uniform numbers at ``c``
times the cost of Mitsuba's ``path``, which draws the same unguided samples. So
the tile keeps guiding only when its error at equal time does drop:

    c * (sum over kept regions of E_guided + sum over the others of E_uniform)
        <  sum over all regions of E_uniform

(the left side: the guided kernel, the right: ``path`` everywhere, whose samples
have the uniform iteration's variance). Otherwise (and always when no region
keeps its tree) the render iteration is Mitsuba's ``path``: the tile does not
need guiding, and the native kernel is the fastest way to draw those samples.
Without this rule one lucky region of sixteen put a whole tile on the slower
kernel (BENCHMARKS.md).

The decision reads samples only (never timings), so a tile gives the same bytes
on any worker. It depends on the collection samples, not on the render
iteration's: the render iteration's samples, given the decision, are still
unbiased, and combining iterations with fixed weights keeps the image unbiased.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from worker.engine.accumulate import LUMINANCE, PixelSums

# The relMSE epsilon of the benchmarks (tev's): dark pixels count by absolute error.
RELMSE_EPSILON = 0.01


@dataclass
class AdaptiveDecision:
    guide: np.ndarray            # (regions,) bool: the region keeps its tree for the render iteration
                                 # (all False: the tile renders it with Mitsuba's path)
    error_uniform: np.ndarray    # (regions,) E_uniform(r): relative variance per sample, uniform iteration
    error_guided: np.ndarray     # (regions,) E_guided(r): relative variance per sample, guided iteration


def region_errors(sums: PixelSums, region_mean_lum: np.ndarray, pixel_region: np.ndarray,
                  num_regions: int) -> np.ndarray:
    """E(r): sum over the region's pixels of per-sample variance / (region mean^2 + epsilon)."""
    variance_sum = np.bincount(pixel_region, weights=sums.sample_variance(), minlength=num_regions)
    return variance_sum / (region_mean_lum ** 2 + RELMSE_EPSILON)


def region_mean_luminance(pixel_mean_lum: np.ndarray, pixel_region: np.ndarray, num_regions: int) -> np.ndarray:
    """Mean over each region's pixels of their mean luminance."""
    pixels = np.maximum(np.bincount(pixel_region, minlength=num_regions), 1)
    return np.bincount(pixel_region, weights=pixel_mean_lum, minlength=num_regions) / pixels


def decide(uniform: PixelSums, guided: PixelSums, pixel_region: np.ndarray, num_regions: int,
           guided_cost: float) -> AdaptiveDecision:
    """Which regions keep guiding, from one uniform and one guided iteration of the same pixels."""
    total = uniform.count + guided.count
    # Both iterations estimate the same pixel: their pooled mean is the best reference at hand.
    pixel_mean_lum = ((uniform.rgb + guided.rgb) / max(total, 1)) @ LUMINANCE
    region_mean = region_mean_luminance(pixel_mean_lum, pixel_region, num_regions)
    error_uniform = region_errors(uniform, region_mean, pixel_region, num_regions)
    error_guided = region_errors(guided, region_mean, pixel_region, num_regions)
    # A region with no measured variance (black, constant) has nothing to gain.
    guide = (error_uniform > 0) & (guided_cost * error_guided < error_uniform)
    # The whole tile pays the guided kernel (module docstring): else Mitsuba's path everywhere.
    guided_error = np.where(guide, error_guided, error_uniform).sum()
    if not guided_cost * guided_error < error_uniform.sum():
        guide = np.zeros_like(guide)
    return AdaptiveDecision(guide=guide, error_uniform=error_uniform, error_guided=error_guided)

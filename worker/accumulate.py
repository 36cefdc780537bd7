"""Per-pixel accumulation of samples, and how iterations combine into the image.

Each iteration draws its samples from a distribution fixed before it starts
(the trees of the previous iterations), so each iteration's pixel mean is an
unbiased estimate on its own: E[F | trees] = I for every sample. How they
combine (``GuidingSpec.combine``):

- ``last`` (the paper): only the final iteration reaches the image.
- ``all``: every sample counts equally. Still unbiased (constant weights of
  unbiased estimates), and better than ``last`` unless guiding cuts the variance
  by more than about 2x, because the collection samples are not thrown away.
- ``inverse_variance``: iteration k weighted by n_k / s_k^2 per guiding region,
  s_k^2 the iteration's own mean per-sample variance there. The weights depend
  on the samples, so this is consistent but not strictly unbiased (the choice of
  Mueller et al. for practical path guiding in production); off by default.
"""

from __future__ import annotations

import numpy as np

# Rec. 709 luminance weights: the one definition on the host side (the kernel has its own
# copy as Python floats in worker/integrators/pss_guided.py).
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])


class PixelSums:
    """Sums of one iteration's samples per pixel: RGB, squared luminance and count."""

    def __init__(self, pixels: int):
        self.rgb = np.zeros((pixels, 3))
        self.lum_sq = np.zeros(pixels)
        self.count = 0  # samples per pixel (every pixel gets the same number)

    def add(self, rgb: np.ndarray, spp: int) -> None:
        """Add ``spp`` samples per pixel; ``rgb`` (pixels * spp, 3) is ordered by pixel."""
        pixels = len(self.lum_sq)
        rgb = rgb.reshape(pixels, spp, 3).astype(np.float64)
        lum = rgb @ LUMINANCE
        self.rgb += rgb.sum(axis=1)
        self.lum_sq += (lum * lum).sum(axis=1)
        self.count += spp

    def mean(self) -> np.ndarray:
        return self.rgb / max(self.count, 1)

    def sample_variance(self) -> np.ndarray:
        """Unbiased per-sample variance of the luminance, per pixel (0 with fewer than 2 samples)."""
        n = self.count
        if n < 2:
            return np.zeros_like(self.lum_sq)
        mean_lum = self.mean() @ LUMINANCE
        return np.maximum(self.lum_sq - n * mean_lum ** 2, 0.0) / (n - 1)


def combine(iterations: list[PixelSums], mode: str,
            pixel_region: np.ndarray, num_regions: int) -> tuple[np.ndarray, np.ndarray, int]:
    """(rgb mean (P,3), variance of the mean (P,), samples in the image) from the iterations,
    in schedule order (the last one is the render iteration)."""
    used = [s for s in iterations if s.count > 0]
    if mode == "last" or len(used) == 1:
        final = iterations[-1]
        return final.mean(), final.sample_variance() / max(final.count, 1), final.count
    if mode == "all":
        weights = np.array([[s.count] for s in used], dtype=np.float64).repeat(len(pixel_region), axis=1)
    elif mode == "inverse_variance":
        weights = []
        for s in used:
            var = s.sample_variance()
            region_var = np.bincount(pixel_region, weights=var, minlength=num_regions) / \
                np.maximum(np.bincount(pixel_region, minlength=num_regions), 1)
            # A region without variance (black, or one sample) gets the plain sample-count weight.
            w = np.where(region_var > 0, s.count / np.where(region_var > 0, region_var, 1.0), np.nan)
            weights.append(w[pixel_region])
        weights = np.array(weights)
        fallback = np.isnan(weights).any(axis=0)
        counts = np.array([[s.count] for s in used], dtype=np.float64)
        weights[:, fallback] = np.broadcast_to(counts, (len(used), len(pixel_region)))[:, fallback]
    else:
        raise ValueError(f"combine mode {mode!r}: use last, all or inverse_variance")
    weights = weights / weights.sum(axis=0, keepdims=True)
    mean = sum(w[:, None] * s.mean() for w, s in zip(weights, used))
    variance = sum(w ** 2 * s.sample_variance() / s.count for w, s in zip(weights, used))
    return mean, variance, sum(s.count for s in used)

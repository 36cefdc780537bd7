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
        # What one of these samples weighs against one of the tile's own under combine "all"
        # (below 1: the samples of a frame's learning pass that are noisier than the tile's).
        self.sample_weight = 1.0

    def add(self, rgb: np.ndarray, spp: int) -> None:
        """Add ``spp`` samples per pixel; ``rgb`` (pixels * spp, 3) is ordered by pixel."""
        self.add_band(0, rgb.reshape(len(self.lum_sq) * spp, 3), spp)  # (the reshape checks the size)
        self.count += spp

    def add_band(self, first_pixel: int, rgb: np.ndarray, spp: int, keep: np.ndarray | None = None) -> None:
        """Add ``spp`` samples to each of the pixels from ``first_pixel`` on (``rgb`` ordered by
        pixel, as in :meth:`add`), or of them those ``keep`` (pixels, spp) marks, leaving
        :attr:`count` to the caller: a frame traced in bands of rows, every pixel of which gets
        the same number of samples in the end."""
        rgb = rgb.reshape(-1, spp, 3).astype(np.float64)
        if keep is not None:
            rgb = rgb * keep[:, :, None]
        lum = rgb @ LUMINANCE
        band = slice(first_pixel, first_pixel + len(rgb))
        self.rgb[band] += rgb.sum(axis=1)
        self.lum_sq[band] += (lum * lum).sum(axis=1)

    def merge(self, other: "PixelSums") -> None:
        """Add another set of samples of the same pixels (the two become one)."""
        self.rgb += other.rgb
        self.lum_sq += other.lum_sq
        self.count += other.count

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
        # Fixed weights, whatever the samples: the combination stays unbiased.
        weights = np.array([[s.count * s.sample_weight] for s in used],
                           dtype=np.float64).repeat(len(pixel_region), axis=1)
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
    # A set of one sample per pixel (the frame's one learning sample of a frame that renders
    # without its guide) has no sample variance of its own: it gets the others' (the same
    # integrand), not 0, which would understate the pixel's variance (by 3% at 32 spp).
    per_sample = [s.sample_variance() if s.count >= 2 else None for s in used]
    measured = [(v, s.count - 1) for v, s in zip(per_sample, used) if v is not None]
    others = sum(v * dof for v, dof in measured) / sum(dof for _, dof in measured) if measured else 0.0
    variance = sum(w ** 2 * (others if v is None else v) / s.count for w, v, s in zip(weights, per_sample, used))
    return mean, variance, sum(s.count for s in used)


class LearntImage:
    """Samples of a frame's learning pass that reach the image (worker/frame_guide.py), kept
    as each pixel's mean RGB and per-sample luminance variance in float32: they travel with the
    frame's guide to every worker (16 bytes a pixel), and a worker that learnt the guide itself
    rounds them the same way, so every tile gets the same bits from either. ``sample_weight``
    is what one of them weighs against one of a tile's samples (a fixed number: unbiased)."""

    def __init__(self, mean: np.ndarray, variance: np.ndarray, count: int, sample_weight: float = 1.0):
        self.mean = np.asarray(mean, dtype=np.float32)          # (pixels, 3)
        self.variance = np.asarray(variance, dtype=np.float32)  # (pixels,)
        self.count = int(count)                                  # samples per pixel
        self.sample_weight = float(sample_weight)

    @classmethod
    def pooled(cls, iterations: list[PixelSums], sample_weight: float = 1.0) -> "LearntImage | None":
        """The iterations' samples as one set (count weights: each is unbiased), each of them
        weighing ``sample_weight`` in the image; None if none."""
        iterations = [s for s in iterations if s.count > 0]
        if not iterations or sample_weight <= 0.0:
            return None
        pool = PixelSums(len(iterations[0].lum_sq))
        for s in iterations:
            pool.merge(s)
        return cls(pool.mean(), pool.sample_variance(), pool.count, sample_weight)

    def pixel_sums(self, pixels: np.ndarray) -> PixelSums:
        """The sums of the given pixels (indices into the frame, a tile's pixels in its order),
        to combine with a tile's iterations."""
        n = self.count
        sums = PixelSums(len(pixels))
        mean = self.mean[pixels].astype(np.float64)
        sums.rgb = mean * n
        sums.lum_sq = self.variance[pixels].astype(np.float64) * (n - 1) + n * (mean @ LUMINANCE) ** 2
        sums.count = n
        sums.sample_weight = self.sample_weight
        return sums

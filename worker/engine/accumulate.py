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

**The film's filter.** With a reconstruction filter other than the box (worker/engine/film_filter.py)
each iteration also splats its samples into :class:`~worker.engine.film_filter.FilteredSums` (the
tile plus a margin), and the same combination is applied to them sample by sample: iteration
k's samples weigh c_k = w_k / n_k each (w_k its weight above, n_k its samples per pixel), so
the filtered pixel is sum_k c_k A_k / sum_k c_k W_k (A the filter-weighted sums, W the sums of
weights), which with the box filter (W_k = n_k) is the combination above. The weights of
``inverse_variance`` vary by region; a pixel of the margin takes those of the nearest pixel of
the tile. The variance channel stays that of the pixel's own samples (its box estimate).
"""

from __future__ import annotations

import numpy as np

# Rec. 709 luminance weights: the one definition on the host side (the kernel has its own
# copy as Python floats in worker/engine/integrators/pss_guided.py).
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])


class PixelSums:
    """Sums of one iteration's samples per pixel: RGB, alpha, squared luminance and count."""

    def __init__(self, pixels: int, filtered=None):
        self.rgb = np.zeros((pixels, 3))
        self.alpha = np.zeros(pixels)  # the samples' alpha (1: the camera ray hit the scene)
        # The same samples splatted with the film's filter (worker.engine.film_filter.FilteredSums), or
        # None for the box filter (then the per-pixel sums are the image's).
        self.filtered = filtered
        self.lum_sq = np.zeros(pixels)
        self.count = 0  # samples per pixel (every pixel gets the same number) ...
        # ... and per pixel, the samples adaptive sampling added beyond it (None: none did;
        # RenderSpec.noise_threshold, worker/engine/tile_runner.py).
        self.extra: np.ndarray | None = None
        # What one of these samples weighs against one of the tile's own under combine "all"
        # (below 1: the samples of a frame's learning pass that are noisier than the tile's).
        self.sample_weight = 1.0

    def add(self, rgb: np.ndarray, spp: int, offsets: np.ndarray | None = None,
            alpha: np.ndarray | None = None) -> None:
        """Add ``spp`` samples per pixel; ``rgb`` (pixels * spp, 3) is ordered by pixel,
        ``offsets`` (pixels * spp, 2) are their positions in their pixels (needed with a filter),
        ``alpha`` (pixels * spp,) theirs (1 if not given)."""
        self.add_band(0, rgb.reshape(len(self.lum_sq) * spp, 3), spp, offsets=offsets, alpha=alpha)
        self.count += spp

    def add_band(self, first_pixel: int, rgb: np.ndarray, spp: int, keep: np.ndarray | None = None,
                 offsets: np.ndarray | None = None, alpha: np.ndarray | None = None) -> None:
        """Add ``spp`` samples to each of the pixels from ``first_pixel`` on (``rgb`` ordered by
        pixel, as in :meth:`add`), or of them those ``keep`` (pixels, spp) marks, leaving
        :attr:`count` to the caller: a frame traced in bands of rows, every pixel of which gets
        the same number of samples in the end."""
        if self.filtered is not None:
            if offsets is None:
                raise ValueError("a filtered PixelSums needs the samples' offsets in their pixels")
            self.filtered.add_rows(first_pixel // self.filtered.width, rgb, spp, offsets, keep, alpha)
        rgb = rgb.reshape(-1, spp, 3).astype(np.float64)
        alpha = np.ones(rgb.shape[:2]) if alpha is None else alpha.reshape(-1, spp).astype(np.float64)
        if keep is not None:
            rgb = rgb * keep[:, :, None]
            alpha = alpha * keep
        lum = rgb @ LUMINANCE
        band = slice(first_pixel, first_pixel + len(rgb))
        self.rgb[band] += rgb.sum(axis=1)
        self.alpha[band] += alpha.sum(axis=1)
        self.lum_sq[band] += (lum * lum).sum(axis=1)

    def add_extra_band(self, first_pixel: int, rgb: np.ndarray, spp: int, keep: np.ndarray,
                       offsets: np.ndarray | None = None, alpha: np.ndarray | None = None) -> None:
        """:meth:`add_band` for samples only some pixels get (adaptive sampling): ``keep``
        (pixels, spp) marks them, and each pixel's own count grows by its kept samples."""
        self.add_band(first_pixel, rgb, spp, keep, offsets, alpha)
        if self.extra is None:
            self.extra = np.zeros(len(self.lum_sq), dtype=np.int64)
        self.extra[first_pixel:first_pixel + len(keep)] += keep.sum(axis=1)

    @property
    def pixel_count(self):
        """Samples per pixel: :attr:`count`, or an array (P,) where adaptive sampling added some."""
        return self.count if self.extra is None else self.count + self.extra

    def merge(self, other: "PixelSums") -> None:
        """Add another set of samples of the same pixels (the two become one)."""
        if other.extra is not None:
            self.extra = other.extra.copy() if self.extra is None else self.extra + other.extra
        self.rgb += other.rgb
        self.alpha += other.alpha
        self.lum_sq += other.lum_sq
        self.count += other.count
        if self.filtered is not None:
            self.filtered.merge(other.filtered)

    def merge_rows(self, other: "PixelSums", first_pixel: int) -> None:
        """Add ``other``, the sums of whole rows of the same frame starting at ``first_pixel``
        (a learning part's, worker/engine/learning_pass.py); the count stays the caller's."""
        rows = slice(first_pixel, first_pixel + len(other.lum_sq))
        self.rgb[rows] += other.rgb
        self.alpha[rows] += other.alpha
        self.lum_sq[rows] += other.lum_sq
        if self.filtered is not None:
            self.filtered.merge_rows(other.filtered, first_pixel // self.filtered.width)

    def mean(self) -> np.ndarray:
        if self.extra is not None:
            return self.rgb / np.maximum(self.pixel_count, 1)[:, None]
        return self.rgb / max(self.count, 1)

    def sample_variance(self) -> np.ndarray:
        """Unbiased per-sample variance of the luminance, per pixel (0 with fewer than 2 samples)."""
        n = self.pixel_count
        if np.max(n) < 2:
            return np.zeros_like(self.lum_sq)
        mean_lum = self.mean() @ LUMINANCE
        return np.where(n >= 2, np.maximum(self.lum_sq - n * mean_lum ** 2, 0.0) / np.maximum(n - 1, 1), 0.0)


def iteration_weights(iterations: list[PixelSums], mode: str, pixel_region: np.ndarray,
                      num_regions: int) -> tuple[list[PixelSums], np.ndarray]:
    """(the iterations that hold samples, their weights (K, P) per pixel, summing to 1 over K)."""
    used = [s for s in iterations if s.count > 0]
    if mode == "last" or len(used) == 1:
        return [iterations[-1]], np.ones((1, len(pixel_region)))
    if mode == "all":
        # Fixed weights, whatever the samples: the combination stays unbiased.
        # (Per pixel where adaptive sampling gave pixels their own counts.)
        weights = np.array([np.broadcast_to(np.asarray(s.pixel_count, dtype=np.float64) * s.sample_weight,
                                            (len(pixel_region),)) for s in used])
    elif mode == "inverse_variance":
        if any(s.extra is not None for s in used):
            raise ValueError("combine inverse_variance weighs whole iterations: it cannot take adaptive "
                             "sampling's per-pixel counts (RenderSpec.noise_threshold)")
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
    return used, weights / weights.sum(axis=0, keepdims=True)


def combine(iterations: list[PixelSums], mode: str,
            pixel_region: np.ndarray, num_regions: int) -> tuple[np.ndarray, np.ndarray, int]:
    """(rgb mean (P,3), variance of the mean (P,), samples in the image: a number, or per
    pixel (P,) after adaptive sampling) from the iterations, in schedule order (the last one is
    the render iteration)."""
    used, weights = iteration_weights(iterations, mode, pixel_region, num_regions)
    if len(used) == 1:
        final = used[0]
        return final.mean(), final.sample_variance() / np.maximum(final.pixel_count, 1), final.pixel_count
    mean = sum(w[:, None] * s.mean() for w, s in zip(weights, used))
    # A set of one sample per pixel (the frame's one learning sample of a frame that renders
    # without its guide) has no sample variance of its own: it gets the others' (the same
    # integrand), not 0, which would understate the pixel's variance (by 3% at 32 spp).
    per_sample = [s.sample_variance() if s.count >= 2 else None for s in used]
    measured = [(v, s.count - 1) for v, s in zip(per_sample, used) if v is not None]
    others = sum(v * dof for v, dof in measured) / sum(dof for _, dof in measured) if measured else 0.0
    variance = sum(w ** 2 * (others if v is None else v) / s.pixel_count for w, v, s in zip(weights, per_sample, used))
    return mean, variance, sum(s.pixel_count for s in used)


def combine_alpha(iterations: list[PixelSums], mode: str, pixel_region: np.ndarray, num_regions: int) -> np.ndarray:
    """Each pixel's alpha (P,): its iterations' mean alphas with the weights of :func:`combine`."""
    used, weights = iteration_weights(iterations, mode, pixel_region, num_regions)
    return sum(w * s.alpha / np.maximum(s.pixel_count, 1) for w, s in zip(weights, used))


def combine_filtered(iterations: list[PixelSums], mode: str, pixel_region: np.ndarray, num_regions: int,
                     width: int, height: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The filtered sums of the combination (module docstring): (rgb (h + 2n, w + 2n, 3),
    alpha and weight (h + 2n, w + 2n)) over the tile (``width`` x ``height``) and its margin n,
    each iteration's samples weighing c_k = w_k / n_k."""
    used, weights = iteration_weights(iterations, mode, pixel_region, num_regions)
    margin = used[0].filtered.filter.margin
    # Each pixel of the block takes the weights of the nearest pixel of the tile.
    rows = np.clip(np.arange(height + 2 * margin) - margin, 0, height - 1)
    cols = np.clip(np.arange(width + 2 * margin) - margin, 0, width - 1)
    nearest = (rows[:, None] * width + cols[None, :])
    rgb = np.zeros((height + 2 * margin, width + 2 * margin, 3))
    alpha = np.zeros((height + 2 * margin, width + 2 * margin))
    weight = np.zeros((height + 2 * margin, width + 2 * margin))
    for w, s in zip(weights, used):
        per_sample = (w / s.pixel_count)[nearest]
        rgb += per_sample[..., None] * s.filtered.rgb
        alpha += per_sample * s.filtered.alpha
        weight += per_sample * s.filtered.weight
    return rgb, alpha, weight


class LearntImage:
    """Samples of a frame's learning pass that reach the image (worker/engine/frame_guide.py), kept
    as each pixel's mean RGB and per-sample luminance variance in float32 (with a filter other
    than the box, also the frame's filter-weighted sums and sums of weights, :attr:`filtered_rgb`
    and :attr:`filtered_weight`, (H, W, 3) and (H, W)): they travel with the frame's guide to
    every worker (16 bytes a pixel, 32 with a filter), and a worker that learnt the guide itself
    rounds them the same way, so every tile gets the same bits from either. ``sample_weight``
    is what one of them weighs against one of a tile's samples (a fixed number: unbiased)."""

    def __init__(self, mean: np.ndarray, variance: np.ndarray, count: int, sample_weight: float = 1.0,
                 filtered_rgb: np.ndarray | None = None, filtered_weight: np.ndarray | None = None,
                 alpha: np.ndarray | None = None, filtered_alpha: np.ndarray | None = None):
        self.mean = np.asarray(mean, dtype=np.float32)          # (pixels, 3)
        # Each pixel's mean alpha (pixels,), and with a filter its weighted sum (H, W); None: opaque.
        self.alpha = None if alpha is None else np.asarray(alpha, dtype=np.float32)
        self.filtered_alpha = None if filtered_alpha is None else np.asarray(filtered_alpha, dtype=np.float32)
        self.variance = np.asarray(variance, dtype=np.float32)  # (pixels,)
        self.count = int(count)                                  # samples per pixel
        self.sample_weight = float(sample_weight)
        self.filtered_rgb = None if filtered_rgb is None else np.asarray(filtered_rgb, dtype=np.float32)
        self.filtered_weight = None if filtered_weight is None else np.asarray(filtered_weight, dtype=np.float32)

    @classmethod
    def pooled(cls, iterations: list[PixelSums], sample_weight: float = 1.0) -> "LearntImage | None":
        """The iterations' samples as one set (count weights: each is unbiased), each of them
        weighing ``sample_weight`` in the image; None if none. Frame-wide sums: a filtered
        iteration's margin (beyond the frame) is dropped, as Mitsuba's film drops its border."""
        iterations = [s for s in iterations if s.count > 0]
        if not iterations or sample_weight <= 0.0:
            return None
        first = iterations[0]
        pool = PixelSums(len(first.lum_sq))
        for s in iterations:
            pool.merge(s)
        filtered_rgb = filtered_weight = filtered_alpha = None
        if first.filtered is not None:
            interiors = [s.filtered.interior() for s in iterations]
            filtered_rgb, filtered_alpha, filtered_weight = (sum(parts) for parts in zip(*interiors))
        return cls(pool.mean(), pool.sample_variance(), pool.count, sample_weight, filtered_rgb, filtered_weight,
                   pool.alpha / max(pool.count, 1), filtered_alpha)

    def pixel_sums(self, pixels: np.ndarray, tile=None, film_filter=None) -> PixelSums:
        """The sums of the given pixels (indices into the frame, a tile's pixels in its order),
        to combine with a tile's iterations; with a filter, ``tile`` (its rectangle) gets the
        learning samples' filtered sums on its own pixels (they already hold what every
        learning sample splatted there; the margin is left to the neighbouring tiles)."""
        n = self.count
        sums = PixelSums(len(pixels))
        mean = self.mean[pixels].astype(np.float64)
        sums.rgb = mean * n
        sums.lum_sq = self.variance[pixels].astype(np.float64) * (n - 1) + n * (mean @ LUMINANCE) ** 2
        sums.count = n
        sums.sample_weight = self.sample_weight
        sums.alpha = np.full(len(pixels), float(n)) if self.alpha is None else self.alpha[pixels].astype(np.float64) * n
        if self.filtered_rgb is not None:
            from worker.engine.film_filter import FilteredSums

            block = FilteredSums(film_filter, tile.x0, tile.y0, tile.width, tile.height)
            m = film_filter.margin
            inside = (slice(m, m + tile.height), slice(m, m + tile.width))
            frame = (slice(tile.y0, tile.y0 + tile.height), slice(tile.x0, tile.x0 + tile.width))
            block.rgb[inside] = self.filtered_rgb[frame]
            block.weight[inside] = self.filtered_weight[frame]
            block.alpha[inside] = self.filtered_weight[frame] if self.filtered_alpha is None \
                else self.filtered_alpha[frame]
            sums.filtered = block
        return sums

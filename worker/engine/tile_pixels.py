"""A tile's pixels from its iterations' sums: what reaches the image, and what the compositor adds up.

Which iterations reach the image is ``GuidingSpec.combine`` (worker/engine/accumulate.py): the paper's
last only, all samples, or inverse-variance weights; a tile of Mitsuba's path alone has one
iteration ("all" is "last" there). The frame's learning samples that reach the image
(worker/engine/frame_guide.image_share) join the tile's own with fixed weights, as its iterations do
under "all": each weighs its ``LearntImage.sample_weight`` (1, or less for a directional frame's).

The compositor adds up the film filter's weighted sums over the tile and its margin (the box
filter: the pixel means, weight 1); the tile also reports its own estimate of its pixels from
them (its samples only: the frame's pixel also has its neighbours').
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.tile_result import develop
from worker.engine.accumulate import PixelSums, combine, combine_alpha, combine_filtered
from worker.engine.sample_layout import TileRegions


@dataclass
class TilePixels:
    """The tile's image and its sums (see the module's docstring)."""

    mean: np.ndarray        # (pixels, 3) float64: the combined estimate of each pixel
    variance: np.ndarray    # (pixels,) of the pixel means' luminance
    spp: np.ndarray         # (height, width) uint32: samples per pixel in the image
    rgb: np.ndarray         # (height, width, 3) float32: the tile's own developed pixels
    alpha: np.ndarray       # (height, width) float32
    rgb_sum: np.ndarray     # the filter's weighted sums over the tile and its margin
    alpha_sum: np.ndarray
    weight_sum: np.ndarray
    learning_spp_in_image: int = 0  # samples per pixel of the frame's learning pass in the image


def combine_tile_pixels(renderer, tile, plan, pixel_sums: list[PixelSums], regions: TileRegions) -> TilePixels:
    """Combine the iterations' ``pixel_sums`` of ``tile`` as ``plan`` says (module docstring)."""
    image_mode = plan.guiding.combine if plan.guided else "all"
    image_sums = pixel_sums
    learnt = plan.frame.image() if plan.frame is not None else None
    if learnt is not None and image_mode == "all":
        frame_pixels = (np.arange(tile.y0, tile.y0 + tile.height)[:, None] * renderer.width
                        + np.arange(tile.x0, tile.x0 + tile.width)).ravel()
        image_sums = [learnt.pixel_sums(frame_pixels, tile, renderer.film_filter)] + pixel_sums
    learning_spp = learnt.count if image_sums is not pixel_sums else 0
    of_pixel, count = regions.of_pixel, regions.count
    mean, variance, spp_image = combine(image_sums, image_mode, of_pixel, count)
    h, w = tile.height, tile.width
    film_filter = renderer.film_filter
    if film_filter.box:
        rgb_sum, weight_sum = mean.reshape(h, w, 3), np.ones((h, w))
        alpha_sum = combine_alpha(image_sums, image_mode, of_pixel, count).reshape(h, w)
        rgb_img, alpha_img = rgb_sum.astype(np.float32), alpha_sum.astype(np.float32)
    else:
        rgb_sum, alpha_sum, weight_sum = combine_filtered(image_sums, image_mode, of_pixel, count, w, h)
        m = film_filter.margin
        inside = (slice(m, m + h), slice(m, m + w))
        rgb_img = develop(rgb_sum[inside], weight_sum[inside]).astype(np.float32)
        alpha_img = develop(alpha_sum[inside], weight_sum[inside]).astype(np.float32)
    spp_pixels = np.broadcast_to(np.asarray(spp_image, dtype=np.uint32), (h * w,)).reshape(h, w).copy()
    return TilePixels(mean=mean, variance=variance.reshape(h, w).astype(np.float32), spp=spp_pixels,
                      rgb=rgb_img, alpha=alpha_img, rgb_sum=rgb_sum.astype(np.float32),
                      alpha_sum=alpha_sum.astype(np.float32), weight_sum=weight_sum.astype(np.float32),
                      learning_spp_in_image=learning_spp)

"""One world-space guide per frame, learnt before its tiles and shared by all of them.

A tile's own collection paths are few: on veach-ajar the relay's per-sample gain grew from
1.98x to 2.25x to 3.30x as the tile grew from 32 to 64 to 160 px (BENCHMARKS.md), because a
grid cell of the world guide sees the light that reaches it through every pixel, not only
through the tile's. With ``GuidingSpec.world_scope = "frame"`` a learning pass traces the
whole frame first, with no PSS trees:

    learning iterations of 1, 2, 4, ... spp (the last takes the rest of
    ``world_learn_fraction * spp``), each over every tile of the frame, with the guide
    built from all records so far (Mueller et al. 2017's doubling iterations)

and every tile then starts from a copy of that guide and adds its own collection records to
it. The learning samples do not reach the image (they are extra cost, counted in every
equal-time benchmark). Everything is seeded from (job seed, frame), so the frame's guide is
the same on every worker, and so are the tiles rendered from it: a worker may compute it
itself or take it from the farm's cache (``worker.farm_worker``) and get the same bits.

Unbiasedness is unchanged: the guide is fixed before any image sample is drawn from it, and
the kernel weights each sample by the density it was drawn with.
"""

from __future__ import annotations

import math

import numpy as np

from services.render_spec import split_tiles
from worker.accumulate import LUMINANCE
from worker.adaptive import region_mean_luminance


def learn_schedule(total_spp: int) -> list[int]:
    """Doubling iterations summing to ``total_spp``: 1, 2, 4, ...; the last one also takes what
    a further doubling would not fit (8 -> [1, 2, 5])."""
    if total_spp < 1:
        return []
    schedule, spp = [], 1
    while sum(schedule) + spp + 2 * spp <= total_spp:
        schedule.append(spp)
        spp *= 2
    schedule.append(total_spp - sum(schedule))
    return schedule


def learn_spp(spec_spp: int, fraction: float) -> int:
    """Samples per pixel of the learning pass for a frame of ``spec_spp``."""
    return max(1, round(spec_spp * fraction))


def learn_frame_guide(renderer, seed_key: tuple, spp: int):
    """The frame's world guide, learnt by ``renderer`` (a ``FrameRenderer``) from seeds of
    ``seed_key``, at the learning share of ``spp``; returns the built ``WorldGuide``."""
    from worker.tile_runner import MAX_RECORD_WAVEFRONT, derive_seed

    guiding = renderer.spec.guiding
    world = renderer.new_world_guide()
    tiles = split_tiles(renderer.width, renderer.height, renderer.spec.tile_size)
    R = guiding.region_size
    # Per tile: which guiding region each pixel is in, and the luminance summed so far (the
    # guide-driven Russian roulette compares a path with its region's mean, as in a tile).
    layouts = []
    for tile in tiles:
        regions_x = math.ceil(tile.width / R)
        pix_y, pix_x = np.divmod(np.arange(tile.width * tile.height), tile.width)
        pixel_region = (pix_y // R) * regions_x + pix_x // R
        layouts.append((pixel_region, regions_x * math.ceil(tile.height / R)))
    lum_sums = [np.zeros(t.width * t.height) for t in tiles]
    samples_so_far = 0

    for it_index, iteration_spp in enumerate(learn_schedule(learn_spp(spp, guiding.world_learn_fraction))):
        for tile, (pixel_region, num_regions), lum_sum in zip(tiles, layouts, lum_sums):
            pixels = tile.width * tile.height
            lane_pixel = None
            if samples_so_far:
                region_mean = region_mean_luminance(lum_sum / samples_so_far, pixel_region, num_regions)
                lane_pixel = region_mean[pixel_region].astype(np.float32)
            passes = max(1, math.ceil(pixels * iteration_spp / MAX_RECORD_WAVEFRONT))
            for pass_index in range(passes):
                pass_spp = iteration_spp // passes + (1 if pass_index < iteration_spp % passes else 0)
                if pass_spp == 0:
                    continue
                seed = derive_seed(*seed_key, "world-learn", tile.index, it_index, pass_index)
                out = renderer.tracer.trace(
                    tile.x0, tile.y0, tile.width, tile.height, pass_spp, seed & 0xFFFFFFFF,
                    world=world.arrays, collect_world=True,
                    lane_pixel=None if lane_pixel is None else np.repeat(lane_pixel, pass_spp))
                rgb = np.where(np.isfinite(out.rgb), out.rgb, 0.0)
                lum_sum += (rgb @ LUMINANCE).reshape(pixels, pass_spp).sum(axis=1)
                world.add(*out.world_records)
        samples_so_far += iteration_spp
        world.build()
    return world

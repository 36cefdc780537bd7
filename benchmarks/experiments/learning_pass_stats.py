"""What a frame's learning pass could tell about the world guide: per learning iteration, the
zero-radiance ratio and the relative variance per sample, then the guide's true per-sample gain.

    .venv/bin/python benchmarks/experiments/learning_pass_stats.py ../shared/scenes/cornell-box/scene.xml 128x128 4,4,8,16 32

Arguments: scene, WIDTHxHEIGHT, the learning schedule (spp per iteration, comma-separated; the
first is unguided: its guide is still empty), the spp of the test renders, then KEY=VALUE scene
parameters. The world guide is the relay preset's, with no PSS trees (only the world guide is
measured). Each learning iteration prints its zero-radiance ratio (paths that gathered no
emission plus emitter samples that brought nothing, over both; the statistic world_auto
decides on), its relative variance per sample E (adaptive guiding's statistic, summed over the
frame: worker/engine/adaptive.py) and E's gain over the unguided first iteration; then the frame is
rendered twice at the test spp from fresh seeds, unguided and with the final guide (and its
Russian roulette), for the guide's true per-sample gain, time ratio and ratio of emitter
samples per path (a proxy for path length).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np


from bench.frames import base_spec, open_renderer, standard_method  # noqa: E402
from worker.engine.accumulate import LUMINANCE, PixelSums  # noqa: E402
from worker.engine.adaptive import region_errors, region_mean_luminance  # noqa: E402
from worker.engine.sample_layout import MAX_RECORD_WAVEFRONT, derive_seed, pixel_regions  # noqa: E402


def main() -> None:
    if len(sys.argv) < 5:
        sys.exit(__doc__)
    scene, res = sys.argv[1], tuple(int(v) for v in sys.argv[2].split("x"))
    schedule, test_spp = [int(v) for v in sys.argv[3].split(",")], int(sys.argv[4])
    params = dict(kv.split("=", 1) for kv in sys.argv[5:])
    method = standard_method("relay", base_spec(res, None))
    renderer = open_renderer(scene, method.spec, params, "llvm_ad_rgb", 0)
    width, height = renderer.width, renderer.height
    pixel_region, num_regions = pixel_regions(width, height, method.spec.guiding.region_size)

    def trace_frame(spp, seed, world, collect, lane_pixel):
        """The whole frame in row bands: (PixelSums, zero-radiance ratio, NEE per path, us per sample)."""
        sums, counts, kernel_s = PixelSums(width * height), np.zeros(3), 0.0
        rows = max(1, MAX_RECORD_WAVEFRONT // (width * spp))
        for y0 in range(0, height, rows):
            band_height = min(rows, height - y0)
            band = slice(y0 * width, (y0 + band_height) * width)
            out = renderer.tracer.trace(
                0, y0, width, band_height, spp, derive_seed("learning-pass-stats", seed, y0) & 0xFFFFFFFF,
                world=world.arrays if world else None, collect_world=collect,
                lane_pixel=None if lane_pixel is None else np.repeat(lane_pixel[band], spp))
            kernel_s += out.kernel_s
            part = PixelSums(band_height * width)
            part.add(np.where(np.isfinite(out.rgb), out.rgb, 0.0), spp)
            sums.rgb[band] += part.rgb
            sums.lum_sq[band] += part.lum_sq
            counts += (out.zero_path.sum(), out.nee_zero.sum(), out.nee_count.sum())
            if collect:
                world.add(*out.world_records)
        sums.count = spp
        paths = width * height * spp
        return sums, (counts[0] + counts[1]) / (paths + counts[2]), counts[2] / paths, kernel_s / paths * 1e6

    world, iterations, lane_pixel = renderer.new_world_guide(), [], None
    for index, spp in enumerate(schedule):
        iterations.append(trace_frame(spp, index, world, True, lane_pixel))
        world.build()
        so_far = sum(it[0].rgb for it in iterations) @ LUMINANCE / sum(it[0].count for it in iterations)
        lane_pixel = region_mean_luminance(so_far, pixel_region, num_regions)[pixel_region].astype(np.float32)
    pooled = sum(it[0].rgb for it in iterations) @ LUMINANCE / sum(it[0].count for it in iterations)
    region_mean = region_mean_luminance(pooled, pixel_region, num_regions)
    errors = [region_errors(it[0], region_mean, pixel_region, num_regions).sum() for it in iterations]
    print(f"{Path(scene).parent.name} {width}x{height}, learning schedule {schedule}")
    for index, ((sums, zero, nee, us), error) in enumerate(zip(iterations, errors)):
        print(f"  iteration {index} ({sums.count} spp): zero-radiance ratio {zero:.3f}, E {error:.4g}, "
              f"gain over the first {errors[0] / error:.2f}, NEE per path {nee:.2f}, {us:.2f} us/sample")
    unguided = trace_frame(test_spp, 1000, None, False, None)
    guided = trace_frame(test_spp, 1001, world, False, lane_pixel)
    region_mean = region_mean_luminance(((unguided[0].rgb + guided[0].rgb) / (2 * test_spp)) @ LUMINANCE,
                                        pixel_region, num_regions)
    e_u, e_g = (region_errors(r[0], region_mean, pixel_region, num_regions).sum() for r in (unguided, guided))
    print(f"  {test_spp} spp from fresh seeds: per-sample gain of the final guide {e_u / e_g:.2f}, time "
          f"ratio {guided[3] / unguided[3]:.2f}, NEE per path {guided[2]:.2f} vs {unguided[2]:.2f}")


if __name__ == "__main__":
    main()

"""What the learning pass would measure of the world guide's directions at each of its iterations.

    .venv/bin/python benchmarks/experiments/gain_by_iteration.py 512 2 ../shared/scenes/veach-ajar/scene.xml:160x90 \\
        scenes/sun-room/scene.xml:160x120

Each argument after the spp and the seed count is SCENE:WIDTHxHEIGHT[:KEY=VALUE,...]. The default
preset's learning schedule at SPP (``frame_guide.learn_schedule``), every iteration after the
unguided first one traced with odd lanes the plain path tracer (as the measured decision's pass,
``frame_guide._measure_directions``): per iteration, the records its guide was built from, the
directions' gain per sample (``GainMeter``), their cost (``frame_guide.direction_cost``) and the
efficiency gain / cost, which the measured decision compares with ``world_min_efficiency``.
"""

from __future__ import annotations

import sys

import numpy as np

from bench.args import parse_scene_item
from bench.frames import base_spec, open_renderer, standard_method
from worker.engine import frame_guide
from worker.engine.adaptive import region_mean_luminance
from worker.engine.guiding.gain_meter import GainMeter
from worker.engine.learnt_frame import LearntFrame
from worker.engine.sample_layout import pixel_regions


def curve(renderer, seed: int, spp: int) -> list[str]:
    guiding, w, h = renderer.spec.guiding, renderer.width, renderer.height
    world = LearntFrame(renderer.new_world_guide()).world
    pixel_region, regions = pixel_regions(w, h, guiding.region_size)
    lum_sum, so_far, row = np.zeros(w * h), 0, []
    schedule = frame_guide.measured_schedule(frame_guide.learn_spp(spp, guiding.world_learn_fraction))
    for index, iteration_spp in enumerate(schedule):
        meter, vertices = GainMeter(w, h), np.zeros(2, np.int64)

        def per_band(band, pass_spp, out, rgb, lum):
            plain = (np.arange(len(lum)) & 1) == 1
            meter.add_samples(band.start + np.arange(len(lum)) // pass_spp, lum, plain)
            vertices[0] += int(out.path_vertices[~plain].sum())
            vertices[1] += int(out.path_vertices[plain].sum())

        lane_pixel = None
        if so_far:
            lane_pixel = region_mean_luminance(lum_sum / so_far, pixel_region, regions)[pixel_region].astype(np.float32)
        frame_guide._trace_frame(renderer, world, world.arrays, ("gain-by-iteration", seed, index), iteration_spp,
                                 lane_pixel, renderer.new_pixel_sums(0, 0, w, h), lum_sum,
                                 per_band if index else None, alternate_directions=index > 0)
        records, so_far = so_far, so_far + iteration_spp
        if index:
            gain = meter.gain(lum_sum / so_far)
            cost = frame_guide.direction_cost(vertices, guiding.guided_vertex_cost)
            row.append(f"{records} spp of records: gain {gain:.2f} cost {cost:.2f} efficiency {gain / cost:.2f}")
        world.build()
    return row


def main() -> None:
    if len(sys.argv) < 4:
        sys.exit(__doc__)
    spp, seeds = int(sys.argv[1]), int(sys.argv[2])
    for item in sys.argv[3:]:
        scene, resolution, params = parse_scene_item(item)
        method = standard_method("relay", base_spec(resolution, None))
        renderer = open_renderer(scene, method.spec, params, "llvm_ad_rgb", 0)
        for seed in range(seeds):
            print(f"{scene} {resolution[0]}x{resolution[1]} seed {seed}: " + " | ".join(curve(renderer, seed, spp)), flush=True)


if __name__ == "__main__":
    main()

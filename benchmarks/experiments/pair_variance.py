"""Variance per sample of whole frames, method against method, from pairs of seeds (no reference).

    .venv/bin/python benchmarks/experiments/pair_variance.py 128 4 ../shared/scenes/veach-ajar/scene.xml:160x90 \\
        path relay 'unused:{"world_alpha":0.0,"world_rr":0.0}'

Each method (a standard one, or NAME:JSON of GuidingSpec fields over the default preset) renders
2 x PAIRS frames at SPP through the benchmarks' render_frame (learning pass included). A pair's
half squared difference estimates a pixel's variance; divided by (m^2 + 0.01), m the mean of every
frame of every method, and averaged over pixels and pairs, times SPP, it is the relative variance
per sample. Printed against the first method: the gain per sample and at equal time (with the
median frame time). Heavy-tailed scenes need many pairs: the ratio moves 15-20% with 3.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from bench.args import parse_scene_item
from bench.frames import base_spec, method_over_relay, open_renderer, render_frame


def main() -> None:
    if len(sys.argv) < 5:
        sys.exit(__doc__)
    spp, pairs = int(sys.argv[1]), int(sys.argv[2])
    scene, resolution, params = parse_scene_item(sys.argv[3])
    base = base_spec(resolution, None)
    frames = {}
    for text in sys.argv[4:]:
        method = method_over_relay(text, base)
        renderer = open_renderer(scene, method.spec, params, "llvm_ad_rgb", 0)
        render_frame(renderer, 8, ("warm-up",))
        images, times = [], []
        for seed in range(2 * pairs):
            start = time.perf_counter()
            images.append(np.asarray(render_frame(renderer, spp, ("pair-variance", seed)).rgb, np.float64))
            times.append(time.perf_counter() - start)
        frames[method.name] = (images, float(np.median(times)))
    mean = np.mean([image for images, _ in frames.values() for image in images], axis=0)
    weight = 1.0 / (mean ** 2 + 0.01)
    print(f"{scene} {resolution[0]}x{resolution[1]}, {spp} spp, {pairs} pairs")
    first = None
    for name, (images, seconds) in frames.items():
        variance = spp * np.mean([np.mean((images[2 * k] - images[2 * k + 1]) ** 2 / 2 * weight) for k in range(pairs)])
        first = first or (variance, seconds)
        print(f"  {name:<12} variance per sample {variance:.4g}, frame {seconds:.2f} s: gain per sample "
              f"{first[0] / variance:.2f}, at equal time {first[0] * first[1] / (variance * seconds):.2f}")


if __name__ == "__main__":
    main()

"""Equal-time efficiency from the frames' own variance channel, no reference needed.

    .venv/bin/python benchmarks/experiments/variance_per_time.py ../shared/scenes/staircase2/scene.xml 320x180 128 2 \\
        path relay 'norr:{"world_rr":0}' path relay

For each method (``bench quality`` names, or ``NAME:JSON`` GuidingSpec fields over the default
relay preset): the frame's relative variance (the variance channel over luminance^2 + 0.01,
averaged over pixels; the variance of each pixel's estimate), the median wall time of SEEDS
seeded frames (after two warm frames), and the efficiency 1 / (variance x time) against the
last ``path`` above it. Repeat a method later in the list to see the timing noise.

Only where the sample variance is a fair estimate of the variance: on scenes whose error is
rare, bright paths (veach-ajar's door gap, veach-mis's caustics) it misses what the samples did
not find and reads guided and unguided frames alike (veach-ajar: 1.09 here, 2.0 against a
reference); use ``bench quality`` there.
"""

from __future__ import annotations

import sys
import time

import numpy as np


from bench.frames import base_spec, method_over_relay, open_renderer, render_frame  # noqa: E402
from worker.engine.accumulate import LUMINANCE  # noqa: E402


def main() -> None:
    if len(sys.argv) < 6:
        sys.exit(__doc__)
    scene, res = sys.argv[1], tuple(int(v) for v in sys.argv[2].split("x"))
    spp, seeds = int(sys.argv[3]), int(sys.argv[4])
    base = base_spec(res, None)
    path_efficiency = None
    for text in sys.argv[5:]:
        method = method_over_relay(text, base)
        renderer = open_renderer(scene, method.spec, {}, "llvm_ad_rgb", 0)
        render_frame(renderer, 4, ("warm", 0))
        render_frame(renderer, spp, ("warm", 1))
        variances, times = [], []
        for seed in range(seeds):
            start = time.perf_counter()
            frame = render_frame(renderer, spp, ("variance-per-time", seed))
            times.append(time.perf_counter() - start)
            lum = frame.rgb @ np.array(LUMINANCE)
            variances.append(float(np.mean(frame.variance / (lum ** 2 + 0.01))))
        efficiency = 1.0 / (np.mean(variances) * np.median(times))
        if method.name == "path":
            path_efficiency = efficiency
        ratio = efficiency / path_efficiency if path_efficiency else float("nan")
        print(f"{method.name:10s} relative variance {np.mean(variances):.6f} "
              f"({min(variances):.6f}-{max(variances):.6f})  time {np.median(times):6.2f} s "
              f"({min(times):.2f}-{max(times):.2f})  efficiency vs path {ratio:.2f}  "
              f"renders as {frame.timings.get('renders_as', '-')}", flush=True)


if __name__ == "__main__":
    main()

"""Does a frame of many spp need a quarter of them learning? The default preset at SPP with each
``world_learn_fraction`` F (the frame's learning pass: F x SPP samples per pixel), SEEDS seeds each.

    .venv/bin/python benchmarks/experiments/learn_share.py SCENE WxH SPP SEEDS F1,F2,... [KEY=VALUE ...]

    e.g. .venv/bin/python benchmarks/experiments/learn_share.py scenes/door-gap/scene.xml 160x90 1024 4 0.25,0.125 frame=5

Error without a reference: every method here is unbiased, so a pixel's variance over the seeds is
its MSE; the error is the mean over pixels of that variance over (mean^2 + 0.01), as relMSE. Time:
the median wall time of a frame (learning included). Prints each fraction's error, time and
efficiency 1 / (error x time).
"""

from __future__ import annotations

import statistics
import sys

import numpy as np


from bench.frames import base_spec, open_renderer, render_frame  # noqa: E402
from bench.args import parse_params  # noqa: E402
from services.render_spec import GuidingSpec  # noqa: E402


def main() -> None:
    if len(sys.argv) < 6:
        sys.exit(__doc__)
    scene, res = sys.argv[1], tuple(int(v) for v in sys.argv[2].split("x"))
    spp, seeds = int(sys.argv[3]), int(sys.argv[4])
    fractions = [float(v) for v in sys.argv[5].split(",")]
    params = parse_params(sys.argv[6:])
    for fraction in fractions:
        spec = base_spec(res, None).model_copy(update={"guiding": GuidingSpec(world_learn_fraction=fraction)})
        renderer = open_renderer(scene, spec, params, "llvm_ad_rgb", 0)
        render_frame(renderer, 64, ("warm", 0))  # compiles the kernels
        frames, times = [], []
        for seed in range(seeds):
            frame = render_frame(renderer, spp, ("learn-share", seed))
            frames.append(frame.rgb)
            times.append(frame.wall_s)
        stack = np.stack(frames)
        mean = stack.mean(axis=0)
        error = float((stack.var(axis=0, ddof=1) / (mean ** 2 + 0.01)).mean())
        t = statistics.median(times)
        print(f"fraction {fraction}: learning {round(fraction * spp)} spp, error {error:.5f}, {t:.2f} s, "
              f"efficiency 1/(error x s) {1 / (error * t):.2f}", flush=True)


if __name__ == "__main__":
    main()

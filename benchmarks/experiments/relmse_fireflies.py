"""How much of each method's relMSE is fireflies: equal spp, many seeds, against a reference.

    .venv/bin/python benchmarks/experiments/relmse_fireflies.py ../shared/scenes/veach-mis/scene.xml 160x90 512 8 \\
        path relay 'lights:{"light_min_gain":0}' 'same_kernel:{"light_min_gain":0,"light_mix":1.0}' farm

On a scene whose error is a few rare, huge samples (a caustic that no method here samples
well), three seeds of an equal-time benchmark say little: the ratio follows how many of those
samples each seed happened to draw. This renders every method at the same spp with ``SEEDS``
seed keys ("fireflies", 0..SEEDS-1) and splits its error: the pixel-seed pairs whose relative
squared error exceeds 1 ("events": one sample brought many times the pixel's value), their
share of the relMSE, and the relMSE of the rest. Methods whose events are as many and whose
rest is lower are better per sample; equal time then divides by the time column. The
reference is the cached ``bench quality`` one (``PSSFARM_DATA_DIR``, 2048 spp), rendered when
missing. Methods as ``bench quality`` names them, or ``NAME:JSON`` GuidingSpec fields over the
default (relay) preset.
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np


from bench.frames import base_spec, method_over_relay, open_renderer, render_frame  # noqa: E402
from bench.metrics import EPSILON, mape  # noqa: E402
from bench.reference import get_reference  # noqa: E402

EVENT = 1.0  # relative squared error of one pixel in one seed's frame that counts as a firefly


def main() -> None:
    if len(sys.argv) < 6:
        sys.exit(__doc__)
    scene, res = sys.argv[1], tuple(int(v) for v in sys.argv[2].split("x"))
    spp, seeds = int(sys.argv[3]), int(sys.argv[4])
    data_dir = os.environ.get("PSSFARM_DATA_DIR", "/tmp/benchdata")
    ref = get_reference(scene, spp=2048, resolution=res, params={}, max_depth=None, data_dir=data_dir).rgb
    ref = ref.astype(np.float64)
    base = base_spec(res, None)
    print(f"{'method':12s} {'time s':>7s} {'relMSE mean':>11s} {'median':>8s} {'events':>6s} {'share':>5s} "
          f"{'rest':>8s} {'MAPE':>7s}  renders as")
    for text in sys.argv[5:]:
        method = method_over_relay(text, base)
        renderer = open_renderer(scene, method.spec, {}, "llvm_ad_rgb", 0)
        render_frame(renderer, 4, ("warm", 0))
        errors, times, mapes = [], [], []
        for seed in range(seeds):
            start = time.perf_counter()
            frame = render_frame(renderer, spp, ("fireflies", seed))
            times.append(time.perf_counter() - start)
            errors.append(np.mean((frame.rgb - ref) ** 2 / (ref ** 2 + EPSILON), axis=-1))
            mapes.append(mape(frame.rgb, ref))
        err = np.stack(errors)                       # seeds x H x W
        per_seed = err.mean(axis=(1, 2))
        events = err > EVENT
        rest = np.where(events, 0.0, err).mean()
        share = 1.0 - rest / err.mean()
        print(f"{method.name:12s} {np.median(times):7.2f} {per_seed.mean():11.5f} {np.median(per_seed):8.5f} "
              f"{int(events.sum()):6d} {share:5.2f} {rest:8.5f} {np.mean(mapes):7.4f}  "
              f"{frame.timings.get('renders_as', '-')}", flush=True)


if __name__ == "__main__":
    main()

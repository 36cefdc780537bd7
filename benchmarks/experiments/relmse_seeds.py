"""relMSE, its firefly-robust twin (the worst 0.1% of pixels dropped) and MAPE of whole frames at
one spp, per seed, for a few methods against a reference EXR.

    .venv/bin/python benchmarks/experiments/relmse_seeds.py ../shared/scenes/veach-mis/scene.xml 160x90 1024 \\
        /tmp/benchdata/references/<key>.exr path relay 'mix1:{"light_mix":1.0}' farm

Equal spp, not equal time: what each method's samples are worth, seed by seed (and the median
wall time of its frames, a warm frame rendered first), with seed keys
("seeds", 0..2) that the equal-time benchmark does not use (a second opinion on a firefly
scene, where three seeds decide little). Methods as ``bench quality`` names them, or
``NAME:JSON`` GuidingSpec fields over the default (relay) preset (``bench quality --variant``
starts from the paper's method instead; before 2026-12-16 this script did too). Arguments
KEY=VALUE (no braces) are scene parameters (frame=5 for scenes/door-gap); SEEDS=N in the
environment sets the number of seeds (3); with 10 or more the mean relMSE (the expected error,
fireflies and all) is printed too, with a bootstrap interval.
"""

from __future__ import annotations

import os
import sys

import numpy as np


from bench.frames import base_spec, method_over_relay, open_renderer, render_frame  # noqa: E402
from bench.metrics import mape, relmse, relmse_trimmed  # noqa: E402
from bench.args import parse_params  # noqa: E402
from services.imageio import read_exr  # noqa: E402

SEEDS = int(os.environ.get("SEEDS", "3"))


def main() -> None:
    if len(sys.argv) < 6:
        sys.exit(__doc__)
    scene, res, spp, reference = sys.argv[1], tuple(int(v) for v in sys.argv[2].split("x")), int(sys.argv[3]), sys.argv[4]
    channels, _ = read_exr(reference)
    ref = np.stack([channels["R"], channels["G"], channels["B"]], axis=-1)
    base = base_spec(res, None)
    # A scene parameter is KEY=VALUE; a method a name or NAME:JSON (whose JSON has braces).
    is_param = [("=" in a and "{" not in a) for a in sys.argv[5:]]
    params = parse_params([a for a, p in zip(sys.argv[5:], is_param) if p])
    for text in [a for a, p in zip(sys.argv[5:], is_param) if not p]:
        method = method_over_relay(text, base)
        renderer = open_renderer(scene, method.spec, params, "llvm_ad_rgb", 0)
        render_frame(renderer, spp, ("warm", 0))  # compiles, outside the timings
        frames = [render_frame(renderer, spp, ("seeds", seed)) for seed in range(SEEDS)]
        errors = np.array([relmse(f.rgb, ref) for f in frames])
        print(f"{method.name:10s} relMSE " + " ".join(f"{e:.5f}" for e in errors)
              + "  trimmed " + " ".join(f"{relmse_trimmed(f.rgb, ref):.5f}" for f in frames)
              + "  MAPE " + " ".join(f"{mape(f.rgb, ref):.4f}" for f in frames)
              + f"  wall s (median) {np.median([f.wall_s for f in frames]):.2f}", flush=True)
        if SEEDS >= 10:  # the expected error, fireflies and all, with a bootstrap interval of its mean
            rng = np.random.default_rng(0)
            means = [rng.choice(errors, len(errors)).mean() for _ in range(2000)]
            print(f"{'':10s} mean relMSE {errors.mean():.5f} (bootstrap 90%: {np.percentile(means, 5):.5f}-"
                  f"{np.percentile(means, 95):.5f}), median {np.median(errors):.5f}", flush=True)


if __name__ == "__main__":
    main()

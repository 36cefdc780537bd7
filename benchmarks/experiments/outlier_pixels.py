"""Firefly pixels per method: how many pixels stand far above the median frame, and their share of the error.

    .venv/bin/python benchmarks/experiments/outlier_pixels.py 256 6 ../shared/scenes/veach-bidir/scene.xml:128x128 \\
        path relay 'notrees:{"guide_prob":0.0}' 'alpha0:{"world_alpha":0.0}' 'rr0:{"world_rr":0.0}'

Each method (standard, or NAME:JSON over the default preset) renders SEEDS frames at SPP. The
reference is the per-pixel median luminance of every frame of every method (robust to the very
outliers counted); an outlier is a pixel more than 3 x (median + 0.1 x the frame's mean) above it,
as ``tests/worker/test_fireflies.py`` counts them against a reference. Printed per method: the
outlier count over its frames, and their share of the frames' absolute error (how much of the
error the fireflies carry).
"""

from __future__ import annotations

import sys

import numpy as np

from bench.args import parse_scene_item
from bench.frames import base_spec, method_over_relay, open_renderer, render_frame
from worker.engine.accumulate import LUMINANCE

FACTOR, FLOOR = 3.0, 0.1


def main() -> None:
    if len(sys.argv) < 5:
        sys.exit(__doc__)
    spp, seeds = int(sys.argv[1]), int(sys.argv[2])
    scene, resolution, params = parse_scene_item(sys.argv[3])
    base = base_spec(resolution, None)
    frames = {}
    for text in sys.argv[4:]:
        method = method_over_relay(text, base)
        renderer = open_renderer(scene, method.spec, params, "llvm_ad_rgb", 0)
        frames[method.name] = [np.asarray(render_frame(renderer, spp, ("outliers", s)).rgb) @ LUMINANCE
                               for s in range(seeds)]
    median = np.median(np.stack([lum for lums in frames.values() for lum in lums]), axis=0)
    bound = FACTOR * (median + FLOOR * median.mean())
    for name, lums in frames.items():
        count = sum(int((lum - median > bound).sum()) for lum in lums)
        share = np.mean([np.clip(lum - median, 0, None)[lum - median > bound].sum() / max(np.abs(lum - median).sum(), 1e-12)
                         for lum in lums])
        print(f"{name:<12} outliers {count:>5} over {seeds} frames; their share of the absolute error {share:.2f}")


if __name__ == "__main__":
    main()

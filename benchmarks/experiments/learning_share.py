"""Which learning samples may reach the image: each learning iteration's relative variance per
sample over the tiles' (r), for the default preset's frames.

    .venv/bin/python benchmarks/experiments/learning_share.py ../shared/scenes/staircase2/scene.xml 320x180 128 2 [KEY=VALUE...]

(KEY=VALUE: scene parameters, e.g. frame=5 for scenes/door-gap.)

An unbiased iteration joined to the tiles' samples with count weights lowers a pixel's
variance iff r < 2 + (its samples / the tiles'); ``worker.engine.frame_guide.image_share`` chooses
from these figures. r is a ratio of frame means of (per-sample luminance variance) /
(luminance^2 + 0.01), luminance the frame's; a 1-spp iteration has no sample variance, and its
squared distance from the frame's pixels stands in. Rare-path scenes read low on every
method (the sample variance misses what the samples did not find): compare iterations there,
not methods.
"""

from __future__ import annotations

import sys
import time

import numpy as np


import worker.engine.frame_guide as frame_guide  # noqa: E402
from bench.frames import base_spec, method_over_relay, open_renderer, render_frame  # noqa: E402
from bench.args import parse_params  # noqa: E402
from worker.engine.accumulate import LUMINANCE, PixelSums  # noqa: E402


def main() -> None:
    if len(sys.argv) < 5:
        sys.exit(__doc__)
    scene, res = sys.argv[1], tuple(int(v) for v in sys.argv[2].split("x"))
    spp, seeds = int(sys.argv[3]), int(sys.argv[4])
    params = parse_params(sys.argv[5:])
    renderer = open_renderer(scene, method_over_relay("relay", base_spec(res, None)).spec, params, "llvm_ad_rgb", 0)

    # Each learning iteration's samples as the pass files them (copies: the pass pools the
    # middle ones in place), and what image_share chose.
    captured = {"iterations": []}
    file, choose = frame_guide.LearningSamples.file, frame_guide.image_share

    def spy_file(traced, sums, first, measuring):
        copy = PixelSums(len(sums.lum_sq))
        copy.merge(sums)
        captured["iterations"].append((f"{sums.count} spp", copy, sums))
        file(traced, sums, first, measuring)

    def spy_choose(world, traced, directional_weight):
        share = choose(world, traced, directional_weight)  # (sets, their weight)
        captured["traced"], captured["chosen"] = traced, share[0]
        return share

    frame_guide.LearningSamples.file, frame_guide.image_share = spy_file, spy_choose
    for seed in range(seeds):
        captured["iterations"] = []
        start = time.perf_counter()
        frame = render_frame(renderer, spp, ("learning-share", seed))
        seconds = time.perf_counter() - start
        lum = frame.rgb.reshape(-1, 3) @ LUMINANCE
        norm = lum ** 2 + 0.01
        tiles = float(np.mean(frame.variance.reshape(-1) * frame.spp.reshape(-1) / norm))
        traced = captured["traced"]
        named = captured["iterations"]
        if traced.measured_with_guide is not None:
            guided = traced.measured_with_guide
            named.append((f"the measuring one's lanes with the guide, {guided.count} spp", guided, guided))
        cells = []
        for name, sums, filed in named:
            if sums.count >= 2:
                relvar = float(np.mean(sums.sample_variance() / norm))
            else:
                relvar = float(np.mean(((sums.mean() @ LUMINANCE) - lum) ** 2 / norm))
            used = any(filed is chosen for chosen in captured["chosen"])
            cells.append(f"{name} r {relvar / tiles:.2f}{' (image)' if used else ''}")
        print(f"seed {seed}: renders as {frame.timings.get('renders_as')}, {seconds:.1f} s, tiles' relative "
              f"variance per sample {tiles:.5f}; learning: " + ", ".join(cells), flush=True)


if __name__ == "__main__":
    main()

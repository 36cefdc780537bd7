"""How long a pass must be to measure what the world guide's directions buy (docs/findings.md).

    .venv/bin/python benchmarks/experiments/measuring_length.py ../shared/scenes/veach-ajar/scene.xml 160x90 128 8,32,128

Learns the default preset's frame guide at SPP (the frame's own learning pass), then for each
measuring length M traces three passes of M spp drawn from it: every lane guided, every lane the
plain path tracer (``world_guide_kernel.PLAIN_LANE``), and alternate lanes as the learning pass's
measurement does. Prints the plain passes' relative variance per sample over the guided ones
(pixel-weighted as ``GainMeter`` weighs, 1 / (3x3 mean^2 + 0.01)), the same for the alternate
halves, and ``GainMeter``'s own reading of the alternate pass. A short pass under-reads the gain
where the plain half's variance is rare paths.
"""

from __future__ import annotations

import sys

import numpy as np

from bench.args import parse_resolution
from bench.frames import base_spec, open_renderer, standard_method
from worker.engine.accumulate import LUMINANCE
from worker.engine.adaptive import region_mean_luminance
from worker.engine.frame_guide import learn_frame_guide
from worker.engine.guiding.gain_meter import RELATIVE_EPSILON, GainMeter
from worker.engine.integrators.world_guide_kernel import PLAIN_LANE
from worker.engine.sample_layout import derive_seed, pixel_regions


def trace(renderer, world, lane_pixel, mode: str, spp: int, seed: int) -> np.ndarray:
    """(pixels, spp) luminance of one pass, row by row; ``mode`` guided, plain or alternate."""
    w, h = renderer.width, renderer.height
    lum = np.zeros((w * h, spp))
    lanes = np.arange(w * spp)
    alpha = {"guided": np.ones(len(lanes)), "plain": np.full(len(lanes), PLAIN_LANE),
             "alternate": np.where((lanes & 1) == 1, PLAIN_LANE, 1.0)}[mode].astype(np.float32)
    for y in range(h):
        out = renderer.tracer.trace(0, y, w, 1, spp, derive_seed("measuring-length", mode, seed, y) & 0xFFFFFFFF,
                                    world=world.arrays, lane_pixel=np.repeat(lane_pixel[y * w:(y + 1) * w], spp),
                                    lane_alpha=alpha)
        rgb = np.where(np.isfinite(out.rgb).all(axis=1, keepdims=True), out.rgb, 0.0)
        lum[y * w:(y + 1) * w] = (rgb @ LUMINANCE).reshape(w, spp)
    return lum


def main() -> None:
    if len(sys.argv) != 5:
        sys.exit(__doc__)
    scene, (w, h), spp = sys.argv[1], parse_resolution(sys.argv[2]), int(sys.argv[3])
    renderer = open_renderer(scene, standard_method("relay", base_spec((w, h), None)).spec, {}, "llvm_ad_rgb", 0)
    frame = learn_frame_guide(renderer, ("measuring-length", 0), spp)
    pixel_region, regions = pixel_regions(w, h, renderer.spec.guiding.region_size)
    lane_pixel = region_mean_luminance(frame.learning_image.mean @ LUMINANCE, pixel_region, regions)[pixel_region]
    lane_pixel = lane_pixel.astype(np.float32)
    for length in (int(v) for v in sys.argv[4].split(",")):
        guided, plain, alternate = (trace(renderer, frame.world, lane_pixel, mode, length, seed)
                                    for seed, mode in enumerate(("guided", "plain", "alternate")))
        mean = (guided.mean(1) + plain.mean(1) + alternate.mean(1)) / 3
        padded = np.pad(mean.reshape(h, w), 1, mode="edge")
        smooth = sum(padded[dy:dy + h, dx:dx + w] for dy in range(3) for dx in range(3)).ravel() / 9
        weight = 1 / (smooth ** 2 + RELATIVE_EPSILON)

        def relvar(lum):
            return float(np.mean(((lum - mean[:, None]) ** 2).mean(1) * weight))

        meter = GainMeter(w, h)
        lanes = np.arange(w * h * length)
        meter.add_samples(lanes // length, alternate.ravel(), (lanes & 1) == 1)
        print(f"{length:>5} spp each: whole passes plain/guided {relvar(plain) / relvar(guided):.2f}, alternate "
              f"lanes {relvar(alternate[:, 1::2]) / relvar(alternate[:, 0::2]):.2f}, GainMeter {meter.gain(mean):.2f}",
              flush=True)


if __name__ == "__main__":
    main()

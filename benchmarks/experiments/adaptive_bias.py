"""How much bias adaptive sampling leaves (issue #13: "what bias remains and its size, measured").

    .venv/bin/python benchmarks/experiments/adaptive_bias.py [SCENE] [RES] [THRESHOLD] [SEEDS] [SPP] [KEY=VALUE ...]

    e.g. .venv/bin/python benchmarks/experiments/adaptive_bias.py scenes/door-gap/scene.xml 64x36 0.12 32 512 frame=6

Its number of samples is a stopping time (worker/engine/adaptive_sampling.py), so a pixel's mean is
not exactly unbiased: a region whose first samples missed a rare bright path looks smooth and
stops. This renders SEEDS frames of the default preset with ``noise_threshold`` THRESHOLD (spp
SPP as the cap, min_spp SPP / 16), the same number of frames at a fixed SPP (the unbiased
control: the same statistic must read no bias there), and Mitsuba's ``path`` at 16 x SPP as the
reference, and reports, per 8x8-pixel block of luminance and for the whole frame:

* the relative bias: (mean over the seeds - reference) / reference, with its standard error
  (from the seeds' spread and the reference's own variance);
* one frame's relative noise in the same block (its standard deviation over the seeds), the
  scale the bias is to be judged against;
* the largest |z| over the blocks, against what SEEDS-seed means of an unbiased method give.
"""

from __future__ import annotations

import sys

import numpy as np


from bench.frames import base_spec, open_renderer, render_frame  # noqa: E402
from bench.args import parse_params  # noqa: E402
from services.render_spec import GuidingSpec  # noqa: E402
from worker.engine.accumulate import LUMINANCE  # noqa: E402

BLOCK = 8


def blocks(image: np.ndarray) -> np.ndarray:
    """Block means of a (H, W) image, (H // BLOCK, W // BLOCK) (ragged edges dropped)."""
    h, w = (image.shape[0] // BLOCK) * BLOCK, (image.shape[1] // BLOCK) * BLOCK
    return image[:h, :w].reshape(h // BLOCK, BLOCK, w // BLOCK, BLOCK).mean(axis=(1, 3))


def seeds_of(renderer, spp: int, count: int, label: str) -> tuple[np.ndarray, float]:
    """(count, H, W) luminance of ``count`` frames of independent seeds, and their mean spp."""
    frames, spps = [], []
    for seed in range(count):
        frame = render_frame(renderer, spp, (label, seed))
        frames.append(frame.rgb @ LUMINANCE)
        spps.append(float(frame.spp.mean()))
    return np.stack(frames), float(np.mean(spps))


def report(name: str, frames_and_spp: tuple[np.ndarray, float], ref_blocks: np.ndarray,
           ref_block_var: np.ndarray) -> None:
    frames, mean_spp = frames_and_spp
    per_seed = np.stack([blocks(f) for f in frames])  # (seeds, by, bx)
    mean, sd = per_seed.mean(axis=0), per_seed.std(axis=0, ddof=1)
    se = np.sqrt(sd ** 2 / len(frames) + ref_block_var)
    z = (mean - ref_blocks) / np.maximum(se, 1e-30)
    lit = ref_blocks > 1e-3 * ref_blocks.max()
    rel_bias = (mean - ref_blocks)[lit] / ref_blocks[lit]
    rel_noise = sd[lit] / ref_blocks[lit]
    whole = per_seed.mean(axis=(1, 2))
    whole_ref = ref_blocks.mean()
    whole_se = np.sqrt(whole.var(ddof=1) / len(frames) + ref_block_var.sum() / ref_blocks.size ** 2)
    print(f"{name:10s} frame ({mean_spp:.0f} spp per pixel on average): bias {100 * (whole.mean() - whole_ref) / whole_ref:+.3f}% "
          f"(standard error {100 * whole_se / whole_ref:.3f}%); one frame's noise {100 * whole.std(ddof=1) / whole_ref:.3f}%")
    print(f"{'':10s} {lit.sum()} blocks: relative bias median {100 * np.median(rel_bias):+.2f}%, "
          f"mean |bias| {100 * np.abs(rel_bias).mean():.2f}%; one frame's noise median {100 * np.median(rel_noise):.2f}%; "
          f"max |z| {np.abs(z[lit]).max():.2f}, |z| > 3: {(np.abs(z[lit]) > 3).sum()}", flush=True)


def main() -> None:
    args = sys.argv[1:]
    scene = args[0] if args else "scenes/door-gap/scene.xml"
    res = tuple(int(v) for v in (args[1] if len(args) > 1 else "64x36").split("x"))
    threshold = float(args[2]) if len(args) > 2 else 0.12
    seeds = int(args[3]) if len(args) > 3 else 32
    spp = int(args[4]) if len(args) > 4 else 512
    params = parse_params(args[5:]) or ({"frame": "6"} if "door-gap" in scene else {})
    base = base_spec(res, None, tile_size=32).model_copy(update={"guiding": GuidingSpec()})
    native = base.model_copy(update={"integrator": "path", "guiding": GuidingSpec(enabled=False)})
    print(f"{scene} {res[0]}x{res[1]} {params}: {seeds} seeds; threshold {threshold}, cap {spp} spp; "
          f"reference: path at {16 * spp} spp", flush=True)
    reference = render_frame(open_renderer(scene, native, params, "llvm_ad_rgb", 0), 16 * spp, ("bias-ref", 0))
    ref_lum = reference.rgb @ LUMINANCE
    # A block mean's variance: its pixels' variances of the mean (luminance: the channels' weights
    # squared, the channels taken as independent, an upper bound for positively correlated ones).
    pixel_var = reference.variance @ (LUMINANCE ** 2) if reference.variance.ndim == 3 else reference.variance
    ref_blocks, ref_block_var = blocks(ref_lum), blocks(pixel_var) / BLOCK ** 2
    adaptive = base.model_copy(update={"noise_threshold": threshold, "min_spp": max(16, spp // 16)})
    renderer = open_renderer(scene, adaptive, params, "llvm_ad_rgb", 0)
    render_frame(renderer, spp, ("warm", 0))
    report("adaptive", seeds_of(renderer, spp, seeds, "bias-adaptive"), ref_blocks, ref_block_var)
    fixed = open_renderer(scene, base, params, "llvm_ad_rgb", 0)
    report("fixed", seeds_of(fixed, spp, seeds, "bias-fixed"), ref_blocks, ref_block_var)


if __name__ == "__main__":
    main()

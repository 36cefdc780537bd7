"""What the denoised layer buys, and what Open Image Denoise costs (issue #12)

    .venv/bin/python benchmarks/experiments/denoise_gain.py ../shared/scenes/veach-ajar/scene.xml 160x90 64 REF.exr [KEY=VALUE ...]

Renders SEEDS (environment, default 3) frames of SCENE at RES and SPP with the default preset and
``denoise`` (the albedo and normal AOVs at their default spp), through the farm's tiles and
compositor code, and prints per seed the relMSE against REF.exr (``pssfarm bench reference``) of
the noisy beauty and of the denoised layer, and how long the AOV pass and OIDN took; then OIDN's
time per megapixel on a 1920x1080 frame (the rendered frame's channels tiled up to that size: its
time depends on the pixel count, not on what they show).
"""

from __future__ import annotations

import os
import statistics
import sys
import time

import numpy as np


from bench.args import parse_params, parse_resolution  # noqa: E402
from bench.metrics import relmse  # noqa: E402
from compositor.assembly import assemble_frame  # noqa: E402
from compositor.denoise import denoise  # noqa: E402
from services.imageio import read_exr  # noqa: E402
from services.render_spec import RenderSpec, split_tiles  # noqa: E402

SEEDS = int(os.environ.get("SEEDS", "3"))


def main() -> None:
    if len(sys.argv) < 5:
        sys.exit(__doc__)
    scene, resolution, spp, reference_path = sys.argv[1], parse_resolution(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
    params = parse_params(sys.argv[5:])
    reference = read_exr(reference_path)[0]["RGB"].astype(np.float64)
    from worker.engine.tile_runner import FrameRenderer

    renderer = FrameRenderer(scene, RenderSpec(spp=spp, resolution=resolution, denoise=True), params)
    errors: dict[str, list[float]] = {"noisy": [], "denoised": []}
    frame = None
    for seed in range(SEEDS):
        start = time.perf_counter()
        results = [renderer.render_tile(t, ("denoise", seed)) for t in split_tiles(renderer.width, renderer.height, 64)]
        frame = assemble_frame(renderer.width, renderer.height, results)
        render_s = time.perf_counter() - start
        denoised, oidn_s = denoise(frame[0], frame.aovs)
        aov_s = sum(r.timings["aov_s"] for r in results)
        errors["noisy"].append(relmse(frame[0], reference))
        errors["denoised"].append(relmse(denoised, reference))
        print(f"seed {seed}: relMSE noisy {errors['noisy'][-1]:.5f}  denoised {errors['denoised'][-1]:.5f}  "
              f"(frame {render_s:.1f} s, of which AOV pass {aov_s:.2f} s; OIDN {oidn_s:.3f} s)", flush=True)
    medians = {k: statistics.median(v) for k, v in errors.items()}
    print(f"median relMSE: noisy {medians['noisy']:.5f}, denoised {medians['denoised']:.5f}, "
          f"denoised / noisy {medians['denoised'] / medians['noisy']:.3f}")
    # OIDN's time per megapixel at 1920x1080, the frame's channels tiled up (median of 3 runs, after a warm-up).
    reps = (-(-1080 // renderer.height), -(-1920 // renderer.width))
    big_rgb = np.tile(frame[0], (*reps, 1))[:1080, :1920]
    big_aovs = {k: np.tile(v, reps)[:1080, :1920] for k, v in frame.aovs.items()}
    times = [denoise(big_rgb, big_aovs)[1] for _ in range(4)][1:]
    per_mp = statistics.median(times) / (1920 * 1080 / 1e6)
    print(f"OIDN 1920x1080: {statistics.median(times):.2f} s ({per_mp:.2f} s per megapixel, {os.cpu_count()} cores)")


if __name__ == "__main__":
    main()

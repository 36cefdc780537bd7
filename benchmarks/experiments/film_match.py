"""Does a farm frame have the error of Mitsuba's own frame of the same spp? (issue #12)

    .venv/bin/python benchmarks/experiments/film_match.py ../shared/scenes/cornell-box/scene.xml 64 16384 resx=128 resy=128

Renders a reference with ``mi.render`` (the scene's own film: its size from the KEY=VALUE scene
parameters, its reconstruction filter), then SEEDS (environment, default 3) frames at SPP each
of ``mi.render`` and of the farm's Mitsuba ``path`` through its tiles (``pssfarm render
--integrator path``: bench.frames.render_frame), and prints each frame's relMSE against
the reference and the ratio of the medians (farm / Mitsuba): 1 when the farm weighs samples as
Mitsuba's film does; a box filter on a scene that asks for another misses by the filter's bias.
"""

from __future__ import annotations

import os
import statistics
import sys
import time

import numpy as np


from bench.frames import base_spec, open_renderer, render_frame, standard_method  # noqa: E402
from bench.metrics import relmse  # noqa: E402
from bench.args import parse_params  # noqa: E402

SEEDS = int(os.environ.get("SEEDS", "3"))


def main() -> None:
    if len(sys.argv) < 4:
        sys.exit(__doc__)
    scene_path, spp, ref_spp = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    params = parse_params(sys.argv[4:])
    from worker.engine.mitsuba_env import init_mitsuba
    mi = init_mitsuba("llvm_ad_rgb", 0)
    scene = mi.load_file(scene_path, optimize=False, **params)
    start = time.perf_counter()
    reference = np.array(mi.render(scene, spp=ref_spp, seed=1 << 20))[..., :3].astype(np.float64)
    height, width = reference.shape[:2]
    print(f"reference {width}x{height} {ref_spp} spp ({scene.sensors()[0].film().rfilter()}): "
          f"{time.perf_counter() - start:.1f} s", flush=True)
    renderer = open_renderer(scene_path, standard_method("path", base_spec(None, None)).spec, params,
                             "llvm_ad_rgb", 0)
    errors: dict[str, list[float]] = {"mi.render": [], "farm path": []}
    for seed in range(SEEDS):
        mitsuba = np.array(mi.render(scene, spp=spp, seed=seed))[..., :3]
        farm = render_frame(renderer, spp, ("film-match", seed)).rgb
        errors["mi.render"].append(relmse(mitsuba, reference))
        errors["farm path"].append(relmse(farm, reference))
        print(f"seed {seed}: mi.render {errors['mi.render'][-1]:.5f}  farm {errors['farm path'][-1]:.5f}", flush=True)
    medians = {name: statistics.median(values) for name, values in errors.items()}
    print(f"median relMSE: mi.render {medians['mi.render']:.5f}, farm {medians['farm path']:.5f}, "
          f"farm / mi.render {medians['farm path'] / medians['mi.render']:.3f}")


if __name__ == "__main__":
    main()

"""Equal-spp relMSE of guiding configurations on one scene, against a cached native reference.

    .venv/bin/python benchmarks/experiments/levers.py SCENE WxH SPP REF_SPP '{"frame": "5"}' \
        '{"unguided": {"enabled": false}, "paper": {}, "1b-all": {"guided_bounces": 1, "combine": "all"}}'

Each configuration is a JSON object of GuidingSpec fields (plus "integrator"), on top of the
paper's method (add "preset": "farm" for the farm's default). Two frames with
different seeds per configuration; prints mean relMSE +- std, wall time, tree time and the
zero-radiance ratio per iteration averaged over the guiding regions. The reference (native
`path` through the same tile runner) is cached in /tmp.
"""

import json
import sys
import time
from pathlib import Path

import numpy as np


from services.render_spec import GuidingSpec, RenderSpec, split_tiles  # noqa: E402
from worker.engine.tile_runner import FrameRenderer  # noqa: E402


def frame(renderer, key):
    img = np.zeros((renderer.height, renderer.width, 3))
    ratios, tree_s = [], 0.0
    for tile in split_tiles(renderer.width, renderer.height, 64):
        result = renderer.render_tile(tile, key)
        img[tile.y0:tile.y0 + tile.height, tile.x0:tile.x0 + tile.width] = result.rgb
        ratios += [reg["zero_radiance_ratio_per_iteration"] for reg in result.regions]
        tree_s += result.timings["tree_s"]
    return img, ratios, tree_s


def main():
    scene, res, spp, ref_spp = sys.argv[1], tuple(int(x) for x in sys.argv[2].split("x")), int(sys.argv[3]), int(sys.argv[4])
    params, configs = json.loads(sys.argv[5]), json.loads(sys.argv[6])
    cache = Path(f"/tmp/pssfarm_ref_{Path(scene).parent.name}_{res[0]}x{res[1]}_{ref_spp}_{sorted(params.items())}.npy")
    if cache.exists():
        ref = np.load(cache)
    else:
        t = time.time()
        ref, _, _ = frame(FrameRenderer(scene, RenderSpec(spp=ref_spp, resolution=res, integrator="path"), params),
                          ("ref", 0))
        np.save(cache, ref)
        print(f"reference {time.time() - t:.1f} s", flush=True)
    for name, cfg in configs.items():
        integrator = cfg.pop("integrator", "pss_guided")
        spec = RenderSpec(spp=spp, resolution=res, integrator=integrator, guiding=GuidingSpec(**{"preset": "paper", **cfg}))
        renderer = FrameRenderer(scene, spec, params)
        errors, t, tree = [], time.time(), 0.0
        for seed in range(2):
            img, ratios, tree_s = frame(renderer, ("s", seed))
            errors.append(np.mean((img - ref) ** 2 / (ref ** 2 + 0.01)))
            tree += tree_s
        zr = np.array(ratios).mean(axis=0).round(4) if ratios and ratios[0][0] is not None else None
        print(f"{name:16s} relmse {np.mean(errors):.5f} +- {np.std(errors):.5f}  {time.time() - t:.1f}s "
              f"tree {tree:.1f}s  zero-radiance per iteration {zr}", flush=True)


if __name__ == "__main__":
    main()

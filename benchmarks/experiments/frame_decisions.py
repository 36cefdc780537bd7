"""What the relay preset's learning pass decides per frame (world_auto, worker/engine/frame_guide.py).

    .venv/bin/python benchmarks/experiments/frame_decisions.py 64 ../shared/scenes/cornell-box/scene.xml:128x128 \\
        ../shared/scenes/veach-ajar/scene.xml:160x90 scenes/door-gap/scene.xml:320x180:frame=5

Each argument after the spp is SCENE:WIDTHxHEIGHT[:KEY=VALUE,...] (scene parameters). For each
scene and seeds 0-2 it prints the zero-radiance ratio of the learning pass's first (unguided,
1-spp) iteration, what the frame renders as (the relay where the ratio is at least
world_zero_ratio, Mitsuba's path below trees_zero_ratio, else the farm preset; a frame of
several emitters below world_zero_ratio: the light guide alone where its measured gain reaches
light_min_gain), that gain, where the frame learnt directions their measured gain and cost
(``direction_gain``, ``direction_cost``: kept iff gain >= world_min_efficiency x cost), and the
learning time (a frame that keeps the guide learns it all). ``SEEDS=N`` in the environment
sets the number of seeds (3).
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path


from bench.args import parse_scene_item  # noqa: E402
from bench.frames import base_spec, open_renderer, standard_method  # noqa: E402
from worker.engine.frame_guide import learn_frame_guide  # noqa: E402


def main() -> None:
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    spp = int(sys.argv[1])
    for item in sys.argv[2:]:
        scene, resolution, params = parse_scene_item(item)
        method = standard_method("relay", base_spec(resolution, None))
        renderer = open_renderer(scene, method.spec, params, "llvm_ad_rgb", 0)
        for seed in range(int(os.environ.get("SEEDS", "3"))):
            start = time.perf_counter()
            guide = learn_frame_guide(renderer, ("frame-decisions", seed), spp)
            guiding = method.spec.guiding
            renders_as = ("lights (the light guide alone)" if guide.pays and not guide.directions else
                          "relay (keeps the world guide)" if guide.pays else
                          "path" if guide.zero_ratio < guiding.trees_zero_ratio else "farm preset")
            gain = "" if guide.light_gain is None else f", light guide's gain {guide.light_gain:.2f}"
            if guide.direction_gain is not None:
                gain += f", directions' gain {guide.direction_gain:.2f} cost {guide.direction_cost:.2f}"
            print(f"{Path(scene).parent.name:20s} {'x'.join(map(str, resolution)):8s} seed {seed}: zero ratio {guide.zero_ratio:.3f}{gain} -> "
                  f"{renders_as} (learning {time.perf_counter() - start:.2f} s)", flush=True)


if __name__ == "__main__":
    main()

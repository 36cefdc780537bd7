"""Where a frame's time goes, per method: warm frames through the benchmarks' own render_frame.

    .venv/bin/python benchmarks/experiments/frame_timings.py ../shared/scenes/cornell-box/scene.xml 128x128 256 \\
        'path;relay;rr1:{"preset":"relay","world_rr":1}'

Methods are separated by ';': a standard method name (bench.frames.STANDARD_METHODS) or
a ``NAME:JSON`` variant as ``bench quality --variant`` takes. Each method's scene is loaded
once, one frame is rendered to warm it (compiles), then two seeded frames are timed; each line
prints the wall time and the summed tile timings (render_s: kernels, tree_s: PSS trees,
world_guide_s: tile-level world guide, frame_guide_s: the frame's learning pass; for the relay
world_auto's decision), and how many guiding regions drew their render iteration with each
sampler (guided, uniform: the guided kernel; path: Mitsuba's). Extra arguments KEY=VALUE are
scene parameters.
"""

from __future__ import annotations

import sys
from collections import Counter


from bench.frames import base_spec, open_renderer, parse_variant, render_frame, standard_method  # noqa: E402


def main() -> None:
    if len(sys.argv) < 5:
        sys.exit(__doc__)
    scene, res, spp = sys.argv[1], tuple(int(v) for v in sys.argv[2].split("x")), int(sys.argv[3])
    params = dict(kv.split("=", 1) for kv in sys.argv[5:])
    base = base_spec(res, None)
    for name in sys.argv[4].split(";"):
        method = parse_variant(name, base) if ":" in name else standard_method(name, base)
        renderer = open_renderer(scene, method.spec, params, "llvm_ad_rgb", 0)
        render_frame(renderer, spp, ("warm", 0))
        for seed in range(2):
            frame = render_frame(renderer, spp, ("timings", seed))
            parts = {k: (round(v, 2) if isinstance(v, float) else v) for k, v in frame.timings.items() if isinstance(v, (float, bool))}
            samplers = Counter(region["iterations"][-1]["sampler"] for tile in frame.results
                               for region in tile.regions)
            print(f"{method.name:16s} wall {frame.wall_s:6.2f} s  {parts}  render samplers {dict(samplers)}",
                  flush=True)


if __name__ == "__main__":
    main()

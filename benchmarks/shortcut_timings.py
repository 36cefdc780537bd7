"""What the Lambertian shortcut buys (pss_guided's ``lambertian_shortcut``): warm relay frames
with it and without it, interleaved, in one process.

    .venv/bin/python benchmarks/shortcut_timings.py ../shared/scenes/veach-ajar/scene.xml 160x90 256 [ROUNDS] [KEY=VALUE...]

Two renderers of the default preset (the relay), one with the integrator's shortcut off; each
renders one frame to warm (compiles), then ROUNDS (3) rounds render one seeded frame each, the two
in turn. Prints each frame's wall time, its learning pass and kernels, and the median ratio of
the wall times (without / with). KEY=VALUE are scene parameters.
"""

from __future__ import annotations

import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.lib.frames import base_spec, open_renderer, render_frame, standard_method  # noqa: E402


def main() -> None:
    if len(sys.argv) < 4:
        sys.exit(__doc__)
    scene, res, spp = sys.argv[1], tuple(int(v) for v in sys.argv[2].split("x")), int(sys.argv[3])
    rest = sys.argv[4:]
    rounds = int(rest.pop(0)) if rest and "=" not in rest[0] else 3
    params = dict(kv.split("=", 1) for kv in rest)
    method = standard_method("relay", base_spec(res, None))
    renderers = {}
    for shortcut in (True, False):
        renderer = open_renderer(scene, method.spec, params, "llvm_ad_rgb", 0)
        renderer.integrator.lambertian_shortcut = shortcut  # before the first trace records the kernel
        render_frame(renderer, spp, ("warm", 0))
        renderers[shortcut] = renderer
    walls = {True: [], False: []}
    for seed in range(rounds):
        for shortcut, renderer in renderers.items():
            frame = render_frame(renderer, spp, ("shortcut", seed))
            walls[shortcut].append(frame.wall_s)
            t = frame.timings
            print(f"shortcut {'on ' if shortcut else 'off'} seed {seed}: wall {frame.wall_s:6.2f} s  "
                  f"learning {t.get('frame_guide_s', 0):5.2f} s  kernels {t.get('render_s', 0):5.2f} s", flush=True)
    ratios = [off / on for on, off in zip(walls[True], walls[False])]
    print(f"wall time without / with the shortcut: median {statistics.median(ratios):.3f} "
          f"({', '.join(f'{r:.3f}' for r in ratios)})")


if __name__ == "__main__":
    main()

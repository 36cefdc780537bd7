"""What reusing a key frame's world guide buys an animation (GuidingSpec.reuse), frame by frame.

    .venv/bin/python benchmarks/experiments/reuse_gain.py scenes/door-gap/scene.xml 160x90 64 1-24 [SEEDS] [KEY=VALUE ...]

Renders every frame of the range twice per seed, through the benchmarks' own tile runner: with
the default preset (each frame learns its own guide) and with ``reuse`` previous_frame (the
group's first frame learns a longer guide, the others refresh it), as ``pssfarm render`` and the
farm do. Both are unbiased, so a frame's error is its variance over the seeds (no reference
needed): relative variance = mean over pixels of var_seeds / (mean^2 + 0.01), the mean pooled
over both methods' renders. A frame's gain is the time it takes to reach the other's error:
(relvar x seconds) own / (relvar x seconds) reused, the key frame's longer learning counted in
its own time. Prints one line per frame, the median of the reused frames and the whole range's
(total seconds x mean relvar) ratio. Extra KEY=VALUE are GuidingSpec fields of the reuse method
(e.g. reuse_frames=4).
"""

from __future__ import annotations

import statistics
import sys
import time

import numpy as np


from bench.frames import base_spec, open_renderer  # noqa: E402
from compositor.assembly import assemble_frame  # noqa: E402
from services.jobs import parse_frames  # noqa: E402
from services.render_spec import GuidingSpec, reuse_key_frame, reuse_key_frames, split_tiles  # noqa: E402


def render(renderer, frame: int, seed: int, frame_guide_of) -> tuple[np.ndarray, float]:
    """One frame, its guide from ``frame_guide_of(renderer, seed_key)``, timed whole."""
    seed_key = ("reuse-bench", seed, frame)
    start = time.perf_counter()
    guide = frame_guide_of(renderer, seed_key)
    results = [renderer.render_tile(tile, seed_key, frame_guide=guide)
               for tile in split_tiles(renderer.width, renderer.height, renderer.spec.tile_size)]
    rgb = assemble_frame(renderer.width, renderer.height, results)[0]
    return rgb, time.perf_counter() - start


def main() -> None:
    if len(sys.argv) < 5:
        sys.exit(__doc__)
    scene, res, spp = sys.argv[1], tuple(int(v) for v in sys.argv[2].split("x")), int(sys.argv[3])
    frames = parse_frames(sys.argv[4])
    seeds = int(sys.argv[5]) if len(sys.argv) > 5 and "=" not in sys.argv[5] else 3
    overrides = dict(kv.split("=", 1) for kv in sys.argv[5:] if "=" in kv)
    base = base_spec(res, None).model_copy(update={"spp": spp})
    own_spec = base.model_copy(update={"guiding": GuidingSpec()})
    reuse_spec = base.model_copy(update={"guiding": GuidingSpec(reuse="previous_frame", **overrides)})
    group = reuse_spec.guiding.reuse_frames
    print(f"{scene} {res[0]}x{res[1]} {spp} spp, frames {frames[0]}-{frames[-1]}, {seeds} seeds, "
          f"reuse: {reuse_spec.guiding.model_dump(include={'reuse_frames', 'reuse_key', 'reuse_key_learn_fraction', 'reuse_refresh'})}",
          flush=True)

    # Every key frame's guide first, learnt by the key frame's own scene; its learning time is
    # counted in the key frame's time (its group's frames only read it).
    from worker.engine.frame_guide import learn_frame_guide, refresh_frame_guide
    key_guides: dict = {}   # (key frame, seed) -> its guide
    key_learn_s: dict = {}  # ... and the seconds it took
    for key in reuse_key_frames(frames, group, reuse_spec.guiding.reuse_key):
        key_renderer = open_renderer(scene, reuse_spec, {"frame": str(key)}, "llvm_ad_rgb", 0)
        learn_frame_guide(key_renderer, ("warm", key), spp, key_frame=True)  # kernels compiled first
        for seed in range(seeds):
            start = time.perf_counter()
            key_guides[(key, seed)] = learn_frame_guide(key_renderer, ("reuse-bench", seed, key), spp, key_frame=True)
            key_learn_s[(key, seed)] = time.perf_counter() - start
        del key_renderer
    rows = []
    for frame in frames:
        params = {"frame": str(frame)}
        own = open_renderer(scene, own_spec, params, "llvm_ad_rgb", 0)
        reused = open_renderer(scene, reuse_spec, params, "llvm_ad_rgb", 0)
        key = reuse_key_frame(frames, frame, group, reuse_spec.guiding.reuse_key)

        def own_guide(renderer, seed_key):
            return learn_frame_guide(renderer, seed_key, spp)

        def reused_guide(renderer, seed_key, seed=None):
            if key == frame:
                return key_guides[(key, seed)]
            return refresh_frame_guide(renderer, seed_key, spp, key_guides[(key, seed)])

        render(own, frame, -1, own_guide)  # warm: kernels compiled before any timing
        images = {"own": [], "reuse": []}
        seconds = {"own": [], "reuse": []}
        for seed in range(seeds):
            for name, renderer, guide_of in (("own", own, own_guide),
                                             ("reuse", reused, lambda r, k, s=seed: reused_guide(r, k, s))):
                rgb, t = render(renderer, frame, seed, guide_of)
                if name == "reuse" and key == frame:
                    t += key_learn_s[(key, seed)]
                images[name].append(rgb)
                seconds[name].append(t)
        pooled = np.mean([np.mean(v, axis=0) for v in images.values()], axis=0)
        relvar = {name: float(np.mean(np.var(np.array(v), axis=0, ddof=1) / (pooled ** 2 + 1e-2)))
                  for name, v in images.items()}
        t = {name: statistics.median(v) for name, v in seconds.items()}
        gain = relvar["own"] * t["own"] / (relvar["reuse"] * t["reuse"])
        rows.append({"frame": frame, "key": key, "relvar": relvar, "seconds": t, "gain": gain})
        print(f"frame {frame:3d} (key {key:3d}): relvar own {relvar['own']:.5f} reuse {relvar['reuse']:.5f}  "
              f"s own {t['own']:.2f} reuse {t['reuse']:.2f}  gain {gain:.3f}", flush=True)
        del own, reused

    reused_gains = [r["gain"] for r in rows if r["frame"] != r["key"]]
    total = {name: sum(r["seconds"][name] for r in rows) for name in ("own", "reuse")}
    mean_relvar = {name: statistics.fmean(r["relvar"][name] for r in rows) for name in ("own", "reuse")}
    print(f"reused frames: median gain {statistics.median(reused_gains):.3f} "
          f"(range {min(reused_gains):.3f}-{max(reused_gains):.3f})")
    print(f"whole range: seconds own {total['own']:.1f} reuse {total['reuse']:.1f}, mean relvar own "
          f"{mean_relvar['own']:.5f} reuse {mean_relvar['reuse']:.5f}, gain "
          f"{mean_relvar['own'] * total['own'] / (mean_relvar['reuse'] * total['reuse']):.3f}")


if __name__ == "__main__":
    main()

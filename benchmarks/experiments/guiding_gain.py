"""What guiding buys per sample, scene by scene: relative variance per sample, uniform against guided.

Equal-time ratios mix two things, the error per sample and the cost per sample, and at a
few hundred spp they are noisy (a few bright pixels dominate a frame's relMSE). This
separates the first: one frame per scene and configuration through the tile runner, and
from its per-region statistics (``relvar_per_sample`` of every iteration: per-sample
variance over the region's squared mean luminance, see worker/engine/tile_runner.py) the mean
over regions for a whole unguided frame and for the guided render iteration of each
configuration. Their ratio is the per-sample gain of the trees; guiding pays at equal
time only where it exceeds the cost of a guided sample relative to Mitsuba's path
(about 1.25x here, see the throughput table).

    .venv/bin/python benchmarks/experiments/guiding_gain.py [--spp 512] [--out benchmarks/results/guiding-gain]

Every number is a variance estimate from the samples themselves, so it needs no reference.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

from compositor.assembly import assemble_frame, summarize  # noqa: E402
from services.render_spec import GuidingSpec, RenderSpec, split_tiles  # noqa: E402
from worker.engine.tile_runner import FrameRenderer  # noqa: E402

SHARED = REPO.parent / "shared" / "scenes"
SCENES = {  # name: (scene file, resolution, parameters)
    "veach-ajar": (SHARED / "veach-ajar" / "scene.xml", (320, 180), {}),
    "door-gap": (REPO / "scenes" / "door-gap" / "scene.xml", (320, 180), {"frame": "5"}),
    "direct": (REPO / "scenes" / "direct" / "scene.xml", (128, 128), {}),
    "cornell-box": (SHARED / "cornell-box" / "scene.xml", (128, 128), {}),
    "staircase2": (SHARED / "staircase2" / "scene.xml", (320, 180), {}),
    "veach-bidir": (SHARED / "veach-bidir" / "scene.xml", (128, 128), {}),
}
CONFIGS = {  # name: GuidingSpec (all keep the last iteration only, so "last" is purely guided)
    "paper (n=2, 4D)": GuidingSpec.paper(),
    "first bounce (2D)": GuidingSpec.paper(guided_bounces=1),
    "first bounce, threshold 512": GuidingSpec.paper(guided_bounces=1, split_threshold=512),
    "paper, 1/4 collecting": GuidingSpec.paper(collect_fraction=0.25),
    # The relay (first-bounce trees + the world guide after them), in the same protocol.
    "relay": GuidingSpec(preset="relay", adaptive=False, combine="last", collect_iterations=2),
}


def measure(scene: Path, res, params, spp: int, guiding: GuidingSpec) -> dict:
    """One frame; the pixel-weighted mean over regions of the relative variance per sample of
    its first and its last iteration (the same one when unguided)."""
    spec = RenderSpec(spp=spp, resolution=res, guiding=guiding)
    renderer = FrameRenderer(scene, spec, params)
    tiles = split_tiles(renderer.width, renderer.height, spec.tile_size)
    start = time.perf_counter()
    results = [renderer.render_tile(t, ("guiding-gain", 0)) for t in tiles]
    seconds = time.perf_counter() - start
    _, _, _, rows = assemble_frame(renderer.width, renderer.height, results)
    summary = summarize(rows)
    return {"relvar_first": summary["relvar_per_sample_first_iteration"],
            "relvar_last": summary["relvar_per_sample_last_iteration"],
            "zero_radiance_first": summary.get("zero_radiance_ratio_first_iteration"),
            "zero_radiance_last": summary.get("zero_radiance_ratio_last_iteration"),
            "seconds": seconds}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spp", type=int, default=512)
    parser.add_argument("--scenes", default=",".join(SCENES))
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "guiding-gain")
    args = parser.parse_args()
    table = {}
    for name in args.scenes.split(","):
        scene, res, params = SCENES[name]
        if not scene.exists():
            print(f"{name}: {scene} is absent, skipped")
            continue
        # The uniform baseline: a whole unguided frame (every sample uniform), not just the
        # guided frames' short first iteration, whose variance estimate is noisy.
        base = measure(scene, res, params, args.spp, GuidingSpec(enabled=False))
        table[name] = {"unguided": base}
        print(f"{name:12s} unguided relvar per sample {base['relvar_last']:.4g} {base['seconds']:.1f} s", flush=True)
        for config, guiding in CONFIGS.items():
            row = measure(scene, res, params, args.spp, guiding)
            row["gain_per_sample"] = base["relvar_last"] / row["relvar_last"] if row["relvar_last"] > 0 else None
            row["seconds_vs_unguided"] = row["seconds"] / base["seconds"]
            table[name][config] = row
            print(f"{name:12s} {config:30s} gain per sample {row['gain_per_sample']:.3f} "
                  f"(guided {row['relvar_last']:.4g}; its own first iteration {row['relvar_first']:.4g}) "
                  f"time {row['seconds_vs_unguided']:.2f}x unguided", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    document = {"spp": args.spp, "configs": {k: v.model_dump() for k, v in CONFIGS.items()},
                "scenes": {k: {"scene": str(SCENES[k][0]), "resolution": SCENES[k][1], "params": SCENES[k][2]}
                           for k in table}, "results": table}
    (args.out / "guiding_gain.json").write_text(json.dumps(document, indent=1))
    print(f"wrote {args.out / 'guiding_gain.json'}")


if __name__ == "__main__":
    main()

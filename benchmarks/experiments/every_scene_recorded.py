"""Every shared scene in turn in one process, as one long-lived farm worker renders them: is each
kernel recorded (``dr.freeze``), and how fast is the unguided ``pss_guided`` kernel against
Mitsuba's ``path`` on the same tiles?

Renderers are kept in an LRU of ``--cache`` (the farm worker's default: 4), so up to that many
scenes are alive at once, which is what made recording fail before worker/engine/live_scenes.py.
Each method renders the frame ``--repeats`` + 1 times, the two methods alternating; the first
(recording, compiling) is dropped, the median of the rest is the time. Samples per second count every traced sample.

    .venv/bin/python -m benchmarks.experiments.every_scene_recorded [--res 128x96] [--spp 32] [--scenes a,b]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections import OrderedDict
from pathlib import Path

from services.render_spec import GuidingSpec, RenderSpec, split_tiles
from worker.engine.tile_runner import FrameRenderer

SHARED = Path(__file__).resolve().parents[3] / "shared" / "scenes"


def frame(renderer: FrameRenderer, repeat: int) -> tuple[float, int, bool]:
    """(seconds of one frame, samples traced, every tile recorded)."""
    start, samples, recorded = time.perf_counter(), 0, True
    for tile in split_tiles(renderer.width, renderer.height, renderer.spec.tile_size):
        result = renderer.render_tile(tile, ("every-scene", repeat))
        samples += result.timings["samples"]
        recorded &= not result.timings["kernel_unrecorded"]
    return time.perf_counter() - start, samples, recorded


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--res", default="128x96")
    parser.add_argument("--spp", type=int, default=32)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--cache", type=int, default=4)
    parser.add_argument("--scenes", default=None, help="comma-separated folder names (default: all)")
    parser.add_argument("--out", default=None, help="write the rows as JSON here")
    args = parser.parse_args()
    width, height = (int(v) for v in args.res.split("x"))
    names = args.scenes.split(",") if args.scenes else sorted(
        p.parent.name for p in SHARED.glob("*/scene.xml"))
    cache: OrderedDict = OrderedDict()
    rows = []
    print(f"{'scene':22s} {'recorded':>8s} {'path spp/s':>11s} {'unguided spp/s':>15s} {'ratio':>6s}", flush=True)
    for name in names:
        row = {"scene": name}
        renderers = {}
        for method, integrator in (("path", "path"), ("unguided", "pss_guided")):
            spec = RenderSpec(spp=args.spp, resolution=(width, height), tile_size=64, integrator=integrator,
                              guiding=GuidingSpec(enabled=False))
            renderers[method] = cache[(name, method)] = FrameRenderer(SHARED / name / "scene.xml", spec)
            while len(cache) > args.cache:
                cache.popitem(last=False)
        seconds = {method: [] for method in renderers}
        # The methods alternate frame by frame, so that the machine's drift meets both alike.
        for repeat in range(args.repeats + 1):
            for method, renderer in renderers.items():
                spent, samples, recorded = frame(renderer, repeat)
                if repeat:  # (the first frame records and compiles)
                    seconds[method].append(spent)
                row[f"{method}_recorded"] = row.get(f"{method}_recorded", True) and recorded
                row[f"{method}_samples"] = samples
        for method in renderers:
            row[f"{method}_samples_per_s"] = row[f"{method}_samples"] / statistics.median(seconds[method])
        row["ratio"] = row["unguided_samples_per_s"] / row["path_samples_per_s"]
        rows.append(row)
        recorded = "yes" if row["path_recorded"] and row["unguided_recorded"] else "NO"
        print(f"{name:22s} {recorded:>8s} {row['path_samples_per_s']:11.0f} {row['unguided_samples_per_s']:15.0f} "
              f"{row['ratio']:6.2f}", flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps({"args": vars(args), "rows": rows}, indent=1))


if __name__ == "__main__":
    main()

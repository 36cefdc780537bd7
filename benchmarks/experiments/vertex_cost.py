"""What a path vertex of the guided kernel costs against one of Mitsuba's ``path``, per scene.

The frame's decision to keep the world guide's directions (worker/engine/frame_guide.py) weighs the
variance they save against the time they cost. The time is modelled, not timed, so that the
decision reads samples only and every worker makes the same one:

    time per guided sample / time per path sample  =  VERTEX_COST  x  vertices_guided / vertices_path

with the vertex counts measured per frame on the learning pass's two halves, and VERTEX_COST,
the guided kernel's time per vertex over Mitsuba's ``path``'s, a property of the kernels. This
script measures it per scene: for a 64x64 tile in the frame's middle it times the guided kernel
(the frame's guide, learnt with ``world_auto`` off) and ``path`` on the same tile and spp,
alternating, ``--repeats`` each (the first of each dropped), and counts both walks' vertices
with collecting wavefronts of the same seeds (guide probability 1, and ``PLAIN_LANE``: the plain
path tracer's walk).

    .venv/bin/python -m benchmarks.experiments.vertex_cost [--scenes a,b] [--res 160x120] [--spp 32]
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

import numpy as np

from services.render_spec import GuidingSpec, RenderSpec
from worker.engine.accumulate import LUMINANCE
from worker.engine.tile_runner import FrameRenderer

SHARED = Path(__file__).resolve().parents[3] / "shared" / "scenes"


def measure(scene: Path, width: int, height: int, spp: int, repeats: int) -> dict:
    spec = RenderSpec(spp=4 * spp, resolution=(width, height), guiding=GuidingSpec(world_auto=False))
    renderer = FrameRenderer(scene, spec)
    guide = renderer.frame_guide(("vertex-cost", 0), 4 * spp)
    size = min(64, width, height)
    x0, y0 = (width - size) // 2, (height - size) // 2
    n = size * size * spp
    ones = np.ones(n, np.float32)
    pixel = np.full(n, max(float(np.mean(guide.learning_image.mean @ LUMINANCE))
                           if guide.learning_image is not None else 1.0, 1e-6), np.float32)
    guided_s, path_s = [], []
    path_tracer = renderer.path_tracer()
    for repeat in range(repeats + 1):
        g = renderer.tracer.trace(x0, y0, size, size, spp, 11, world=guide.world.arrays, lane_alpha=ones, lane_pixel=pixel)
        p = path_tracer.trace(x0, y0, size, size, spp, 11)
        if repeat:
            guided_s.append(g.kernel_s - g.compile_s)
            path_s.append(p.kernel_s - p.compile_s)
    walks = {}
    from worker.engine.integrators.world_guide_kernel import PLAIN_LANE

    for name, alpha in (("guided", ones), ("path", np.full(n, PLAIN_LANE, np.float32))):
        out = renderer.tracer.trace(x0, y0, size, size, spp, 11, world=guide.world.arrays, lane_alpha=alpha,
                                    lane_pixel=pixel, collect_world=True, count_vertices=True)
        walks[name] = float(out.path_vertices.mean())
    time_ratio = statistics.median(guided_s) / statistics.median(path_s)
    vertex_ratio = walks["guided"] / walks["path"]
    return {"scene": scene.parent.name, "time_ratio": time_ratio, "vertex_ratio": vertex_ratio,
            "vertex_cost": time_ratio / vertex_ratio, "vertices_guided": walks["guided"],
            "vertices_path": walks["path"], "guided_s": guided_s, "path_s": path_s,
            "renders_as_without_auto": "relay" if guide.directions else "lights"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--res", default="160x120")
    parser.add_argument("--spp", type=int, default=32)
    parser.add_argument("--repeats", type=int, default=4)
    parser.add_argument("--scenes", default=None, help="comma-separated folder names (default: all but freeze-repro)")
    parser.add_argument("--out", default=None, help="write the rows as JSON here")
    args = parser.parse_args()
    width, height = (int(v) for v in args.res.split("x"))
    names = args.scenes.split(",") if args.scenes else sorted(
        p.parent.name for p in SHARED.glob("*/scene.xml") if p.parent.name != "freeze-repro")
    rows = []
    print(f"{'scene':20s} {'time ratio':>10s} {'vertex ratio':>12s} {'per vertex':>10s}", flush=True)
    for name in names:
        row = measure(SHARED / name / "scene.xml", width, height, args.spp, args.repeats)
        rows.append(row)
        print(f"{name:20s} {row['time_ratio']:10.2f} {row['vertex_ratio']:12.2f} {row['vertex_cost']:10.2f}", flush=True)
    costs = [r["vertex_cost"] for r in rows]
    print(f"per-vertex cost: median {statistics.median(costs):.2f}, range {min(costs):.2f}-{max(costs):.2f}")
    if args.out:
        Path(args.out).write_text(json.dumps({"args": vars(args), "rows": rows}, indent=1))


if __name__ == "__main__":
    main()

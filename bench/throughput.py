"""``pssfarm bench throughput``: how fast each method turns samples into pixels, and where time goes.

For each method (native ``path``, ``unguided``, ``guided``) one renderer is loaded,
then a *cold* frame (the first: kernel compiles, numba JIT of the tree code) and
``repeats`` *warm* frames are rendered at the same spp, each with its own seed.
Reported per method, from the median warm frame:

==========================  =================================================================
samples_per_s               width x height x spp / wall time (guided: collection included)
vs_path                     samples_per_s / native path's
tree_share                  sum over tiles of tree_s / wall time (drawing u, records, updates)
world_guide_share           the relay's guide / wall time: its records and builds in the tiles (world_guide_s),
                            and the frame's learning pass (frame_guide_s, kernel time included)
kernel_share                sum over tiles of render_s (kernel time) / wall time
kernels_compiled_first      kernels compiled by the cold frame (sum over its tiles)
kernels_compiled_warm       kernels compiled by a warm frame: should be 0
==========================  =================================================================

The farm's end-to-end overhead (submit to done, over HTTP, against the one-process
warm and cold frames) is measured only when a farm URL is given: see
:func:`measure_farm`.
"""

from __future__ import annotations

import datetime as _dt
import statistics
import time
from pathlib import Path

from bench.frames import (THROUGHPUT_METHODS, BenchError, base_spec, machine_info, open_renderer,
                                   render_frame, standard_method)

SCHEMA = "pssfarm.bench.throughput/1"


def run_throughput(scene: str | Path, *, spp: int, resolution: tuple[int, int] | None, params: dict[str, str],
                   max_depth: int | None, repeats: int = 2, variant: str = "llvm_ad_rgb", threads: int = 0,
                   tile_size: int = 64, methods: tuple[str, ...] = THROUGHPUT_METHODS, progress=None) -> dict:
    if spp < 1 or repeats < 1:
        raise BenchError("--spp and --repeats must be at least 1")
    base = base_spec(resolution, max_depth, tile_size)
    result: dict = {"schema": SCHEMA, "scene": str(scene), "params": params, "spp": int(spp), "repeats": repeats,
                    "machine": machine_info(variant, threads),
                    "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"), "methods": {}}
    for name in methods:
        method = standard_method(name, base)
        load_start = time.perf_counter()
        renderer = open_renderer(scene, method.spec.model_copy(update={"spp": spp}), params, variant, threads)
        load_s = time.perf_counter() - load_start
        result["resolution"] = [renderer.width, renderer.height]
        result["max_depth"] = renderer.max_depth
        cold = render_frame(renderer, spp, (f"bench-throughput/{name}/cold", 0), progress, f"{name}: cold frame")
        warm_frames = [render_frame(renderer, spp, (f"bench-throughput/{name}/warm{i}", 0), progress,
                                    f"{name}: warm frame {i + 1}/{repeats}") for i in range(repeats)]
        walls = [f.wall_s for f in warm_frames]
        median = statistics.median(walls)
        warm = min(warm_frames, key=lambda f: abs(f.wall_s - median))
        samples = renderer.width * renderer.height * spp
        t = warm.timings
        result["methods"][name] = {
            "description": method.description,
            "samples": samples,
            "samples_per_s": samples / median,
            "wall_s": median, "wall_s_all": walls,
            "first_frame_s": cold.wall_s, "load_s": load_s,
            "tree_s": t.get("tree_s", 0.0), "tree_share": t.get("tree_s", 0.0) / warm.wall_s,
            "world_guide_s": t.get("world_guide_s", 0.0) + t.get("frame_guide_s", 0.0),
            "world_guide_share": (t.get("world_guide_s", 0.0) + t.get("frame_guide_s", 0.0)) / warm.wall_s,
            "kernel_s": t.get("render_s", 0.0), "kernel_share": t.get("render_s", 0.0) / warm.wall_s,
            "compile_s": t.get("compile_s", 0.0),
            "compile_s_first": cold.timings.get("compile_s", 0.0),
            "kernels_compiled_first": int(cold.timings.get("kernels_compiled", 0)),
            "kernels_compiled_warm": int(t.get("kernels_compiled", 0)),
            "tiles": len(warm.results),
        }
    path_rate = result["methods"].get("path", {}).get("samples_per_s")
    for entry in result["methods"].values():
        entry["vs_path"] = entry["samples_per_s"] / path_rate if path_rate else None
    return result


# ---------------------------------------------------------------------------
# The farm: end-to-end overhead against a one-process render
# ---------------------------------------------------------------------------
def not_measured(reason: str) -> dict:
    return {"status": "not measured", "reason": reason}


def farm_job_spec(method_spec, spp: int, resolution: list[int], params: dict[str, str], seed: str) -> dict:
    """The farm job of one frame that matches a local benchmark frame (frame = the scene's ``frame`` param)."""
    spec = method_spec.model_dump(mode="json", exclude={"spp", "resolution"})
    frame = params.get("frame", "1")
    return {**spec, "spp": int(spp), "resolution": list(resolution), "frames": str(frame),
            "params": {k: v for k, v in params.items() if k != "frame"}, "seed": seed, "name": "pssfarm bench"}


def upload_target(scene: Path) -> Path:
    """What to upload: the scene's folder when the file is a ``scene.xml`` (its meshes and textures
    travel with it), else the XML alone."""
    return scene.parent if scene.name == "scene.xml" else scene


def measure_farm(client, scene: str | Path, job_spec: dict, local: dict) -> dict:
    """Submit the same frame twice (cold workers, then warm) and time each from submit to done.

    ``client`` is a ``services.client.FarmClient`` (anything with ``submit`` and ``wait``);
    ``local`` is this run's entry for the same method (``first_frame_s``, ``wall_s``).
    """
    runs = []
    for label, local_s in (("cold", local["first_frame_s"]), ("warm", local["wall_s"])):
        spec = {**job_spec, "seed": f"{job_spec.get('seed', 'bench')}-{label}"}
        start = time.monotonic()
        job = client.submit(upload_target(Path(scene)), spec)
        final = client.wait(job["id"])
        elapsed = time.monotonic() - start
        if final.get("status") != "done":
            return {"status": "failed", "reason": f"farm job {job['id']} ended {final.get('status')}: "
                                                  f"{final.get('error') or ''}".strip()}
        runs.append({"run": label, "job": job["id"], "farm_s": elapsed, "local_s": local_s,
                     "overhead_s": elapsed - local_s, "overhead_ratio": elapsed / local_s if local_s else None})
    return {"status": "measured", "runs": runs}

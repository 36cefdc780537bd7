"""``pssfarm bench quality``: equal-time error of each method against a cached reference.

There is no progressive renderer, so "equal time" is built from an spp ladder.
For each method:

1. a warm-up frame at the first rung's spp (own seed) compiles the kernels and
   JITs the tree code; its time and kernel count are reported apart
   (``warmup_s``, ``kernels_compiled_warmup``) and do not count;
2. rungs at ``start_spp``, 2x, 4x, ... spp: each rung is a complete, independent
   frame with its own seed key, timed wall-clock over everything it does
   (collection iterations, tree work, any compile after the warm-up, assembly);
3. the ladder stops when the next rung (about twice as long) would exceed the
   budget T, or after ``max_rungs``.

The curve is [[time_s, relmse], ...] over the rungs. The error at exactly T
(``relmse_at_budget``) is read from the last two rungs in log-log space: an
unbiased estimator's relMSE falls as 1/time, the measured slope is used, clipped
to [-2, 0] (see :func:`services.bench.metrics.loglog_at`). ``spp``, ``time_s``,
``relmse``... are the last rung's; ``efficiency`` = 1 / (relmse x time_s) of it.
"""

from __future__ import annotations

import datetime as _dt
import time
from pathlib import Path

import numpy as np

from services.bench import metrics
from services.bench.frames import BenchError, Method, machine_info, open_renderer, render_frame, write_json
from services.bench.reference import Reference
from services.imageio import write_exr

SCHEMA = "pssfarm.bench.quality/1"
GROWTH = 2  # spp factor between rungs


def seed_key(method: str, spp: int) -> tuple[str, int]:
    return (f"bench-quality/{method}/{spp}", 0)


def run_ladder(renderer, method: Method, reference: Reference, seconds: float, start_spp: int,
               max_rungs: int, progress=None) -> tuple[dict, np.ndarray, np.ndarray, np.ndarray]:
    """One method's ladder. Returns (its result entry, last rung's rgb, spp image, variance)."""
    name = method.name
    warm = render_frame(renderer, start_spp, (f"bench-quality/{name}/warmup", 0), progress, f"{name}: warm-up")
    overall = progress.add_task(f"{name}: {seconds:g} s budget", total=seconds) if progress is not None else None

    rungs: list[dict] = []
    last = None
    spp = start_spp
    while True:
        frame = render_frame(renderer, spp, seed_key(name, spp), progress, f"{name}: {spp} spp")
        err = metrics.errors(frame.rgb, reference.rgb)
        rungs.append({
            "spp": spp, "time_s": frame.wall_s, **err,
            "zero_radiance_ratio": metrics.region_ratio(frame.results),
            "zero_path_ratio": metrics.region_ratio(frame.results, "zero_path_ratio"),
            "tree_s": frame.timings.get("tree_s", 0.0), "compile_s": frame.timings.get("compile_s", 0.0),
            "kernels_compiled": int(frame.timings.get("kernels_compiled", 0)),
        })
        last = frame
        if overall is not None:
            progress.update(overall, completed=min(frame.wall_s, seconds))
        # The next rung has GROWTH x the samples: expect about GROWTH x the time.
        if len(rungs) >= max_rungs or frame.wall_s * GROWTH > seconds:
            break
        spp *= GROWTH
    if overall is not None:
        progress.remove_task(overall)

    final = rungs[-1]
    curve = sorted([[r["time_s"], r["relmse"]] for r in rungs])
    at_budget, slope = metrics.loglog_at([[r["time_s"], r["relmse"]] for r in rungs], seconds)
    entry = {
        "description": method.description,
        "spec": method.spec.model_dump(mode="json", exclude={"spp"}),
        "relmse": final["relmse"], "mse": final["mse"], "mape": final["mape"],
        "spp": final["spp"], "time_s": final["time_s"],
        "zero_radiance_ratio": final["zero_radiance_ratio"], "zero_path_ratio": final["zero_path_ratio"],
        "relmse_at_budget": at_budget, "slope": slope,
        "efficiency": metrics.efficiency(final["relmse"], final["time_s"]),
        "over_budget": final["time_s"] > seconds,
        "warmup_s": warm.wall_s, "kernels_compiled_warmup": int(warm.timings.get("kernels_compiled", 0)),
        "kernels_compiled": sum(r["kernels_compiled"] for r in rungs),
        "curve": curve, "rungs": rungs,
    }
    return entry, last.rgb, last.spp, last.variance


def run_quality(scene: str | Path, *, seconds: float, methods: list[Method], reference: Reference,
                params: dict[str, str], out_dir: str | Path, variant: str = "llvm_ad_rgb", threads: int = 0,
                start_spp: int = 8, max_rungs: int = 12, progress=None, plots: bool = True) -> dict:
    """Every method's ladder, ``result.json`` and the figures in ``out_dir``; returns the result."""
    from services.bench import plots as figures

    if seconds <= 0:
        raise BenchError(f"--seconds {seconds}: give a positive budget, e.g. --seconds 30")
    if start_spp < 1 or max_rungs < 1:
        raise BenchError("--start-spp and --max-rungs must be at least 1")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    result: dict = {
        "schema": SCHEMA, "scene": str(scene), "params": params, "seconds": float(seconds),
        "resolution": list(reference.resolution), "max_depth": reference.max_depth,
        "reference": {**reference.summary(),
                      "noise_relmse": metrics.reference_noise_relmse(reference.rgb, reference.variance)},
        "ladder": {"start_spp": start_spp, "growth": GROWTH, "max_rungs": max_rungs},
        "machine": machine_info(variant, threads),
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "methods": {},
    }
    images = {}
    for method in methods:
        renderer = open_renderer(scene, method.spec.model_copy(update={"spp": start_spp}), params, variant, threads)
        if (renderer.width, renderer.height) != tuple(reference.resolution):
            raise BenchError(f"{method.name} renders {renderer.width}x{renderer.height} but the reference is "
                             f"{reference.resolution[0]}x{reference.resolution[1]}")
        if renderer.max_depth != reference.max_depth:
            raise BenchError(f"{method.name} uses max_depth {renderer.max_depth}, the reference "
                             f"{reference.max_depth}: pass the same --max-depth")
        entry, rgb, spp_img, variance = run_ladder(renderer, method, reference, seconds, start_spp, max_rungs,
                                                   progress)
        write_exr(out_dir / f"{method.name}.exr", rgb, variance, spp_img,
                  attributes={"pssfarm_method": method.name, "pssfarm_spp": entry["spp"],
                              "pssfarm_render_time_s": entry["time_s"]})
        entry["image"] = f"{method.name}.exr"
        result["methods"][method.name] = entry
        images[method.name] = rgb

    path_error = result["methods"].get("path", {}).get("relmse_at_budget")
    for entry in result["methods"].values():
        # > 1: lower equal-time error than Mitsuba's native path (the ratio of relMSE at T).
        entry["vs_path"] = path_error / entry["relmse_at_budget"] if path_error and entry["relmse_at_budget"] else None
    result["total_s"] = time.perf_counter() - started
    write_json(out_dir / "result.json", result)
    if plots:
        figures.convergence_plot(out_dir / "convergence.png", result)
        figures.compare_plot(out_dir / "compare.png", reference.rgb, images, result, reference.variance)
    return result


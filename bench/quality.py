"""``pssfarm bench quality``: equal-time error of each method against a cached reference.

There is no progressive renderer, so "equal time" is built from an spp ladder.
Every method keeps its own loaded renderer, and the ladders advance together, rung
by rung (method A's 8 spp, B's 8 spp, ..., A's 16 spp, ...; odd seeds B before A), so
that a slow spell of a shared machine hits every method's rung alike. ``path_again`` is
``path`` with its own seeds: its ratio to ``path`` is the run's null. For each method:

1. a warm-up frame at 64 spp (or the first rung's, if more; own seed) compiles the
   kernels (guided and, for adaptive guiding, the path fallback) and JITs the
   tree code; its time and kernel count are reported apart (``warmup_s``,
   ``kernels_compiled_warmup``) and do not count;
2. rungs at ``start_spp``, 2x, 4x, ... spp: each rung is a complete, independent
   frame with its own seed key, timed wall-clock over everything it does
   (collection iterations, tree work, any compile after the warm-up, assembly);
3. the ladder stops when the next rung (about twice as long) would exceed the
   budget T, or after ``max_rungs``.

The curve is [[time_s, relmse], ...] over the rungs. The error at exactly T
(``relmse_at_budget``) is the last rung's, moved to T as an unbiased method's error
moves: its own part (above the reference's noise) falls as 1/time
(:func:`bench.metrics.unbiased_at`). (Until 2026-12-16 it used the slope
between the last two rungs, clipped to [-2, 0]: on a machine where the budget falls
between two rungs that slope's noise moved one seed's ratio 1.4-2.4; ``slope`` is
still reported.) ``spp``, ``time_s``,
``relmse``... are the last rung's; ``efficiency`` = 1 / (relmse x time_s) of it.
"""

from __future__ import annotations

import datetime as _dt
import time
from pathlib import Path

import numpy as np

from bench import metrics
from bench.frames import BenchError, Method, machine_info, open_renderer, render_frame, write_json
from bench.reference import Reference
from services.imageio import write_exr
from services.tile_result import FRAME_DECISION_KEYS

SCHEMA = "pssfarm.bench.quality/1"
GROWTH = 2  # spp factor between rungs
WARMUP_SPP = 64  # the warm-up frame's spp (at least --start-spp)


def seed_key(method: str, spp: int, seed: int = 0) -> tuple[str, int]:
    return (f"bench-quality/{method}/{spp}", seed)


class Ladder:
    """One method's spp ladder, advanced one rung at a time (see the module docstring)."""

    def __init__(self, renderer, method: Method, reference: Reference, seconds: float, start_spp: int,
                 max_rungs: int, progress=None, seed: int = 0, noise_floor: float | None = None):
        self.renderer, self.method, self.reference = renderer, method, reference
        self.noise_floor = noise_floor  # the reference's own relMSE (metrics.unbiased_at)
        self.seed = seed  # independent ladders differ only in this
        self.seconds, self.max_rungs, self.progress = seconds, max_rungs, progress
        self.spp = start_spp
        self.rungs: list[dict] = []
        self.last = None
        self.done = False
        self.warm = None

    def warm_up(self, spp: int) -> None:
        name = self.method.name
        self.warm = render_frame(self.renderer, spp, (f"bench-quality/{name}/warmup", 0), self.progress,
                                 f"{name}: warm-up")

    def step(self) -> None:
        """Render the next rung; mark the ladder done when the one after would not fit."""
        name, spp = self.method.name, self.spp
        started_at = time.time()
        frame = render_frame(self.renderer, spp, seed_key(name, spp, self.seed), self.progress,
                             f"{name}: {spp} spp" + (f" (seed {self.seed})" if self.seed else ""))
        err = metrics.errors(frame.rgb, self.reference.rgb)
        self.rungs.append({
            "spp": spp, "time_s": frame.wall_s, "started_at": started_at, **err,
            "zero_radiance_ratio": metrics.region_ratio(frame.results),
            "zero_path_ratio": metrics.region_ratio(frame.results, "zero_path_ratio"),
            "tree_s": frame.timings.get("tree_s", 0.0), "compile_s": frame.timings.get("compile_s", 0.0),
            "kernels_compiled": int(frame.timings.get("kernels_compiled", 0)),
            # world_auto's decision for this frame (worker/engine/frame_guide.py), where it was made.
            **{key: frame.timings[key] for key in FRAME_DECISION_KEYS if key in frame.timings},
        })
        self.last = frame
        # The next rung has GROWTH x the samples: expect about GROWTH x the time.
        if len(self.rungs) >= self.max_rungs or frame.wall_s * GROWTH > self.seconds:
            self.done = True
        self.spp *= GROWTH

    def entry(self) -> dict:
        rungs, warm = self.rungs, self.warm
        final = rungs[-1]
        curve = sorted([[r["time_s"], r["relmse"]] for r in rungs])
        # The error at T from the last rung (metrics.unbiased_at); the slope of the last two
        # rungs is reported beside it, not used.
        at_budget = metrics.unbiased_at(final["relmse"], final["time_s"], self.seconds, self.noise_floor)
        _, slope = metrics.loglog_at([[r["time_s"], r["relmse"]] for r in rungs], self.seconds)
        return {
            "description": self.method.description,
            "spec": self.method.spec.model_dump(mode="json", exclude={"spp"}),
            "relmse": final["relmse"], "mse": final["mse"], "mape": final["mape"],
            "relmse_trimmed": final["relmse_trimmed"],
            # The trimmed error at T by the plain 1/time rule (no noise floor: the reference's
            # noise is not measured for a trimmed error).
            "relmse_trimmed_at_budget": metrics.unbiased_at(final["relmse_trimmed"], final["time_s"],
                                                            self.seconds, None),
            "spp": final["spp"], "time_s": final["time_s"],
            "zero_radiance_ratio": final["zero_radiance_ratio"], "zero_path_ratio": final["zero_path_ratio"],
            **{key: final[key] for key in FRAME_DECISION_KEYS if key in final},
            "relmse_at_budget": at_budget, "slope": slope,
            "efficiency": metrics.efficiency(final["relmse"], final["time_s"]),
            "over_budget": final["time_s"] > self.seconds,
            "warmup_s": warm.wall_s, "kernels_compiled_warmup": int(warm.timings.get("kernels_compiled", 0)),
            "kernels_compiled": sum(r["kernels_compiled"] for r in rungs),
            "curve": curve, "rungs": rungs,
        }


def _vs_path(seed_entries: dict, name: str, error: str) -> float | None:
    """path's ``error`` over the method's, in one seed's ladders (None where either is missing)."""
    path_error, own = seed_entries.get("path", {}).get(error), seed_entries[name][error]
    return path_error / own if path_error and own else None


def _median_and_range(values: list) -> tuple[float | None, float | None, float | None]:
    """(median, min, max) of the values that are not None; Nones where none is."""
    valid = [v for v in values if v is not None]
    return (float(np.median(valid)), min(valid), max(valid)) if valid else (None, None, None)


def run_quality(scene: str | Path, *, seconds: float, methods: list[Method], reference: Reference,
                params: dict[str, str], out_dir: str | Path, variant: str = "llvm_ad_rgb", threads: int = 0,
                start_spp: int = 8, max_rungs: int = 12, progress=None, plots: bool = True,
                seeds: int = 1) -> dict:
    """Every method's ladder, ``result.json`` and the figures in ``out_dir``; returns the result.

    With ``seeds`` K > 1 every method runs K independent ladders (own seeds); each seed's ratio
    to path's ladder of the same seed is reported, and their median and range
    (``vs_path_median``, ``vs_path_min``, ``vs_path_max``): one ladder's ratio moves by 10-25%
    on a shared 2-core machine, the median of K moves much less.
    """
    from bench import plots as figures

    if seconds <= 0:
        raise BenchError(f"--seconds {seconds}: give a positive budget, e.g. --seconds 30")
    if start_spp < 1 or max_rungs < 1:
        raise BenchError("--start-spp and --max-rungs must be at least 1")
    if seeds < 1:
        raise BenchError(f"--seeds {seeds}: give at least 1")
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
    renderers = []
    for method in methods:
        renderer = open_renderer(scene, method.spec.model_copy(update={"spp": start_spp}), params, variant, threads)
        if (renderer.width, renderer.height) != tuple(reference.resolution):
            raise BenchError(f"{method.name} renders {renderer.width}x{renderer.height} but the reference is "
                             f"{reference.resolution[0]}x{reference.resolution[1]}")
        if renderer.max_depth != reference.max_depth:
            raise BenchError(f"{method.name} uses max_depth {renderer.max_depth}, the reference "
                             f"{reference.max_depth}: pass the same --max-depth")
        renderers.append(renderer)
    per_seed: list[dict[str, dict]] = []
    last_ladders = []
    for seed in range(seeds):
        ladders = [Ladder(r, m, reference, seconds, start_spp, max_rungs, progress, seed,
                          result["reference"]["noise_relmse"]) for r, m in zip(renderers, methods)]
        for ladder in ladders:
            # WARMUP_SPP and up: enough samples to collect, so every kernel a rung can use
            # (adaptive guiding's path fallback too) is compiled before the clock runs.
            ladder.warm_up(max(start_spp, WARMUP_SPP))
        # Rung by rung, every method in turn: a slow spell of a shared machine then lands on all
        # methods' rungs of that size alike, instead of on one method's whole ladder. Odd seeds
        # take the methods in the reverse order, so that a machine slowing (or speeding up) within
        # a rung does not always favour the same method.
        order = ladders if seed % 2 == 0 else ladders[::-1]
        while not all(ladder.done for ladder in ladders):
            for ladder in order:
                if not ladder.done:
                    ladder.step()
        per_seed.append({ladder.method.name: ladder.entry() for ladder in ladders})
        last_ladders = ladders

    images = {}
    for ladder in last_ladders:
        name, last = ladder.method.name, ladder.last
        entry = per_seed[-1][name]
        write_exr(out_dir / f"{name}.exr", last.rgb, last.variance, last.spp,
                  attributes={"pssfarm_method": name, "pssfarm_spp": entry["spp"],
                              "pssfarm_render_time_s": entry["time_s"]})
        entry["image"] = f"{name}.exr"
        result["methods"][name] = entry
        images[name] = last.rgb

    noise = result["reference"]["noise_relmse"]
    for name, entry in result["methods"].items():
        # > 1: lower equal-time error than Mitsuba's native path (the ratio of relMSE at T). The
        # same ratios with the reference's own noise taken out of both errors (it inflates every
        # relMSE alike and so pulls every ratio toward 1); None where an error is within it.
        ratios = [_vs_path(seed_entries, name, "relmse_at_budget") for seed_entries in per_seed]
        trimmed = [_vs_path(seed_entries, name, "relmse_trimmed_at_budget") for seed_entries in per_seed]
        denoised = []
        for seed_entries in per_seed:
            path_error = seed_entries.get("path", {}).get("relmse_at_budget")
            own = seed_entries[name]["relmse_at_budget"]
            ok = noise is not None and path_error and own and path_error > noise and own > noise
            denoised.append((path_error - noise) / (own - noise) if ok else None)
        entry["vs_path"] = ratios[-1]
        entry["vs_path_trimmed"] = trimmed[-1]
        entry["relmse_minus_reference_noise"] = (entry["relmse"] - noise) if noise is not None else None
        entry["vs_path_noise_subtracted"] = denoised[-1]
        if seeds > 1:
            entry["seeds"] = [{"seed": k, "relmse": per_seed[k][name]["relmse"],
                               "relmse_trimmed": per_seed[k][name]["relmse_trimmed"],
                               "relmse_at_budget": per_seed[k][name]["relmse_at_budget"],
                               "spp": per_seed[k][name]["spp"], "time_s": per_seed[k][name]["time_s"],
                               "vs_path": ratios[k], "vs_path_trimmed": trimmed[k],
                               # (spp, relMSE) of each rung: the ladders' common rungs compare seeds
                               # at equal spp (how far a ladder climbs depends on the machine's speed)
                               "rungs": [[r["spp"], r["relmse"]] for r in per_seed[k][name]["rungs"]],
                               "started_at": per_seed[k][name]["rungs"][0]["started_at"]}
                              for k in range(seeds)]
            entry["relmse_at_budget_median"] = float(np.median([per_seed[k][name]["relmse_at_budget"]
                                                                for k in range(seeds)]))
            for key, values in (("vs_path", ratios), ("vs_path_trimmed", trimmed)):
                entry[f"{key}_median"], entry[f"{key}_min"], entry[f"{key}_max"] = _median_and_range(values)
            clean = [r for r in denoised if r is not None]
            entry["vs_path_noise_subtracted_median"] = float(np.median(clean)) if clean else None
            entry["seeds_noise_subtracted"] = denoised
    result["seeds"] = seeds
    result["total_s"] = time.perf_counter() - started
    write_json(out_dir / "result.json", result)
    if plots:
        figures.convergence_plot(out_dir / "convergence.png", result)
        figures.compare_plot(out_dir / "compare.png", reference.rgb, images, result, reference.variance)
    return result


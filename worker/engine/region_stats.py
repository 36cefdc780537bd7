"""Per guiding region statistics of a tile: what each iteration's sampler cost and found.

For each region and iteration: the samples, what drew them, the paper's zero-radiance ratio,
and the relative variance per sample (the mean over the region's pixels of the per-sample
variance, over the region's squared mean luminance in the image; worker/engine/adaptive.py says why
the region's mean). Uniform first iteration over guided render iteration is what guiding bought
per sample. Then the region's tree, its largest guided weight, and what adaptive guiding and
adaptive sampling decided there. The compositor gathers these into the frame's statistics.
"""

from __future__ import annotations

import numpy as np

from worker.engine.accumulate import LUMINANCE
from worker.engine.adaptive import region_errors, region_mean_luminance
from worker.engine.sample_layout import TileRegions


def errors_per_sample(pixel_sums, image_mean: np.ndarray, regions: TileRegions) -> list[np.ndarray | None]:
    """Each iteration's relative variance per sample in each region (None: under 2 samples)."""
    region_mean = region_mean_luminance(image_mean @ LUMINANCE, regions.of_pixel, regions.count)
    safe_pixels = np.maximum(regions.pixels, 1)
    return [region_errors(sums, region_mean, regions.of_pixel, regions.count) / safe_pixels
            if sums.count >= 2 else None for sums in pixel_sums]


def _iteration_entry(run, region: int, errors, native: bool) -> dict:
    counts = run.counts
    samples = int(counts["samples"][region])
    nee, zero, nee_zero = int(counts["nee"][region]), int(counts["zero"][region]), int(counts["nee_zero"][region])
    sampler = run.samplers[region]
    unmeasured = native or sampler == "path" or samples == 0  # Mitsuba's path reports no path statistics
    return {
        "spp": run.iteration.spp, "collect": run.iteration.collect, "final": run.iteration.final,
        "samples": samples, "sampler": "path" if native else sampler,
        # The paper's statistic: full paths that bring back nothing plus occluded NEE sub-paths,
        # over all full paths and NEE sub-paths. None: not measured.
        "zero_radiance_ratio": None if unmeasured else (zero + nee_zero) / (samples + nee),
        "zero_path_ratio": None if unmeasured else zero / samples,
        "relvar_per_sample": None if errors is None else float(errors[region]),
        "record_sum": float(run.records[region]),
    }


def region_statistics(tile, regions: TileRegions, iterations, errors: list, native: bool) -> list[dict]:
    """One dict per region of ``tile`` from its run ``iterations`` (worker.engine.tile_iterations
    .TileIterations) and their ``errors`` (:func:`errors_per_sample`); ``native``: the job
    renders with Mitsuba's path (no path statistics)."""
    guided, forest = iterations.plan.guided, iterations.forest
    adaptive, decision = iterations.adaptive_result, iterations.decision
    stats = []
    for r in range(regions.count):
        per_iteration = [_iteration_entry(run, r, run_errors, native)
                         for run, run_errors in zip(iterations.runs, errors)]
        x0, y0, width, height = regions.rectangle(r)
        stats.append({
            "region": r,
            "x0": tile.x0 + x0, "y0": tile.y0 + y0, "width": width, "height": height,
            "iterations": per_iteration,
            "zero_radiance_ratio_per_iteration": [it["zero_radiance_ratio"] for it in per_iteration],
            "nonfinite": int(iterations.nonfinite[r]),
            "max_guided_weight": float(iterations.max_weight[r]) if guided else None,
            "tree": forest.stats(r) if forest is not None else None,
            # Adaptive sampling: samples per pixel the region took beyond min_spp, and the
            # relative standard error it stopped at (worker/engine/adaptive_sampling.py).
            "adaptive_sampling": None if adaptive is None else {
                "added_spp": int(adaptive.added_spp[r]),
                "relative_error": float(adaptive.relative_error[r])},
            # Adaptive guiding: the measured relative variance per sample (summed over the
            # region's pixels) of the uniform and the guided collection iteration, and whether
            # the region kept its tree (worker/engine/adaptive.py).
            "adaptive": None if decision is None else {
                "guided": bool(decision.guide[r]),
                "error_uniform": float(decision.error_uniform[r]),
                "error_guided": float(decision.error_guided[r])},
        })
    return stats

"""A tile's guided collect/render iterations: draw, trace, learn, one iteration after another.

For each iteration of the tile's plan (worker/engine/tile_plan.py) the runner

1. draws the guided numbers of every sample from its region's tree mixed with uniform
   (``worker.engine.guided_samples``), outside the kernel;
2. traces the samples of the tile in wavefronts (``worker.engine.wavefront``), at most
   ``MAX_WAVEFRONT`` samples each (``MAX_RECORD_WAVEFRONT`` where the world guide records);
3. feeds the records to the trees and the tile's world guide (collection iterations), and sums
   every iteration's pixels: which of them reach the image is the pixel combination's choice
   (worker/engine/tile_pixels.py), and each iteration's error per sample is reported.

With adaptive guiding (worker/engine/adaptive.py) the render iteration keeps the trees only of the
regions where the guided collection iteration measured a gain over the uniform one, and a tile
where no region did renders it with Mitsuba's path. With adaptive sampling
(worker/engine/adaptive_sampling.py) the render iteration gives every pixel ``min_spp`` first, then
the rest to the regions still too noisy.

NaN and Inf estimates are replaced by 0 and counted per region, never written or recorded.
"""

from __future__ import annotations

import contextlib
import math
import time
from dataclasses import dataclass, field

import numpy as np

from worker.engine.accumulate import LUMINANCE, PixelSums
from worker.engine.adaptive import decide, region_mean_luminance
from worker.engine.guided_samples import draw_guided
from worker.engine.sample_layout import MAX_RECORD_WAVEFRONT, MAX_WAVEFRONT, TileRegions, derive_seed, split_spp
from worker.engine.schedule import Iteration


@dataclass
class TileTimings:
    """Where a tile's time went (seconds), and the kernels it compiled."""

    compile_s: float = 0.0      # tracing and compiling kernels (0 once they are recorded)
    render_s: float = 0.0       # running them
    tree_s: float = 0.0         # drawing from, filling and building the k-d trees
    world_guide_s: float = 0.0  # filling and building the tile's own world guide
    adaptive_s: float = 0.0     # adaptive sampling's passes, all included
    kernels: int = 0

    def add_trace(self, out) -> None:
        """Count one wavefront (worker.engine.wavefront.TraceOutput)."""
        self.compile_s += out.compile_s
        self.render_s += out.kernel_s - out.compile_s
        self.kernels += out.kernels_compiled

    @contextlib.contextmanager
    def timing(self, name: str):
        """Add the block's wall time to the field ``name``."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            setattr(self, name, getattr(self, name) + time.perf_counter() - t0)


@dataclass
class IterationRun:
    """What one iteration traced, per guiding region."""

    iteration: Iteration
    counts: dict[str, np.ndarray]  # samples, zero (paths that brought nothing), nee, nee_zero
    records: np.ndarray            # sum of the records' values fed to the region's tree
    samplers: list[str] = field(default_factory=list)  # what drew each region's samples


@dataclass
class _Sampler:
    """How the current iteration draws and traces (set per iteration)."""

    index: int
    tracer: object
    use_trees: bool
    use_world: bool
    collect_world: bool  # records go to the tile's own world guide
    counts: dict[str, np.ndarray]


class TileIterations:
    """Runs the iterations of one tile's plan (see the module's docstring)."""

    def __init__(self, renderer, tile, plan, regions: TileRegions, seed_key: tuple):
        self.renderer, self.tile, self.plan, self.regions, self.seed_key = renderer, tile, plan, regions, seed_key
        guiding = plan.guiding
        self.forest = None
        if plan.uses_trees:
            from worker.engine.guiding import KDForest
            self.forest = KDForest(num_trees=regions.count, dims=guiding.dims, max_depth=guiding.max_tree_depth,
                                   split_threshold=guiding.split_threshold,
                                   count_zero_records=guiding.split_on == "records")
        self.pixel_sums: list[PixelSums] = [renderer.new_pixel_sums(tile.x0, tile.y0, tile.width, tile.height)
                                            for _ in plan.iterations]
        self.decision = None      # adaptive guiding's choice, made before the render iteration
        self.guided_trees = None  # (regions,) bool: trees the current iteration draws from (None: all)
        self.nonfinite = np.zeros(regions.count, dtype=np.int64)
        self.max_weight = np.zeros(regions.count)  # largest 1/q(u) drawn: bounded by 1 / (1 - guide_prob)
        self.region_so_far = None  # each region's mean luminance so far (guide-driven Russian roulette)
        self.adaptive_result = None
        self.runs: list[IterationRun] = []
        self.timings = TileTimings()
        # A frame the learning pass sends to Mitsuba's path renders every iteration with it.
        self.frame_tracer = renderer.path_tracer() if plan.native_path else renderer.tracer
        # Adaptive sampling (worker/engine/adaptive_sampling.py): not for a tile of background only.
        self.adaptive_sampling = renderer.spec.noise_threshold is not None and not plan.background

    def run(self) -> TileIterations:
        for index, iteration in enumerate(self.plan.iterations):
            self._iterate(index, iteration)
        return self

    # ------------------------------------------------------------------
    def _iterate(self, index: int, iteration: Iteration) -> None:
        plan, tile, regions = self.plan, self.tile, self.regions
        sampler = self._sampler(index, iteration)
        records = np.zeros(regions.count)
        # World-guide records take K slots a sample: collection wavefronts are smaller.
        limit = MAX_RECORD_WAVEFRONT if sampler.collect_world else MAX_WAVEFRONT
        # Adaptive sampling: the render iteration first gives every pixel min_spp samples (its
        # own: the error estimate needs its variance), then adaptive passes give the rest to the
        # regions still too noisy.
        first_spp = iteration.spp
        if self.adaptive_sampling and iteration.final:
            first_spp = min(iteration.spp, self.renderer.spec.adaptive_min_spp(plan.budget))
        passes = max(1, math.ceil(tile.width * tile.height * first_spp / limit))
        for pass_index, pass_spp in enumerate(split_spp(first_spp, passes)):
            if pass_spp == 0:
                continue
            seed = derive_seed(*self.seed_key, tile.index, index, pass_index)
            out, tree_ids, u = self._trace_rectangle(sampler, 0, 0, tile.width, tile.height, pass_spp, seed)
            if iteration.collect and self.forest is not None:
                with self.timings.timing("tree_s"):
                    self.forest.collect(tree_ids, u, out.record)
                    records += regions.sums(out.record, pass_spp)
            if sampler.collect_world:
                with self.timings.timing("world_guide_s"):
                    plan.world.add(*out.world_records)
            # Every iteration's pixels are summed, whether or not they reach the image.
            self.pixel_sums[index].add(out.rgb, pass_spp, out.film_offset, out.alpha)
        if self.adaptive_sampling and iteration.final and iteration.spp > first_spp:
            with self.timings.timing("adaptive_s"):
                self._sample_adaptively(sampler, index, iteration.spp - first_spp)
        if iteration.collect:
            self._learn(index, sampler)
        self.runs.append(IterationRun(iteration, sampler.counts, records, self._samplers_of(index, sampler)))

    def _sampler(self, index: int, iteration: Iteration) -> _Sampler:
        """How iteration ``index`` samples: the frame's tracer with the trees and the world guide,
        unless adaptive guiding switches trees off (all of them: Mitsuba's path)."""
        plan = self.plan
        tracer, use_trees, use_world = self.frame_tracer, plan.uses_trees, plan.world is not None
        if plan.adaptive and iteration.final:
            # Compare the uniform first iteration with the last (guided) collection iteration.
            last_collect = max(i for i, it in enumerate(plan.iterations) if it.collect)
            self.decision = decide(self.pixel_sums[0], self.pixel_sums[last_collect], self.regions.of_pixel,
                                   self.regions.count, plan.guiding.adaptive_cost)
            self.guided_trees = self.decision.guide
            if not self.guided_trees.any():
                tracer, use_trees, use_world = self.renderer.path_tracer(), False, False
        counts = {k: np.zeros(self.regions.count, dtype=np.int64) for k in ("samples", "zero", "nee", "nee_zero")}
        # A frame's guide is used as it is: it learnt from every pixel of the frame (the tile's
        # own records changed the per-sample gain by 0.001 on veach-ajar for 10% of the time).
        collect_world = use_world and iteration.collect and not self.renderer.frame_scoped_world
        return _Sampler(index, tracer, use_trees, use_world, collect_world, counts)

    def _trace_rectangle(self, sampler: _Sampler, x0: int, y0: int, w: int, h: int, n: int, seed: int):
        """n samples a pixel of a rectangle of the tile (tile coordinates; the whole tile in the
        iteration's own passes, a row of regions in adaptive sampling's), drawn with the
        iteration's sampler; the per-region counts are added. Returns (the trace's output, each
        sample's region, the guided numbers or None)."""
        plan, tile, regions, guiding = self.plan, self.tile, self.regions, self.plan.guiding
        rect_region = regions.of_rectangle(x0, y0, w, h)
        # Samples are ordered by pixel: per-pixel sums are row sums of (pixels, n) views.
        lane_region = np.repeat(rect_region, n)
        u = w_guided = None
        if sampler.use_trees:
            with self.timings.timing("tree_s"):
                u, w_guided = draw_guided(self.forest, lane_region, guiding.dims, guiding.guide_prob, seed,
                                          self.guided_trees)
                np.maximum.at(self.max_weight, rect_region, w_guided.reshape(len(rect_region), n).max(axis=1))
        lane_alpha = lane_pixel = None
        if sampler.use_world and self.guided_trees is not None:  # adaptive: regions that did not gain
            lane_alpha = self.guided_trees[lane_region].astype(np.float32)
        elif sampler.use_world and plan.adaptive and sampler.index == 0:
            # Adaptive guiding measures the uniform first iteration against a guided one: a guide
            # learnt before the tile (world_scope frame) sits this one out.
            lane_alpha = np.zeros(len(lane_region), np.float32)
        if sampler.use_world and sampler.index > 0:  # guide-driven Russian roulette: the region's mean so far
            lane_pixel = self.region_so_far[lane_region].astype(np.float32)
        out = sampler.tracer.trace(tile.x0 + x0, tile.y0 + y0, w, h, n, seed & 0xFFFFFFFF, u, w_guided,
                                   plan.world.arrays if sampler.use_world else None, lane_alpha,
                                   sampler.collect_world, lane_pixel)
        self.timings.add_trace(out)
        bad = ~(np.isfinite(out.rgb).all(axis=1) & np.isfinite(out.record))
        if bad.any():
            out.rgb[bad] = 0.0
            out.record[bad] = 0.0
            self.nonfinite += np.bincount(lane_region[bad], minlength=regions.count)
        counts = sampler.counts
        counts["samples"] += n * np.bincount(rect_region, minlength=regions.count)
        for name, values in (("zero", out.zero_path), ("nee", out.nee_count), ("nee_zero", out.nee_zero)):
            counts[name] += np.bincount(lane_region, weights=values, minlength=regions.count).astype(np.int64)
        return out, lane_region, u

    def _sample_adaptively(self, sampler: _Sampler, index: int, extra_spp: int) -> None:
        from worker.engine.adaptive_sampling import sample_adaptively

        def trace_adaptive(x0, y0, w, h, n, wavefront):
            seed = derive_seed(*self.seed_key, self.tile.index, index, "adaptive", wavefront)
            return self._trace_rectangle(sampler, x0, y0, w, h, n, seed)[0]

        regions = self.regions
        self.adaptive_result = sample_adaptively(
            self.pixel_sums[index], extra_spp, self.tile.width, self.tile.height, regions.size, regions.of_pixel,
            regions.count, self.renderer.spec.noise_threshold, trace_adaptive, MAX_WAVEFRONT)

    def _learn(self, index: int, sampler: _Sampler) -> None:
        """After a collection iteration: build the trees and the tile's world guide from its records."""
        if self.forest is not None:
            with self.timings.timing("tree_s"):
                self.forest.update()
        if self.plan.world is None:
            return
        if sampler.collect_world:
            with self.timings.timing("world_guide_s"):
                self.plan.world.build()
        # Each region's mean luminance over the iterations so far (the pixel value the
        # guide-driven Russian roulette compares a path's expected contribution with).
        done = self.pixel_sums[:index + 1]
        pixel_lum = sum(ps.rgb for ps in done) @ LUMINANCE / max(sum(ps.count for ps in done), 1)
        self.region_so_far = region_mean_luminance(pixel_lum, self.regions.of_pixel, self.regions.count)

    def _samplers_of(self, index: int, sampler: _Sampler) -> list[str]:
        """What drew iteration ``index``'s samples, per region: the first guided iteration has
        empty trees (uniform); adaptive guiding may switch trees off or use Mitsuba's path."""
        count = self.regions.count
        if sampler.tracer is not self.renderer.tracer:
            return ["path"] * count
        if not self.plan.guided or index == 0:
            return ["uniform"] * count
        return ["guided" if self.guided_trees is None or self.guided_trees[r] else "uniform" for r in range(count)]

    @property
    def samples(self) -> int:
        """Samples traced over every iteration."""
        return int(sum(int(run.counts["samples"].sum()) for run in self.runs))

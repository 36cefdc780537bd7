"""Rendering one queued tile: guided collect/render iterations over its guiding regions.

A queued tile (e.g. 64x64 px) holds several guiding regions (16x16 px, the
paper's tile), each with its own k-d tree in one ``KDForest``. For each
iteration of the schedule (``worker.schedule``) the runner

1. draws the guided numbers of every sample from its region's tree mixed with
   uniform (``worker.guided_samples``), outside the kernel;
2. traces all samples of the tile in one wavefront (``worker.wavefront``);
3. feeds the records to the trees (collection iterations) and accumulates the
   pixels of the iterations that reach the image (``GuidingSpec.combine``).

With adaptive guiding (``worker.adaptive``) the render iteration keeps the trees
only of the regions where a guided iteration measured a gain, and a tile where
no region did renders it with Mitsuba's ``path``.

Everything random is seeded from (job, frame, tile, iteration, pass), so the same
tile gives the same bytes on any worker, in any order, after any retry.
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import re
import time
from pathlib import Path

import numpy as np

from services.render_spec import RenderSpec, Tile, cropped_film_message
from worker.accumulate import LUMINANCE, PixelSums, combine, combine_alpha, combine_filtered
from worker.adaptive import decide, region_errors, region_mean_luminance
from worker.guided_samples import draw_guided
from worker.schedule import plan_iterations
from services.tile_result import TileResult, develop

# Largest wavefront traced at once (samples); bigger tiles * spp go in passes.
MAX_WAVEFRONT = 1 << 22
# ... and at once in a collection iteration with the world guide (K = 4 vertices of 20 bytes of
# records a sample: 40 MB a pass).
MAX_RECORD_WAVEFRONT = 1 << 19


class SceneError(ValueError):
    """The scene cannot be loaded or rendered as asked; the message says why."""


def derive_seed(*key) -> int:
    """A 64-bit seed from any tuple of ints and strings, stable across processes and machines."""
    digest = hashlib.blake2b(repr(tuple(key)).encode(), digest_size=8).digest()
    return int.from_bytes(digest, "little")


def pixel_regions(width: int, height: int, region_size: int) -> tuple[np.ndarray, int]:
    """(guiding region of each pixel of a width x height rectangle, row-major, in regions of
    region_size x region_size pixels, also row-major; the number of regions)."""
    regions_x = math.ceil(width / region_size)
    pix_y, pix_x = np.divmod(np.arange(width * height), width)
    return (pix_y // region_size) * regions_x + pix_x // region_size, \
        regions_x * math.ceil(height / region_size)


def split_spp(spp: int, passes: int) -> list[int]:
    """``spp`` spread over ``passes`` wavefronts as evenly as possible (the first ones get the rest)."""
    return [spp // passes + (1 if index < spp % passes else 0) for index in range(passes)]


def _scene_max_depth(scene) -> int | None:
    """The max_depth of the scene's own integrator, if it states one."""
    match = re.search(r"max_depth\s*=\s*(-?\d+)", repr(scene.integrator()))
    if not match:
        return None
    value = int(match.group(1))
    return -1 if value >= 2 ** 31 else value  # Mitsuba prints "infinite" (-1) as an unsigned int


def _load_confined(mi, upload_root: Path, scene_path: Path, params: dict[str, str]):
    """Load an uploaded scene so that it reads only its upload's files (``services.scene_probe``:
    resolved and checked by services.scene_paths, loaded with a resolver of the scene's folder)."""
    from services.scene_paths import ScenePathError
    from services.scene_probe import load_confined

    try:
        return load_confined(mi, upload_root, scene_path, params)
    except ScenePathError as exc:
        raise SceneError(f"cannot load scene {scene_path.name}: {exc}") from None


class FrameRenderer:
    """One loaded scene (with its parameters), ready to render tiles of one frame size.

    Load once, then call :meth:`render_tile` for any tile: no kernel is compiled per tile.
    ``freeze`` replays recorded kernel launches instead of tracing each tile anew
    (``worker.wavefront.WavefrontTracer``); off gives the same bits, slower.
    """

    def __init__(self, scene_path: str | Path, spec: RenderSpec, params: dict[str, str] | None = None,
                 variant: str = "llvm_ad_rgb", threads: int = 0, freeze: bool = True,
                 confine_to: str | Path | None = None):
        from worker.mitsuba_env import init_mitsuba
        mi = init_mitsuba(variant, threads)
        import drjit as dr
        from worker.integrators import pss_guided  # noqa: F401 - registers the integrator

        self.mi, self.dr = mi, dr
        self.spec = spec
        self.params = {k: str(v) for k, v in (params or {}).items()}
        scene_path = Path(scene_path)
        if not scene_path.is_file():
            raise SceneError(f"scene file {scene_path} does not exist")
        try:
            # optimize=False: Mitsuba's shape merging orders the merged shapes (and so the
            # emitters NEE picks from) differently from one load to the next, so two workers
            # loading the same scene would trace different samples from the same seeds.
            if confine_to is None:
                self.scene = mi.load_file(str(scene_path), optimize=False, **self.params)
            else:
                self.scene = _load_confined(mi, Path(confine_to), scene_path, self.params)
        except SceneError:
            raise
        except Exception as exc:  # noqa: BLE001 - Mitsuba raises RuntimeError with the parser's text
            raise SceneError(f"cannot load scene {scene_path.name}: {exc}") from exc
        from worker import live_scenes
        live_scenes.register(self, self.scene)  # other scenes' frozen recordings must see it
        if not self.scene.sensors():
            raise SceneError(f"scene {scene_path.name} has no sensor")
        self.sensor = self.scene.sensors()[0]
        film = self.sensor.film()
        film_w, film_h = (int(v) for v in film.crop_size())  # the film's crop window is the frame
        if spec.resolution is None or tuple(spec.resolution) == (film_w, film_h):
            self.width, self.height = film_w, film_h
        else:
            self.width, self.height = spec.resolution
            self._resize_film(film)
        # What the scene can use (after the resize: the camera's projection follows the film).
        from worker.scene_features import probe
        self.features = probe(mi, self.scene, self.sensor)
        # The film's reconstruction filter: samples are weighed as Mitsuba's film would weigh them.
        from worker.film_filter import FilmFilter
        self.film_filter = FilmFilter.of_film(film)
        from services.film_format import FilmFormat
        self.film_format = FilmFormat.of_film(film)  # the EXR's channels and their type
        self.max_depth = spec.max_depth if spec.max_depth is not None else (_scene_max_depth(self.scene) or 8)
        guiding = spec.guiding
        if spec.integrator == "path":
            self.integrator = mi.load_dict({"type": "path", "max_depth": self.max_depth, "rr_depth": spec.rr_depth})
        else:
            self.integrator = mi.load_dict({
                "type": "pss_guided", "max_depth": self.max_depth, "rr_depth": spec.rr_depth,
                "guided_bounces": guiding.guided_bounces, "dims_per_bounce": guiding.dims_per_bounce,
                "nee_first_bounce": guiding.nee_first_bounce, "emitter_sampling": guiding.emitter_sampling,
                "world_from_bounce": guiding.world_first_bounce, "world_bounces": guiding.world_bounces,
                "world_rr": guiding.world_rr, "world_weight_bound": guiding.world_weight_bound,
                "world_resolution": guiding.world_resolution})
        # The world guide's grid spans the scene's bounding box (one layout for every tile).
        self.world_layout = None
        if spec.guided and guiding.world_guide:
            from worker.guiding.world_guide import GridLayout
            box = self.scene.bbox()
            self.world_layout = GridLayout.for_box(list(box.min), list(box.max), guiding.world_cells)
        self.light_prob = self._light_selection()
        self.sampler = mi.load_dict({"type": "independent"})
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        from worker.wavefront import WavefrontTracer
        self.tracer = WavefrontTracer(self.scene, self.sensor, self.integrator, self.sampler,
                                      (self.width, self.height), freeze=freeze)
        self._freeze = freeze
        self._path_tracer = None  # adaptive guiding's fallback, built on first use
        # The tiles' first-hit channels (worker/aov_pass.py), only where the job asks for them.
        self.aov_pass = None
        if spec.rendered_aovs:
            from worker.aov_pass import AovPass
            self.aov_pass = AovPass(mi, self.scene, self.sensor, self.sampler, (self.width, self.height),
                                    spec.rendered_aovs, self.film_filter, freeze=freeze)
        self._frame_guides: dict = {}  # (seed key, spp) -> the frame's WorldGuide (world_scope frame)

    def _resize_film(self, film) -> None:
        """Set the film's size to the spec's resolution, as if its width and height said so in the
        XML: the camera recomputes its projection from the film (its ``fov_axis`` rule), as when
        the scene loads (a frame of it matches ``mi.render`` of the scene loaded at that size)."""
        size, crop = tuple(int(v) for v in film.size()), tuple(int(v) for v in film.crop_size())
        if crop != size:
            raise SceneError(cropped_film_message((self.width, self.height), crop,
                                                  tuple(int(v) for v in film.crop_offset()), size))
        params = self.mi.traverse(self.sensor)
        params["film.size"] = self.mi.ScalarVector2u(self.width, self.height)
        params.update()

    def path_tracer(self):
        """A tracer with Mitsuba's ``path`` (same max_depth and rr_depth): where adaptive guiding
        finds nothing to guide in a tile, its render iteration needs no guided kernel."""
        if self.spec.integrator == "path":
            return self.tracer
        if self._path_tracer is None:
            from worker.wavefront import WavefrontTracer
            path = self.mi.load_dict({"type": "path", "max_depth": self.max_depth, "rr_depth": self.spec.rr_depth})
            self._path_tracer = WavefrontTracer(self.scene, self.sensor, path, self.sampler,
                                                (self.width, self.height), freeze=self._freeze)
            self._path_tracer.interrupt = self.tracer.interrupt
        return self._path_tracer

    def recording_failed(self) -> bool:
        """Whether a tracer of this renderer could not record its kernel (worker/wavefront.py)."""
        tracers = (self.tracer, self._path_tracer, self.aov_pass.tracer if self.aov_pass else None)
        return any(t is not None and t.recording_failure is not None for t in tracers)

    @contextlib.contextmanager
    def interruptible(self, should_stop):
        """Within the block every wavefront of this renderer (tile passes, the frame's learning
        pass) first asks ``should_stop()``; True raises ``worker.wavefront.WavefrontInterrupted``
        before the launch. The farm worker stops a cancelled job's tile so, within one pass.
        Blocks nest: leaving one restores the check of the block around it."""
        outer = self.tracer.interrupt
        self._set_interrupt(should_stop)
        try:
            yield
        finally:
            self._set_interrupt(outer)

    def _set_interrupt(self, check) -> None:
        # (a path tracer made inside the block copies the check from self.tracer)
        for tracer in (self.tracer, self._path_tracer, self.aov_pass.tracer if self.aov_pass else None):
            if tracer is not None:
                tracer.interrupt = check

    def _light_selection(self):
        """The scene's own emitter selection probabilities where the light guide serves this
        scene (``light_guide`` on, 2 to ``MAX_LIGHTS`` emitters), else None."""
        from worker.guiding.light_guide import MAX_LIGHTS

        count = len(self.scene.emitters())
        if self.world_layout is None or not self.spec.guiding.light_guide or not 2 <= count <= MAX_LIGHTS:
            return None
        prob = np.array(self.scene.pdf_emitter(self.dr.arange(self.mi.UInt32, count)), dtype=np.float64)
        return np.broadcast_to(prob, (count,)).copy()  # a scene of equal weights answers one number

    def new_pixel_sums(self, x0: int, y0: int, width: int, height: int) -> PixelSums:
        """Empty per-pixel sums of a rectangle of the frame, splatting with the film's filter
        unless it is the box (worker/film_filter.py)."""
        if self.film_filter.box:
            return PixelSums(width * height)
        from worker.film_filter import FilteredSums
        return PixelSums(width * height, FilteredSums(self.film_filter, x0, y0, width, height))

    # ------------------------------------------------------------------
    def new_world_guide(self, layout=None):
        """An empty world guide over this scene's grid (or ``layout``: a reused key frame's, whose
        scene box may differ a little from this frame's), with the spec's settings."""
        from worker.guiding.world_guide import ORIENTATIONS, WorldGuide

        guiding = self.spec.guiding
        return WorldGuide(layout or self.world_layout, capacity=guiding.world_cells * ORIENTATIONS,
                          resolution=guiding.world_resolution, alpha=guiding.world_alpha,
                          min_records=guiding.world_min_records, light_prob=self.light_prob,
                          light_mix=guiding.light_mix)

    @property
    def frame_scoped_world(self) -> bool:
        """True when every tile starts from its frame's world guide (``world_scope`` frame) and
        the scene has something to guide (worker/scene_features.py)."""
        return (self.world_layout is not None and self.spec.guiding.world_scope == "frame"
                and not self.features.nothing_to_guide)

    def background_only(self, tile: Tile) -> bool:
        """True when none of the tile's camera rays can reach the scene's box (a pinhole camera's
        frustum test, worker/scene_features.py) and the spec renders such tiles at
        ``background_spp``."""
        features = self.features
        if self.spec.background_spp is None or features.camera_origin is None:
            return False
        from worker.scene_features import corner_directions, frustum_misses_box

        dirs = corner_directions(self.mi, self.sensor, self.width, self.height, tile.x0, tile.y0,
                                 tile.width, tile.height)
        return frustum_misses_box(features.camera_origin, dirs, features.box_corners)

    def frame_guide(self, seed_key: tuple, spp: int | None = None, learn: bool = True, key_frame: bool = False):
        """The frame's world guide (worker/frame_guide.py): the one kept for (seed_key, spp), else
        learnt now and kept (the tiles of a frame come one after another); with ``learn`` False,
        None when none is kept. A ``key_frame``'s guide (GuidingSpec.reuse) learns longer."""
        from worker.frame_guide import learn_frame_guide

        key = (tuple(seed_key), self.spec.spp if spp is None else int(spp))
        guide = self._frame_guides.get(key)
        if guide is None and learn:
            guide = self.keep_frame_guide(seed_key, learn_frame_guide(self, seed_key, key[1], key_frame), key[1])
        return guide

    def load_world_guide(self, blob: bytes):
        """A world guide from its bytes (``WorldGuide.to_bytes``, e.g. the farm's cache), on the
        grid it was learnt on."""
        from worker.guiding.world_guide import WorldGuide

        return self.new_world_guide(WorldGuide.layout_in(blob)).load_bytes(blob)

    def reused_frame_guide(self, seed_key: tuple, key_guide, spp: int | None = None):
        """This frame's world guide seeded by ``key_guide``, its key frame's (GuidingSpec.reuse;
        worker/frame_guide.refresh_frame_guide), kept as the frame's guide like a learnt one."""
        from worker.frame_guide import refresh_frame_guide

        budget = self.spec.spp if spp is None else int(spp)
        key = (tuple(seed_key), budget)
        guide = self._frame_guides.get(key)
        if guide is None:
            guide = self.keep_frame_guide(seed_key, refresh_frame_guide(self, seed_key, budget, key_guide), budget)
        return guide

    def keep_frame_guide(self, seed_key: tuple, guide, spp: int | None = None):
        """Keep ``guide`` as the frame guide of (seed_key, spp), e.g. one read from the farm's
        cache; the last two are kept (each holds about 20 MB)."""
        self._frame_guides[(tuple(seed_key), self.spec.spp if spp is None else int(spp))] = guide
        while len(self._frame_guides) > 2:
            self._frame_guides.pop(next(iter(self._frame_guides)))
        return guide

    def render_tile(self, tile: Tile, seed_key: tuple = ("local", 0), spp: int | None = None,
                    frame_guide=None) -> TileResult:
        """Render ``tile`` from seeds derived from ``seed_key``; ``spp`` overrides the spec's
        budget for this tile (the benchmarks' spp ladder reuses one loaded scene).

        With ``world_scope`` frame the tile samples ``frame_guide`` (a built ``WorldGuide``, e.g.
        from the farm's cache), or else the one :meth:`frame_guide` learns, and adds nothing to it."""
        start = time.perf_counter()
        spec, guiding = self.spec, self.spec.guiding
        budget = spec.spp if spp is None else int(spp)
        if budget < 1:
            raise ValueError(f"spp must be >= 1, got {spp}")
        frame_budget = budget  # the frame's (a background tile takes fewer; its AOVs do not)
        if tile.x0 < 0 or tile.y0 < 0 or tile.x0 + tile.width > self.width or tile.y0 + tile.height > self.height:
            raise SceneError(f"tile {tile} lies outside the {self.width}x{self.height} frame")
        guided = spec.guided
        # Work the scene cannot use (worker/scene_features.py): a frame with nothing to guide, or
        # a tile whose rays can only see the background, renders with Mitsuba's path, the latter
        # at background_spp.
        background = self.background_only(tile)
        if background:
            budget = min(budget, spec.background_spp)
        skip_guiding = guided and (background or self.features.nothing_to_guide)

        forest = world = frame_world = None
        t_frame_guide = 0.0
        world_decision = {}
        native_path = skip_guiding  # (also: world_auto found nothing to guide) Mitsuba's path renders the tile
        if skip_guiding:
            guided = False
        elif self.frame_scoped_world:
            t0 = time.perf_counter()
            # (Without the job's frames, a frame that reuses guides is its own group's key frame.)
            world = frame_world = frame_guide if frame_guide is not None else self.frame_guide(
                seed_key, budget, key_frame=guiding.reuse != "none")
            t_frame_guide = time.perf_counter() - t0  # learning, when this tile was the frame's first
            zero_ratio = world.zero_ratio
            if not world.pays:
                # Most of the frame's unguided samples already find light (worker/frame_guide.py):
                # it renders as the farm preset would, with adaptive first-bounce trees, or, where
                # hardly any sample misses the light, with Mitsuba's path alone.
                # (A frame whose learnt directions measured no gain worth their cost has spent its
                # learning: Mitsuba's path, the cheapest kernel, renders it, never worse.)
                native_path = (zero_ratio is not None and zero_ratio < guiding.trees_zero_ratio) or \
                    frame_world.direction_gain is not None
                world, guiding = None, guiding.model_copy(update={"world_guide": False, "adaptive": True})
                guided = guiding.pss_trees and not native_path
            if guiding.world_auto:
                renders_as = ("path" if native_path else "farm") if world is None else (
                    "relay" if world.directions else "lights")
                world_decision = {"renders_as": renders_as, "world_zero_ratio": zero_ratio}
                if frame_world.light_gain is not None:
                    world_decision["light_gain"] = frame_world.light_gain
                if frame_world.direction_gain is not None:  # the directions' measured efficiency
                    world_decision.update(direction_gain=frame_world.direction_gain,
                                          direction_cost=frame_world.direction_cost)
            if guiding.reuse != "none":  # drawn from its key frame's guide (refreshed), or its own
                world_decision["world_guide_reused"] = frame_world.reused
        elif self.world_layout is not None and guided:
            world = self.new_world_guide()
        if self.features.skips:
            world_decision["scene_skips"] = self.features.skips
        plan = plan_iterations(budget, guiding if guided else None, spec.learning_basis_spp(budget))

        # Guiding regions: R x R pixel squares of the tile, row-major; one tree each.
        R = guiding.region_size
        regions_x = math.ceil(tile.width / R)
        pixels = tile.width * tile.height
        pixel_region, num_regions = pixel_regions(tile.width, tile.height, R)
        region_pixels = np.bincount(pixel_region, minlength=num_regions)

        def per_region(values: np.ndarray, spp: int) -> np.ndarray:
            """Sums over each region of per-sample values ordered by pixel (``pixels * spp``)."""
            per_pixel = values.reshape(pixels, spp).sum(axis=1, dtype=np.float64)
            return np.bincount(pixel_region, weights=per_pixel, minlength=num_regions)

        use_trees_spec = guided and guiding.pss_trees
        if use_trees_spec:
            from worker.guiding import KDForest
            forest = KDForest(num_trees=num_regions, dims=guiding.dims, max_depth=guiding.max_tree_depth,
                              split_threshold=guiding.split_threshold,
                              count_zero_records=guiding.split_on == "records")

        pixel_sums = [self.new_pixel_sums(tile.x0, tile.y0, tile.width, tile.height) for _ in plan]
        adaptive = guided and guiding.adaptive and sum(it.collect for it in plan) >= 2
        decision = None            # adaptive guiding's choice, made before the render iteration
        guided_trees = None        # (regions,) bool: trees the current iteration draws from (None: all)
        nonfinite = np.zeros(num_regions, dtype=np.int64)
        max_weight = np.zeros(num_regions)  # largest 1/q(u) drawn: bounded by 1 / (1 - guide_prob)
        iteration_stats = []
        t_compile = t_render = t_tree = t_world = kernels = 0.0

        # A frame world_auto sends to Mitsuba's path renders every iteration with it.
        frame_tracer = self.path_tracer() if native_path else self.tracer
        # Adaptive sampling (worker/adaptive_sampling.py): not for a tile of background only.
        adaptive_sampling = spec.noise_threshold is not None and not background
        adaptive_result, t_adaptive = None, 0.0
        for it_index, iteration in enumerate(plan):
            tracer, use_trees, use_world = frame_tracer, use_trees_spec, world is not None
            if adaptive and iteration.final:
                # Compare the uniform first iteration with the last (guided) collection iteration.
                last_collect = max(i for i, it in enumerate(plan) if it.collect)
                decision = decide(pixel_sums[0], pixel_sums[last_collect], pixel_region, num_regions,
                                  guiding.adaptive_cost)
                guided_trees = decision.guide
                if not guided_trees.any():
                    tracer, use_trees, use_world = self.path_tracer(), False, False
            counts = {k: np.zeros(num_regions, dtype=np.int64) for k in ("samples", "zero", "nee", "nee_zero")}
            records = np.zeros(num_regions)
            # World-guide records take K slots a sample: collection wavefronts are smaller.
            # A frame's guide is used as it is: it learnt from every pixel of the frame, and the
            # tile's own records changed the per-sample gain by 0.001 on veach-ajar (2.978 vs
            # 2.977) for 10% of the time (BENCHMARKS.md).
            collect_world = use_world and iteration.collect and not self.frame_scoped_world
            limit = MAX_RECORD_WAVEFRONT if collect_world else MAX_WAVEFRONT
            # Adaptive sampling: the render iteration first gives every pixel min_spp samples (its
            # own: the error estimate needs its variance), then adaptive passes give the rest to
            # the regions still too noisy (below).
            first_spp = iteration.spp
            if adaptive_sampling and iteration.final:
                first_spp = min(iteration.spp, spec.adaptive_min_spp(budget))

            def trace_rectangle(x0: int, y0: int, w: int, h: int, n: int, seed: int):
                """n samples a pixel of a rectangle of the tile (tile coordinates; the whole tile
                in the iteration's own passes, a row of regions in adaptive sampling's), drawn with
                this iteration's sampler. NaN/Inf estimates are replaced by 0 and counted, never
                written or recorded; the per-region counts are added. Returns (the trace's output,
                each sample's region, the guided numbers or None)."""
                nonlocal t_compile, t_render, kernels, t_tree
                rect_region = pixel_region if (w, h) == (tile.width, tile.height) else \
                    pixel_region.reshape(tile.height, tile.width)[y0:y0 + h, x0:x0 + w].ravel()
                # Samples are ordered by pixel: per-pixel sums are row sums of (pixels, n) views.
                lane_region = np.repeat(rect_region, n)
                u = w_guided = None
                if use_trees:
                    t0 = time.perf_counter()
                    u, w_guided = draw_guided(forest, lane_region, guiding.dims, guiding.guide_prob, seed,
                                              guided_trees)
                    np.maximum.at(max_weight, rect_region, w_guided.reshape(len(rect_region), n).max(axis=1))
                    t_tree += time.perf_counter() - t0
                lane_alpha = None
                if use_world and guided_trees is not None:  # adaptive: regions that did not gain
                    lane_alpha = guided_trees[lane_region].astype(np.float32)
                elif use_world and adaptive and it_index == 0:
                    # Adaptive guiding measures the uniform first iteration against a guided one:
                    # a guide learnt before the tile (world_scope frame) sits this one out.
                    lane_alpha = np.zeros(len(lane_region), np.float32)
                lane_pixel = None
                if use_world and it_index > 0:  # guide-driven Russian roulette: the region's mean so far
                    lane_pixel = region_so_far[lane_region].astype(np.float32)
                out = tracer.trace(tile.x0 + x0, tile.y0 + y0, w, h, n, seed & 0xFFFFFFFF, u, w_guided,
                                   world.arrays if use_world else None, lane_alpha, collect_world, lane_pixel)
                t_compile += out.compile_s
                t_render += out.kernel_s - out.compile_s
                kernels += out.kernels_compiled
                bad = ~(np.isfinite(out.rgb).all(axis=1) & np.isfinite(out.record))
                if bad.any():
                    out.rgb[bad] = 0.0
                    out.record[bad] = 0.0
                    nonfinite[:] += np.bincount(lane_region[bad], minlength=num_regions)
                counts["samples"] += n * np.bincount(rect_region, minlength=num_regions)
                for name, values in (("zero", out.zero_path), ("nee", out.nee_count), ("nee_zero", out.nee_zero)):
                    counts[name] += np.bincount(lane_region, weights=values, minlength=num_regions).astype(np.int64)
                return out, lane_region, u

            passes = max(1, math.ceil(pixels * first_spp / limit))
            for pass_index, pass_spp in enumerate(split_spp(first_spp, passes)):
                if pass_spp == 0:
                    continue
                seed = derive_seed(*seed_key, tile.index, it_index, pass_index)
                out, tree_ids, u = trace_rectangle(0, 0, tile.width, tile.height, pass_spp, seed)

                if iteration.collect and forest is not None:
                    t0 = time.perf_counter()
                    forest.collect(tree_ids, u, out.record)
                    records += per_region(out.record, pass_spp)
                    t_tree += time.perf_counter() - t0
                if collect_world:
                    t0 = time.perf_counter()
                    world.add(*out.world_records)
                    t_world += time.perf_counter() - t0
                # Every iteration's pixels are summed, whether or not they reach the image:
                # the per-sample error of each iteration is reported (and adaptive guiding
                # compares them).
                pixel_sums[it_index].add(out.rgb, pass_spp, out.film_offset, out.alpha)
            if adaptive_sampling and iteration.final and iteration.spp > first_spp:
                t0 = time.perf_counter()

                def trace_adaptive(x0, y0, w, h, n, wavefront):
                    seed = derive_seed(*seed_key, tile.index, it_index, "adaptive", wavefront)
                    return trace_rectangle(x0, y0, w, h, n, seed)[0]

                from worker.adaptive_sampling import sample_adaptively
                adaptive_result = sample_adaptively(
                    pixel_sums[it_index], iteration.spp - first_spp, tile.width, tile.height, R, pixel_region,
                    num_regions, spec.noise_threshold, trace_adaptive, MAX_WAVEFRONT)
                t_adaptive += time.perf_counter() - t0
            if iteration.collect and forest is not None:
                t0 = time.perf_counter()
                forest.update()
                t_tree += time.perf_counter() - t0
            if iteration.collect and world is not None:
                t0 = time.perf_counter()
                if collect_world:
                    world.build()
                t_world += time.perf_counter() - t0
                # Each region's mean luminance over the iterations so far (the pixel value the
                # guide-driven Russian roulette compares a path's expected contribution with).
                done = pixel_sums[:it_index + 1]
                pixel_lum = sum(ps.rgb for ps in done) @ LUMINANCE / max(sum(ps.count for ps in done), 1)
                region_so_far = region_mean_luminance(pixel_lum, pixel_region, num_regions)
            # What drew this iteration's samples, per region: the first guided iteration has
            # empty trees (uniform); adaptive guiding may switch trees off or use Mitsuba's path.
            if tracer is not self.tracer:
                samplers = ["path"] * num_regions
            elif not guided or it_index == 0:
                samplers = ["uniform"] * num_regions
            else:
                samplers = ["guided" if guided_trees is None or guided_trees[r] else "uniform"
                            for r in range(num_regions)]
            iteration_stats.append((iteration, counts, records, samplers))

        # ----------------- Pixels -----------------
        # The frame's learning samples that reach the image (worker/frame_guide.image_share) join
        # the tile's own with fixed weights, as its iterations do under combine "all": each
        # weighs its LearntImage.sample_weight (1, or less for a directional frame's). A tile
        # of Mitsuba's path alone has one iteration: "all" is "last" there.
        image_mode = guiding.combine if guided else "all"
        image_sums = pixel_sums
        learnt = frame_world.learning_image if frame_world is not None else None
        if learnt is not None and image_mode == "all":
            frame_pixels = (np.arange(tile.y0, tile.y0 + tile.height)[:, None] * self.width
                            + np.arange(tile.x0, tile.x0 + tile.width)).ravel()
            image_sums = [learnt.pixel_sums(frame_pixels, tile, self.film_filter)] + pixel_sums
        if guiding.world_auto and frame_world is not None:
            world_decision["learning_spp_in_image"] = learnt.count if image_sums is not pixel_sums else 0
        mean, variance, spp_image = combine(image_sums, image_mode, pixel_region, num_regions)
        h, w_ = tile.height, tile.width
        # What the compositor adds up: the film filter's weighted sums over the tile and its
        # margin (the box filter: the pixel means, weight 1), and the tile's own estimate of its
        # pixels from them (its samples only; the frame's pixel also has its neighbours').
        if self.film_filter.box:
            rgb_sum, weight_sum = mean.reshape(h, w_, 3), np.ones((h, w_))
            alpha_sum = combine_alpha(image_sums, image_mode, pixel_region, num_regions).reshape(h, w_)
            rgb_img, alpha_img = rgb_sum.astype(np.float32), alpha_sum.astype(np.float32)
        else:
            rgb_sum, alpha_sum, weight_sum = combine_filtered(image_sums, image_mode, pixel_region, num_regions, w_, h)
            m = self.film_filter.margin
            inside = (slice(m, m + h), slice(m, m + w_))
            rgb_img = develop(rgb_sum[inside], weight_sum[inside]).astype(np.float32)
            alpha_img = develop(alpha_sum[inside], weight_sum[inside]).astype(np.float32)
        # Each iteration's relative variance per sample in each region (mean over its pixels of
        # the per-sample variance, over the region's squared mean luminance in the image; see
        # worker/adaptive.py for why the region's mean): what one sample of that iteration's
        # sampler costs. Uniform first iteration / guided render iteration = what guiding
        # bought per sample.
        region_mean = region_mean_luminance(mean @ LUMINANCE, pixel_region, num_regions)
        safe_pixels = np.maximum(region_pixels, 1)
        error_per_sample = [region_errors(sums, region_mean, pixel_region, num_regions) / safe_pixels
                            if sums.count >= 2 else None for sums in pixel_sums]

        # ----------------- Statistics per guiding region -----------------
        native = spec.integrator == "path"
        regions = []
        for r in range(num_regions):
            ry, rx = divmod(r, regions_x)
            per_iteration = []
            for (iteration, counts, records, samplers), errors in zip(iteration_stats, error_per_sample):
                samples = int(counts["samples"][r])
                nee, zero, nee_zero = int(counts["nee"][r]), int(counts["zero"][r]), int(counts["nee_zero"][r])
                # Mitsuba's path reports no path statistics.
                unmeasured = native or samplers[r] == "path" or samples == 0
                per_iteration.append({
                    "spp": iteration.spp, "collect": iteration.collect, "final": iteration.final,
                    "samples": samples, "sampler": "path" if native else samplers[r],
                    # The paper's statistic: full paths that bring back nothing plus occluded
                    # NEE sub-paths, over all full paths and NEE sub-paths. None: not measured.
                    "zero_radiance_ratio": None if unmeasured else (zero + nee_zero) / (samples + nee),
                    "zero_path_ratio": None if unmeasured else zero / samples,
                    "relvar_per_sample": None if errors is None else float(errors[r]),
                    "record_sum": float(records[r]),
                })
            region = {
                "region": r,
                "x0": tile.x0 + rx * R, "y0": tile.y0 + ry * R,
                "width": min(R, tile.width - rx * R), "height": min(R, tile.height - ry * R),
                "iterations": per_iteration,
                "zero_radiance_ratio_per_iteration": [it["zero_radiance_ratio"] for it in per_iteration],
                "nonfinite": int(nonfinite[r]),
                "max_guided_weight": float(max_weight[r]) if guided else None,
                "tree": forest.stats(r) if forest is not None else None,
                # Adaptive sampling: samples per pixel the region took beyond min_spp, and the
                # relative standard error it stopped at (worker/adaptive_sampling.py).
                "adaptive_sampling": None if adaptive_result is None else {
                    "added_spp": int(adaptive_result.added_spp[r]),
                    "relative_error": float(adaptive_result.relative_error[r])},
                # Adaptive guiding: the measured relative variance per sample (summed over the
                # region's pixels) of the uniform and the guided collection iteration, and
                # whether the region kept its tree (worker/adaptive.py).
                "adaptive": None if decision is None else {
                    "guided": bool(decision.guide[r]),
                    "error_uniform": float(decision.error_uniform[r]),
                    "error_guided": float(decision.error_guided[r])},
            }
            regions.append(region)

        # The AOVs: their own pass, after the beauty's (worker/aov_pass.py).
        aov_sums, t_aov = None, 0.0
        if self.aov_pass is not None:
            t0 = time.perf_counter()
            aov_sums = self.aov_pass.render(tile, spec.aov_samples(frame_budget), seed_key)
            t_aov = time.perf_counter() - t0

        # The film filter's splat (none with the box filter; the learning pass's is in frame_guide_s).
        t_filter = sum(sums.filtered.seconds for sums in pixel_sums if sums.filtered is not None)
        timings = {"compile_s": t_compile, "render_s": t_render, "tree_s": t_tree, "world_guide_s": t_world,
                   "frame_guide_s": t_frame_guide, "filter_s": t_filter, "aov_s": t_aov,
                   "film_filter": self.film_filter.name,
                   "film_pixel_format": self.film_format.pixel_format,
                   "film_component_format": self.film_format.component_format,
                   "total_s": time.perf_counter() - start, "kernels_compiled": int(kernels),
                   "samples": int(sum(int(c["samples"].sum()) for _, c, _, _ in iteration_stats)),
                   "background_only": background,
                   # Dr.Jit could not record this scene's kernel: traced anew per wavefront (slower).
                   "kernel_unrecorded": self.recording_failed()}
        if adaptive_result is not None:
            timings.update(adaptive_s=t_adaptive, adaptive_passes=adaptive_result.passes)
        timings.update(world_decision)
        if world is not None:  # counts, in the same flat dict (the compositor sums what it knows)
            # (A frame's guide counts its records once, in the frame's own timings, not per tile.)
            timings.update(world_records=0 if self.frame_scoped_world else int(world.records),
                           world_learnt_cells=world.learnt_cells)
        spp_pixels = np.broadcast_to(np.asarray(spp_image, dtype=np.uint32), (h * w_,)).reshape(h, w_)
        return TileResult(tile=tile, rgb=rgb_img, spp=spp_pixels.copy(),
                          variance=variance.reshape(h, w_).astype(np.float32), regions=regions, timings=timings,
                          rgb_sum=rgb_sum.astype(np.float32), weight_sum=weight_sum.astype(np.float32),
                          margin=self.film_filter.margin, alpha=alpha_img, alpha_sum=alpha_sum.astype(np.float32),
                          **({} if aov_sums is None else {
                              "aov_channels": self.aov_pass.channels, "aov_sum": aov_sums.values.astype(np.float32),
                              "aov_weight_sum": aov_sums.weight.astype(np.float32)}))

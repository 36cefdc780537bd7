"""A loaded scene that renders any tile of its frame: the ``FrameRenderer``.

Load a scene once (with its parameters and the job's resolution), then render tile after tile
with no kernel compiled per tile. A tile renders in four steps, each a module of its own:

1. its plan (worker/engine/tile_plan.py): Mitsuba's path, the first-bounce trees, or the relay with the
   frame's world guide, learnt by the frame's learning pass (worker/engine/frame_guide.py) when this
   is the frame's first tile on this worker;
2. its guided collect/render iterations over its guiding regions (worker/engine/tile_iterations.py);
3. its pixels from the iterations that reach the image (worker/engine/tile_pixels.py);
4. its per-region statistics (worker/engine/region_stats.py), then its AOVs (worker/engine/aov_pass.py).

Everything random is seeded from (job, frame, tile, iteration, pass) (worker/engine/sample_layout.py),
so the same tile gives the same bytes on any worker, in any order, after any retry.
"""

from __future__ import annotations

import contextlib
import re
import time
from pathlib import Path

import numpy as np

from services.render_spec import RenderSpec, Tile, cropped_film_message
from services.tile_result import TileResult
from worker.engine.accumulate import PixelSums
from worker.engine.region_stats import errors_per_sample, region_statistics
from worker.engine.sample_layout import TileRegions
from worker.engine.tile_iterations import TileIterations
from worker.engine.tile_pixels import combine_tile_pixels
from worker.engine.tile_plan import plan_tile


class SceneError(ValueError):
    """The scene cannot be loaded or rendered as asked; the message says why."""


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
    (``worker.engine.wavefront.WavefrontTracer``); off gives the same bits, slower.
    """

    def __init__(self, scene_path: str | Path, spec: RenderSpec, params: dict[str, str] | None = None,
                 variant: str = "llvm_ad_rgb", threads: int = 0, freeze: bool = True,
                 confine_to: str | Path | None = None):
        from worker.engine.mitsuba_env import init_mitsuba
        mi = init_mitsuba(variant, threads)
        import drjit as dr
        from worker.engine.integrators import pss_guided  # noqa: F401 - registers the integrator

        self.mi, self.dr = mi, dr
        self.spec = spec
        self.params = {k: str(v) for k, v in (params or {}).items()}
        self.scene = self._load(Path(scene_path), confine_to)
        from worker.engine import live_scenes
        live_scenes.register(self, self.scene)  # other scenes' frozen recordings must see it
        if not self.scene.sensors():
            raise SceneError(f"scene {Path(scene_path).name} has no sensor")
        self.sensor = self.scene.sensors()[0]
        film = self._frame_film()
        # What the scene can use (after the resize: the camera's projection follows the film).
        from worker.engine.scene_features import probe
        self.features = probe(mi, self.scene, self.sensor)
        # The film's reconstruction filter: samples are weighed as Mitsuba's film would weigh them.
        from worker.engine.film_filter import FilmFilter
        self.film_filter = FilmFilter.of_film(film)
        from services.film_format import FilmFormat
        self.film_format = FilmFormat.of_film(film)  # the EXR's channels and their type
        self.max_depth = spec.max_depth if spec.max_depth is not None else (_scene_max_depth(self.scene) or 8)
        self.integrator = self._integrator()
        self.world_layout = self._world_layout() if spec.guided and spec.guiding.world_guide else None
        self.light_prob = self._light_selection()
        self.sampler = mi.load_dict({"type": "independent"})
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        from worker.engine.wavefront import WavefrontTracer
        self.tracer = WavefrontTracer(self.scene, self.sensor, self.integrator, self.sampler,
                                      (self.width, self.height), freeze=freeze)
        self._freeze = freeze
        self._path_tracer = None  # adaptive guiding's fallback, built on first use
        # The tiles' first-hit channels (worker/engine/aov_pass.py), only where the job asks for them.
        self.aov_pass = None
        if spec.rendered_aovs:
            from worker.engine.aov_pass import AovPass
            self.aov_pass = AovPass(mi, self.scene, self.sensor, self.sampler, (self.width, self.height),
                                    spec.rendered_aovs, self.film_filter, freeze=freeze)
        self._frame_guides: dict = {}  # (seed key, spp) -> the frame's LearntFrame (world_scope frame)

    def _load(self, scene_path: Path, confine_to):
        """The scene, loaded with the job's parameters (only its upload's files with ``confine_to``)."""
        if not scene_path.is_file():
            raise SceneError(f"scene file {scene_path} does not exist")
        try:
            # optimize=False: Mitsuba's shape merging orders the merged shapes (and so the
            # emitters NEE picks from) differently from one load to the next, so two workers
            # loading the same scene would trace different samples from the same seeds.
            if confine_to is None:
                return self.mi.load_file(str(scene_path), optimize=False, **self.params)
            return _load_confined(self.mi, Path(confine_to), scene_path, self.params)
        except SceneError:
            raise
        except Exception as exc:  # noqa: BLE001 - Mitsuba raises RuntimeError with the parser's text
            raise SceneError(f"cannot load scene {scene_path.name}: {exc}") from exc

    def _frame_film(self):
        """The sensor's film, resized to the spec's resolution if it asks for another; sets the
        frame's width and height (the film's crop window is the frame)."""
        film = self.sensor.film()
        film_w, film_h = (int(v) for v in film.crop_size())
        resolution = self.spec.resolution
        if resolution is None or tuple(resolution) == (film_w, film_h):
            self.width, self.height = film_w, film_h
        else:
            self.width, self.height = resolution
            self._resize_film(film)
        return film

    def _world_layout(self):
        """The world guide's grid (one layout for every tile of the frame): over where the camera's
        paths go (``world_extent`` paths, worker/engine/path_extent.py) or the scene's box."""
        from worker.engine.guiding.world_guide import GridLayout

        box = self.scene.bbox()
        lo, hi = list(box.min), list(box.max)
        # (A scene with nothing to guide renders with Mitsuba's path: the probe would be wasted.)
        if self.spec.guiding.world_extent == "paths" and not self.features.nothing_to_guide:
            from worker.engine.path_extent import path_vertices, trimmed_box

            trimmed = trimmed_box(path_vertices(self.mi, self.dr, self.scene, self.sensor), lo, hi)
            if trimmed is not None:
                lo, hi = trimmed
        return GridLayout.for_box(lo, hi, self.spec.guiding.world_cells)

    def _integrator(self):
        """Mitsuba's path for a ``path`` job, else the guided kernel with the spec's knobs."""
        spec, guiding = self.spec, self.spec.guiding
        if spec.integrator == "path":
            return self.mi.load_dict({"type": "path", "max_depth": self.max_depth, "rr_depth": spec.rr_depth})
        return self.mi.load_dict({
            "type": "pss_guided", "max_depth": self.max_depth, "rr_depth": spec.rr_depth,
            "guided_bounces": guiding.guided_bounces, "dims_per_bounce": guiding.dims_per_bounce,
            "nee_first_bounce": guiding.nee_first_bounce, "emitter_sampling": guiding.emitter_sampling,
            "world_from_bounce": guiding.world_first_bounce, "world_bounces": guiding.world_bounces,
            "world_rr": guiding.world_rr, "world_weight_bound": guiding.world_weight_bound,
            "world_resolution": guiding.world_resolution})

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
            from worker.engine.wavefront import WavefrontTracer
            path = self.mi.load_dict({"type": "path", "max_depth": self.max_depth, "rr_depth": self.spec.rr_depth})
            self._path_tracer = WavefrontTracer(self.scene, self.sensor, path, self.sampler,
                                                (self.width, self.height), freeze=self._freeze)
            self._path_tracer.interrupt = self.tracer.interrupt
        return self._path_tracer

    def recording_failed(self) -> bool:
        """Whether a tracer of this renderer could not record its kernel (worker/engine/wavefront.py)."""
        tracers = (self.tracer, self._path_tracer, self.aov_pass.tracer if self.aov_pass else None)
        return any(t is not None and t.recording_failure is not None for t in tracers)

    @contextlib.contextmanager
    def interruptible(self, should_stop):
        """Within the block every wavefront of this renderer (tile passes, the frame's learning
        pass) first asks ``should_stop()``; True raises ``worker.engine.wavefront.WavefrontInterrupted``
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
        from worker.engine.guiding.light_guide import MAX_LIGHTS

        count = len(self.scene.emitters())
        if self.world_layout is None or not self.spec.guiding.light_guide or not 2 <= count <= MAX_LIGHTS:
            return None
        prob = np.array(self.scene.pdf_emitter(self.dr.arange(self.mi.UInt32, count)), dtype=np.float64)
        return np.broadcast_to(prob, (count,)).copy()  # a scene of equal weights answers one number

    def new_pixel_sums(self, x0: int, y0: int, width: int, height: int) -> PixelSums:
        """Empty per-pixel sums of a rectangle of the frame, splatting with the film's filter
        unless it is the box (worker/engine/film_filter.py)."""
        if self.film_filter.box:
            return PixelSums(width * height)
        from worker.engine.film_filter import FilteredSums
        return PixelSums(width * height, FilteredSums(self.film_filter, x0, y0, width, height))

    # ------------------------------------------------------------------
    def new_world_guide(self, layout=None):
        """An empty world guide over this scene's grid (or ``layout``: a reused key frame's, whose
        scene box may differ a little from this frame's), with the spec's settings."""
        from worker.engine.guiding.world_guide import ORIENTATIONS, WorldGuide

        guiding = self.spec.guiding
        return WorldGuide(layout or self.world_layout, capacity=guiding.world_cells * ORIENTATIONS,
                          resolution=guiding.world_resolution, alpha=guiding.world_alpha,
                          min_records=guiding.world_min_records, light_prob=self.light_prob,
                          light_mix=guiding.light_mix)

    @property
    def frame_scoped_world(self) -> bool:
        """True when every tile starts from its frame's world guide (``world_scope`` frame) and
        the scene has something to guide (worker/engine/scene_features.py)."""
        return (self.world_layout is not None and self.spec.guiding.world_scope == "frame"
                and not self.features.nothing_to_guide)

    def background_only(self, tile: Tile) -> bool:
        """True when none of the tile's camera rays can reach the scene's box (a pinhole camera's
        frustum test, worker/engine/scene_features.py) and the spec renders such tiles at
        ``background_spp``."""
        features = self.features
        if self.spec.background_spp is None or features.camera_origin is None:
            return False
        from worker.engine.scene_features import corner_directions, frustum_misses_box

        dirs = corner_directions(self.mi, self.sensor, self.width, self.height, tile.x0, tile.y0,
                                 tile.width, tile.height)
        return frustum_misses_box(features.camera_origin, dirs, features.box_corners)

    def frame_guide(self, seed_key: tuple, spp: int | None = None, learn: bool = True, key_frame: bool = False):
        """The frame's world guide (worker/engine/frame_guide.py): the one kept for (seed_key, spp), else
        learnt now and kept (the tiles of a frame come one after another); with ``learn`` False,
        None when none is kept. A ``key_frame``'s guide (GuidingSpec.reuse) learns longer."""
        from worker.engine.frame_guide import learn_frame_guide

        key = (tuple(seed_key), self.spec.spp if spp is None else int(spp))
        guide = self._frame_guides.get(key)
        if guide is None and learn:
            guide = self.keep_frame_guide(seed_key, learn_frame_guide(self, seed_key, key[1], key_frame), key[1])
        return guide

    def load_frame_guide(self, blob: bytes):
        """A frame's learnt guide from its bytes (``LearntFrame.to_bytes``, e.g. the farm's
        cache), on the grid it was learnt on."""
        from worker.engine.learnt_frame import LearntFrame

        return LearntFrame.from_bytes(self.new_world_guide(LearntFrame.layout_in(blob)), blob)

    def reused_frame_guide(self, seed_key: tuple, key_frame, spp: int | None = None):
        """This frame's learnt guide seeded by ``key_frame``, its key frame's (GuidingSpec.reuse;
        worker/engine/frame_guide.refresh_frame_guide), kept as the frame's guide like a learnt one."""
        from worker.engine.frame_guide import refresh_frame_guide

        budget = self.spec.spp if spp is None else int(spp)
        key = (tuple(seed_key), budget)
        guide = self._frame_guides.get(key)
        if guide is None:
            guide = self.keep_frame_guide(seed_key, refresh_frame_guide(self, seed_key, budget, key_frame), budget)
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
        budget = self.spec.spp if spp is None else int(spp)
        if budget < 1:
            raise ValueError(f"spp must be >= 1, got {spp}")
        if tile.x0 < 0 or tile.y0 < 0 or tile.x0 + tile.width > self.width or tile.y0 + tile.height > self.height:
            raise SceneError(f"tile {tile} lies outside the {self.width}x{self.height} frame")
        plan = plan_tile(self, tile, seed_key, budget, frame_guide)
        regions = TileRegions(tile.width, tile.height, plan.guiding.region_size)
        iterations = TileIterations(self, tile, plan, regions, seed_key).run()
        pixels = combine_tile_pixels(self, tile, plan, iterations.pixel_sums, regions)
        if plan.guiding.world_auto and plan.frame is not None:
            plan.report["learning_spp_in_image"] = pixels.learning_spp_in_image
        errors = errors_per_sample(iterations.pixel_sums, pixels.mean, regions)
        stats = region_statistics(tile, regions, iterations, errors, native=self.spec.integrator == "path")
        # The AOVs: their own pass, after the beauty's (worker/engine/aov_pass.py).
        aov_sums, t_aov = None, 0.0
        if self.aov_pass is not None:
            t0 = time.perf_counter()
            aov_sums = self.aov_pass.render(tile, self.spec.aov_samples(plan.frame_budget), seed_key)
            t_aov = time.perf_counter() - t0
        timings = self._tile_timings(plan, iterations, t_aov, time.perf_counter() - start)
        return TileResult(tile=tile, rgb=pixels.rgb, spp=pixels.spp, variance=pixels.variance, regions=stats,
                          timings=timings, rgb_sum=pixels.rgb_sum, weight_sum=pixels.weight_sum,
                          margin=self.film_filter.margin, alpha=pixels.alpha, alpha_sum=pixels.alpha_sum,
                          **({} if aov_sums is None else {
                              "aov_channels": self.aov_pass.channels, "aov_sum": aov_sums.values.astype(np.float32),
                              "aov_weight_sum": aov_sums.weight.astype(np.float32)}))

    def _tile_timings(self, plan, iterations, aov_s: float, total_s: float) -> dict:
        """The tile's timings and counts, one flat dict (the compositor sums what it knows)."""
        spent = iterations.timings
        # The film filter's splat (none with the box filter; the learning pass's is in frame_guide_s).
        filter_s = sum(sums.filtered.seconds for sums in iterations.pixel_sums if sums.filtered is not None)
        timings = {"compile_s": spent.compile_s, "render_s": spent.render_s, "tree_s": spent.tree_s,
                   "world_guide_s": spent.world_guide_s, "frame_guide_s": plan.frame_guide_s,
                   "filter_s": filter_s, "aov_s": aov_s, "film_filter": self.film_filter.name,
                   "film_pixel_format": self.film_format.pixel_format,
                   "film_component_format": self.film_format.component_format,
                   "total_s": total_s, "kernels_compiled": int(spent.kernels),
                   "samples": iterations.samples, "background_only": plan.background,
                   # Dr.Jit could not record this scene's kernel: traced anew per wavefront (slower).
                   "kernel_unrecorded": self.recording_failed()}
        if iterations.adaptive_result is not None:
            timings.update(adaptive_s=spent.adaptive_s, adaptive_passes=iterations.adaptive_result.passes)
        timings.update(plan.report)
        if plan.world is not None:
            # (A frame's guide counts its records once, in the frame's own timings, not per tile.)
            timings.update(world_records=0 if self.frame_scoped_world else int(plan.world.records),
                           world_learnt_cells=plan.world.learnt_cells)
        return timings

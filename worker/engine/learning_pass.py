"""A frame's learning pass as iterations of parts: what one worker, or several, traces, and how it merges.

The learning pass (worker/engine/frame_guide.py) traces the whole frame in a few doubling
iterations, each drawn from the guide built from every iteration before it. Here each
iteration is split into **parts**: blocks of ``PART_ROWS`` rows of the frame, fixed by the
frame's height alone, never by the number of workers. A part's result (:class:`LearningPart`)
is a pure function of the pass's state before the iteration and the part's rows (its seeds
come from the pass's seed key and the part's place):

- the records it adds to the guide: the sums per cell and bin of a ``WorldGuide`` of its own
  (:class:`WorldDelta`: only the entries it changed);
- its pixels' luminance sums (the guide-driven roulette of the next iteration reads the regions'
  means), the first iteration's zero-radiance counts, and in the iteration that measures the light
  guide its pixels' ``GainMeter`` sums;
- its pixels' samples (``PixelSums`` of its rows, the film filter's margin included, and of the
  measuring iteration the lanes that selected emitters with the guide): what reaches the image.

:meth:`LearningPass.merge` adds an iteration's parts to the pass's state **in part order**,
whoever traced them and in whatever order they came, then makes that iteration's decisions
(the zero ratio, the light gain) and builds the guide, as a single learner always did. So the
frame's guide is the same bits whether one worker traced every part or several workers shared
them (worker/farm/shared_frame_guide.py): addition is done in one fixed order, and each part
from zero. The pixels' samples are needed only at the end, for the learning image
(``frame_guide.finish_learning``), so a farm moves them once, to the worker that finishes the pass.

The records' clamp (``WorldGuide.add``: at a quantile of each wavefront's lit records) is
taken per wavefront of a part, so it needs nothing global.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass, replace

import numpy as np

from worker.engine.accumulate import LUMINANCE, PixelSums
from worker.engine.adaptive import region_mean_luminance
from worker.engine.guiding.gain_meter import GainMeter
from worker.engine.learnt_frame import LearntFrame
from worker.engine.sample_layout import (MAX_RECORD_WAVEFRONT, derive_seed, half_of_lanes, half_of_lanes_spp,
                                         pixel_regions, split_spp)

def learn_schedule(total_spp: int) -> list[int]:
    """Doubling iterations summing to ``total_spp``, about three of them: the first takes a
    seventh, each next one twice as much, the last also what a further doubling would not fit
    (8 -> [1, 2, 5], 32 -> [4, 8, 20]). Every iteration costs a build of the guide and its own
    small wavefronts (at 128x128 and 32 spp, five iterations from 1 spp spent half of the
    learning time on the host), and the guide of a seventh of the samples is already a fair
    one to draw the next from."""
    if total_spp < 1:
        return []
    schedule, spp = [], max(1, total_spp // 7)
    while sum(schedule) + spp + 2 * spp <= total_spp:
        schedule.append(spp)
        spp *= 2
    schedule.append(total_spp - sum(schedule))
    return schedule


def measured_schedule(total_spp: int) -> list[int]:
    """The schedule when the first iteration decides whether the frame needs the guide
    (``world_auto``): 1 spp to measure (the frame's zero-radiance ratio needs no more: 1 spp of
    128x128 pixels puts its standard error under 0.5%), then :func:`learn_schedule` of the rest
    (128 -> [1, 18, 36, 73] instead of [18, 36, 74]: a frame that drops the guide pays for one
    sample per pixel, not for 18)."""
    return [1] + learn_schedule(total_spp - 1) if total_spp >= 2 else learn_schedule(total_spp)


def learn_spp(spec_spp: int, fraction: float) -> int:
    """Samples per pixel of the learning pass for a frame of ``spec_spp``."""
    return max(1, round(spec_spp * fraction))


@dataclass
class LearningSamples:
    """The samples of a learning pass that :func:`image_share` chooses from (the middle
    iterations pooled: at 1920x1080 one PixelSums is 66 MB)."""
    first: PixelSums | None = None     # the unguided first iteration
    guided: PixelSums | None = None    # the iterations after it, before the measuring one
    measured: PixelSums | None = None  # the iteration that measured the light guide, every lane
    # ... and of it the lanes that selected emitters with the guide (not as the scene does),
    # the same number from every pixel.
    measured_with_guide: PixelSums | None = None
    # The pass that measured a directional frame's guide (_measure_directions), every lane, and of
    # it the plain path tracer's lanes (the same number from every pixel).
    measured_directions: PixelSums | None = None
    measured_unguided: PixelSums | None = None

    def file(self, sums: PixelSums, first: bool, measuring: bool) -> None:
        if first:
            self.first = sums
        elif measuring:
            self.measured = sums
        elif self.guided is None:
            self.guided = sums
        else:
            self.guided.merge(sums)


#: Rows of the frame per part of a learning iteration: 6 parts of a 180-row frame, 34 of 1080.
#: A part is its own wavefronts, and its bytes and trip through Redis: about 16 parts an
#: iteration (12 rows at 320x180) took an animation on two workers 52.4 s against 44.4 s (parts of
#: 32 rows), for a critical path at 16 workers modelled 10.4x against 8.9x (docs/findings.md, "The farm").
PART_ROWS = 32


def part_rows(height: int) -> list[tuple[int, int]]:
    """The parts of every learning iteration of a frame ``height`` rows high: (first row, end row);
    fixed by the frame's height alone, never by the number of workers."""
    return [(y0, min(y0 + PART_ROWS, height)) for y0 in range(0, height, PART_ROWS)]


class WorldDelta:
    """A part's records as the sums they add to the frame's guide: for each of the guide's (and
    its light guide's) accumulated arrays, the flat indices of the entries the part changed and
    what it adds there (a part's paths touch few cells and bins: 300 kB against 12 MB dense at
    512 cells), and the count of records. Adding only the changed entries gives the bits a dense
    addition would (the others would add 0.0)."""

    def __init__(self, changes: dict[str, tuple[np.ndarray, np.ndarray]], records: int):
        self.changes, self.records = changes, records

    @staticmethod
    def _owners(guide) -> dict:
        owners = {name: guide for name in guide.STATE_FIELDS}
        if guide.lights is not None:
            owners.update({name: guide.lights for name in guide.lights.STATE_FIELDS})
        return owners

    @classmethod
    def of(cls, guide) -> "WorldDelta":
        """The records a guide (of one part's records only) accumulated."""
        changes = {}
        for name, owner in cls._owners(guide).items():
            flat = getattr(owner, name).reshape(-1)
            # A bin has energy exactly where it has lit records (their clamped values are > 0):
            # one scan of the largest arrays serves both.
            where = changes["energy"][0] if name == "lit_bins" else np.flatnonzero(flat)
            changes[name] = (where, flat[where])
        return cls(changes, guide.records)

    def add_to(self, guide) -> None:
        for name, owner in self._owners(guide).items():
            where, value = self.changes[name]
            getattr(owner, name).reshape(-1)[where] += value
        guide.records += self.records

    def arrays(self) -> dict:
        arrays = {"world.records": np.int64(self.records)}
        for name, (where, value) in self.changes.items():
            arrays[f"world.{name}.where"], arrays[f"world.{name}.value"] = where, value
        return arrays

    @classmethod
    def from_blob(cls, blob) -> "WorldDelta":
        names = {key[len("world."):-len(".where")] for key in blob.files
                 if key.startswith("world.") and key.endswith(".where")}
        return cls({name: (blob[f"world.{name}.where"], blob[f"world.{name}.value"]) for name in names},
                   int(blob["world.records"]))


@dataclass
class LearningPart:
    """What tracing one part of one learning iteration gave (module docstring)."""

    iteration: int
    index: int
    y0: int
    y1: int
    world: WorldDelta                    # the records it adds to the frame's guide
    lum_sum: np.ndarray                  # (rows * width,) summed luminance per pixel
    zero: np.ndarray                     # (3,) int64: zero paths, zero emitter samples, emitter samples
    passes: int                          # spp passes of the iteration (the same for every part)
    meter: GainMeter | None = None       # the light guide's measuring samples of these rows
    sums: PixelSums | None = None        # the part's samples (None: read without its pixels)
    with_guide: PixelSums | None = None  # ... of them, the measuring lanes that selected with the guide

    # ------------------------------------------------------------ bytes ---
    def guide_bytes(self) -> bytes:
        """What every learner of the frame reads to go on: the records, luminance sums, counts."""
        arrays = {"meta": np.array([self.iteration, self.index, self.y0, self.y1, self.passes], np.int64),
                  "lum_sum": self.lum_sum, "zero": self.zero}
        arrays.update(self.world.arrays())
        if self.meter is not None:
            arrays.update({"meter.samples": self.meter.samples, "meter.lum_sum": self.meter.lum_sum,
                           "meter.lum_sq": self.meter.lum_sq})
        return _npz(arrays)

    def pixel_bytes(self) -> bytes:
        """What only the learning image needs: the part's samples per pixel."""
        arrays = _sums_arrays("sums.", self.sums)
        if self.with_guide is not None:
            arrays.update(_sums_arrays("with_guide.", self.with_guide))
        return _npz(arrays)

    @classmethod
    def from_bytes(cls, learning: "LearningPass", guide: bytes, pixels: bytes | None = None) -> "LearningPart":
        """A part of ``learning``'s frame from :meth:`guide_bytes` (and :meth:`pixel_bytes`)."""
        with np.load(io.BytesIO(guide)) as blob:
            iteration, index, y0, y1, passes = (int(v) for v in blob["meta"])
            world = WorldDelta.from_blob(blob)
            meter = None
            if "meter.samples" in blob:
                meter = GainMeter(learning.width, y1 - y0)
                meter.samples, meter.lum_sum, meter.lum_sq = (blob[f"meter.{n}"] for n in ("samples", "lum_sum", "lum_sq"))
            part = cls(iteration, index, y0, y1, world, blob["lum_sum"], blob["zero"], passes, meter)
        if pixels is not None:
            part.add_pixels(learning, pixels)
        return part

    def add_pixels(self, learning: "LearningPass", pixels: bytes) -> None:
        """This part's samples, from :meth:`pixel_bytes`."""
        def rows():
            return learning.renderer.new_pixel_sums(0, self.y0, learning.width, self.y1 - self.y0)

        with np.load(io.BytesIO(pixels)) as blob:
            self.sums = _sums_of(blob, "sums.", rows())
            if "with_guide.rgb" in blob:
                self.with_guide = _sums_of(blob, "with_guide.", rows())


@dataclass
class _Iteration:
    """What :meth:`LearningPass.learning_samples` needs of a merged iteration to file its samples."""

    spp: int
    first: bool
    measuring: bool
    with_guide_count: int


class LearningPass:
    """One frame's learning pass, iteration by iteration: :meth:`parts` to trace, :meth:`trace_part`
    (pure), :meth:`merge`; when :attr:`done`, ``frame_guide.finish_learning`` makes the ``LearntFrame``.
    The frame's decisions are made as each iteration merges (frame_guide.py's docstring)."""

    def __init__(self, renderer, seed_key: tuple, spp: int, key_frame: bool = False):
        self.renderer, self.seed_key = renderer, tuple(seed_key)
        guiding = self.guiding = renderer.spec.guiding
        self.frame = LearntFrame(renderer.new_world_guide())
        self.world = self.frame.world
        self.width, self.height = renderer.width, renderer.height
        # Guiding regions of the whole frame: the guide-driven Russian roulette compares a path
        # with its region's mean so far, as in a tile.
        self.pixel_region, self.num_regions = pixel_regions(self.width, self.height, guiding.region_size)
        self.lum_sum = np.zeros(self.width * self.height)
        self.samples_so_far = 0
        self.zero = np.zeros(3, dtype=np.int64)  # first iteration: zero paths, zero emitter samples, emitter samples
        self.meter = None  # the light guide's gain, measured on the lights-only iterations (GainMeter)
        # A key frame's guide serves its whole group (GuidingSpec.reuse): worth learning longer.
        self.basis = renderer.spec.learning_basis_spp(spp)  # (spp, or less with adaptive sampling)
        self.total = learn_spp(self.basis, guiding.reuse_key_learn_fraction if key_frame else guiding.world_learn_fraction)
        self.schedule = measured_schedule(self.total) if guiding.world_auto else learn_schedule(self.total)
        self.iteration = 0
        self.done = not self.schedule
        self.merged: list[_Iteration] = []       # every merged iteration, in order
        self.pixels: dict[int, list[LearningPart]] = {}  # iteration -> its parts with their samples
        self._lane_pixel = None                  # the roulette's region means for the current iteration
        self._prepare_iteration()

    # ---------------------------------------------------------- tracing ---
    def parts(self) -> list[tuple[int, int]]:
        """The current iteration's parts: (first row, end row) each."""
        return part_rows(self.height)

    def _prepare_iteration(self) -> None:
        self._lane_pixel = None
        if self.samples_so_far:
            region_mean = region_mean_luminance(self.lum_sum / self.samples_so_far, self.pixel_region, self.num_regions)
            self._lane_pixel = region_mean[self.pixel_region].astype(np.float32)

    def trace_part(self, index: int) -> LearningPart:
        """Trace part ``index`` of the current iteration from the guide as built so far. Pure:
        the pass's state is not changed (any worker may trace any part, any number of times)."""
        y0, y1 = self.parts()[index]
        width, rows, spp, it = self.width, y1 - y0, self.schedule[self.iteration], self.iteration
        world = self.renderer.new_world_guide(self.world.layout)
        world.directions = self.world.directions
        first_pixel = y0 * width
        sums = self.renderer.new_pixel_sums(0, y0, width, rows)
        lum_sum = np.zeros(width * rows)
        zero = np.zeros(3, dtype=np.int64)
        meter = with_guide = None
        if self.meter is not None:
            meter = GainMeter(width, rows)
            with_guide = self.renderer.new_pixel_sums(0, y0, width, rows)

        def per_band(band, pass_spp, out, rgb, lum):
            if meter is not None:  # (lanes as the kernel numbers them: odd ones select as the scene)
                lanes = np.arange(len(lum))
                scene_lane = (lanes & 1) == 1
                meter.add_samples(band.start - first_pixel + lanes // pass_spp, lum, scene_lane)
                # The image takes the lanes that selected with the guide, the same number a pixel.
                keep = half_of_lanes(~scene_lane.reshape(-1, pass_spp))
                with_guide.add_band(band.start - first_pixel, rgb, pass_spp, keep, out.film_offset, out.alpha)
            if it == 0:
                zero[:] += (int(out.zero_path.sum()), int(out.nee_zero.sum()), int(out.nee_count.sum()))

        # The first iteration's zero ratio is measured with a shadow ray for every emitter
        # sample, as the thresholds were (pss_guided.shadow_test); the others skip the useless ones.
        arrays = replace(self.world.arrays, every_shadow_ray=True) if it == 0 else self.world.arrays
        passes = trace_rows(self.renderer, world, arrays, self.seed_key + ("world-learn", it), spp, self._lane_pixel,
                            sums, lum_sum, (y0, y1), per_band)
        sums.count = spp
        if with_guide is not None:
            with_guide.count = half_of_lanes_spp(spp, passes)
        return LearningPart(it, index, y0, y1, WorldDelta.of(world), lum_sum, zero, passes, meter, sums, with_guide)

    # ---------------------------------------------------------- merging ---
    def merge(self, parts: list[LearningPart]) -> None:
        """Add the current iteration's parts (every one, any order), make its decisions, build the
        guide and go on to the next iteration (or be :attr:`done`)."""
        parts = sorted(parts, key=lambda p: p.index)
        expected = len(self.parts())
        if [p.index for p in parts] != list(range(expected)) or any(p.iteration != self.iteration for p in parts):
            raise ValueError(f"iteration {self.iteration} needs parts 0-{expected - 1} of it, got "
                             f"{[(p.iteration, p.index) for p in parts]}")
        guiding, world, it = self.guiding, self.world, self.iteration
        iteration_spp = self.schedule[it]
        for part in parts:  # in part order: the same sums whoever traced them
            part.world.add_to(world)
            self.lum_sum[part.y0 * self.width:part.y1 * self.width] += part.lum_sum
            if it == 0:
                self.zero += part.zero
            if self.meter is not None:
                self.meter.merge_rows(part.meter, part.y0 * self.width)
        self.samples_so_far += iteration_spp
        measuring = self.meter is not None
        self.merged.append(_Iteration(iteration_spp, it == 0, measuring,
                                      half_of_lanes_spp(iteration_spp, parts[0].passes) if measuring else 0))
        if all(p.sums is not None for p in parts):
            self.pixels[it] = parts
        frame = self.frame
        if it == 0:
            frame.zero_ratio = float(self.zero[0] + self.zero[1]) / max(
                self.width * self.height * iteration_spp + int(self.zero[2]), 1)
            if guiding.world_auto and frame.zero_ratio < guiding.world_zero_ratio:
                if world.lights is None:
                    frame.pays = False
                    self.done = True
                    return  # the frame renders without it: learning further is wasted
                # Several emitters: learn on, for the light guide alone, which needs fewer
                # samples than the directions (staircase2: the same gain per sample from 1/16 of
                # spp as from 1/8).
                world.directions = False
                light_spp = max(guiding.light_learn_min_spp,
                                min(learn_spp(self.basis, guiding.light_learn_fraction), guiding.light_learn_max_spp))
                self.schedule = self.schedule[:1] + learn_schedule(light_spp - 1)
        if self.meter is not None:
            # This was the last iteration, and it measured what the light guide buys: the frame
            # renders with it only where that pays for its kernel and learning (light_min_gain).
            frame.light_gain = self.meter.gain(self.lum_sum / self.samples_so_far)
            world.compare_lights = False
            self.meter = None
            if not frame.light_gain >= guiding.light_min_gain:  # (nan: nothing to tell it by -> no)
                frame.pays = False
                self.done = True
                return
        if world.lights_only and it + 1 == len(self.schedule) - 1:
            # The next iteration is the last: half its lanes select emitters as the scene does
            # (GainMeter). Its guide is the closest to the tiles' one (measured after the
            # first guided iteration, staircase2 read 1.14-1.25 there, 1.39-1.60 after the last).
            world.compare_lights = True
            self.meter = GainMeter(self.width, self.height)
        world.build()
        self.iteration += 1
        if self.iteration >= len(self.schedule):
            self.done = True
            if world.lights_only and frame.light_gain is None:
                frame.pays = False  # no iteration measured the light guide (1 or 2 spp of it: light_learn_min_spp set below 3)
        else:
            self._prepare_iteration()

    def add_pixels(self, iteration: int, parts: list[LearningPart]) -> None:
        """The samples of a merged iteration's parts, every one (a farm reads them only to finish)."""
        parts = sorted(parts, key=lambda p: p.index)
        if [p.index for p in parts] != list(range(len(self.parts()))) or any(p.sums is None for p in parts):
            raise ValueError(f"the samples of iteration {iteration} need every part with its samples, got "
                             f"{[(p.index, p.sums is not None) for p in parts]}")
        self.pixels[iteration] = parts

    def run(self) -> None:
        """Trace and merge every iteration here (one worker, or a one-process render)."""
        while not self.done:
            self.merge([self.trace_part(index) for index in range(len(self.parts()))])

    # --------------------------------------------------------- finishing ---
    def needs_pixels(self) -> list[int]:
        """The merged iterations whose samples :meth:`learning_samples` still needs (none
        without the learning image)."""
        if not self.guiding.learning_in_image:
            return []
        return [it for it in range(len(self.merged)) if it not in self.pixels]

    def learning_samples(self) -> LearningSamples:
        """The finished pass's samples, per kind of iteration (``frame_guide.finish_learning``
        chooses which reach the image)."""
        if not self.done:
            raise ValueError(f"the learning pass is at iteration {self.iteration} of {len(self.schedule)}")
        missing = self.needs_pixels()
        if missing:
            raise ValueError(f"the learning image needs the samples of iterations {missing}")
        traced = LearningSamples()
        for it, info in enumerate(self.merged):
            if it not in self.pixels:
                continue
            sums = self._frame_sums(self.pixels[it], "sums")
            sums.count = info.spp
            traced.file(sums, first=info.first, measuring=info.measuring)
            if info.measuring:
                with_guide = self._frame_sums(self.pixels[it], "with_guide")
                with_guide.count = info.with_guide_count
                traced.measured_with_guide = with_guide
        return traced

    def _frame_sums(self, parts: list[LearningPart], name: str) -> PixelSums:
        sums = self.renderer.new_pixel_sums(0, 0, self.width, self.height)
        for part in parts:  # in part order
            sums.merge_rows(getattr(part, name), part.y0 * self.width)
        return sums


def trace_rows(renderer, world, arrays, seed_tag: tuple, iteration_spp: int, lane_pixel, sums: PixelSums,
               lum_sum: np.ndarray, rows: tuple[int, int], per_band=None, alternate_directions: bool = False) -> int:
    """One learning iteration over the frame's ``rows`` (first, end) at ``iteration_spp``, drawn
    from ``arrays`` (the guide as built so far): its records go into ``world``, its samples into
    ``sums`` and each pixel's summed luminance into ``lum_sum`` (both of those rows only);
    ``per_band(band, pass_spp, out, rgb, lum)`` sees every wavefront (``band``: a slice of frame
    pixel indices; ``lane_pixel`` is the frame's). Seeds come from ``seed_tag`` and the wavefront's
    place in the frame. Returns the number of spp passes the iteration was split into. With
    ``alternate_directions`` the odd lanes are the plain path tracer (``world_guide_kernel.PLAIN_LANE``:
    BSDF directions, Mitsuba's roulette), the even ones guided as usual: the two halves
    ``GainMeter`` compares.

    Bands of whole rows x spp passes, each at most MAX_RECORD_WAVEFRONT samples: as few
    wavefronts as the record buffers allow (a wavefront has a fixed cost of a few ms)."""
    from worker.engine.integrators.world_guide_kernel import PLAIN_LANE

    width, (first_row, end_row) = renderer.width, rows
    first_pixel = first_row * width
    spp_passes = max(1, math.ceil(width * iteration_spp / MAX_RECORD_WAVEFRONT))
    for pass_index, pass_spp in enumerate(split_spp(iteration_spp, spp_passes)):
        band_rows = max(1, MAX_RECORD_WAVEFRONT // (width * pass_spp))
        for y0 in range(first_row, end_row, band_rows):
            band = slice(y0 * width, min(y0 + band_rows, end_row) * width)
            band_height = min(band_rows, end_row - y0)
            seed = derive_seed(*seed_tag, pass_index, y0)
            lane_alpha = None
            if alternate_directions:
                odd = (np.arange(band_height * width * pass_spp) & 1) == 1
                lane_alpha = np.where(odd, np.float32(PLAIN_LANE), np.float32(1.0))
            out = renderer.tracer.trace(
                0, y0, width, band_height, pass_spp, seed & 0xFFFFFFFF, world=arrays, collect_world=True,
                lane_pixel=None if lane_pixel is None else np.repeat(lane_pixel[band], pass_spp),
                lane_alpha=lane_alpha, count_vertices=alternate_directions)
            rgb = np.where(np.isfinite(out.rgb).all(axis=1, keepdims=True), out.rgb, 0.0)
            lum = rgb @ LUMINANCE
            lum_sum[band.start - first_pixel:band.stop - first_pixel] += lum.reshape(-1, pass_spp).sum(axis=1)
            sums.add_band(band.start - first_pixel, rgb, pass_spp, offsets=out.film_offset, alpha=out.alpha)
            if per_band is not None:
                per_band(band, pass_spp, out, rgb, lum)
            world.add(*out.world_records)
    return spp_passes


# ------------------------------------------------------------- encoding ---
def _npz(arrays: dict) -> bytes:
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


def _sums_arrays(prefix: str, sums: PixelSums) -> dict:
    arrays = {prefix + "rgb": sums.rgb, prefix + "alpha": sums.alpha, prefix + "lum_sq": sums.lum_sq,
              prefix + "count": np.int64(sums.count)}
    if sums.filtered is not None:
        arrays[prefix + "filtered_values"] = sums.filtered._sums.values
        arrays[prefix + "filtered_weight"] = sums.filtered._sums.weight
    return arrays


def _sums_of(blob, prefix: str, sums: PixelSums) -> PixelSums:
    sums.rgb[...], sums.alpha[...], sums.lum_sq[...] = blob[prefix + "rgb"], blob[prefix + "alpha"], blob[prefix + "lum_sq"]
    sums.count = int(blob[prefix + "count"])
    if sums.filtered is not None:
        sums.filtered._sums.values[...] = blob[prefix + "filtered_values"]
        sums.filtered._sums.weight[...] = blob[prefix + "filtered_weight"]
    return sums


"""One world-space guide per frame, learnt before its tiles and shared by all of them.

A grid cell of the world guide sees the light that reaches it through every pixel of the frame,
not only through one tile's, so a tile's own collection paths are too few to learn it from (the
per-sample gain grows with the area learnt over: BENCHMARKS.md). With ``world_scope`` "frame"
a learning pass traces the whole frame first, with no PSS trees:

    learning iterations that double (a seventh of ``world_learn_fraction * spp`` first, the
    last takes the rest), each over the whole frame, with the guide built from all records
    so far (Mueller et al. 2017's doubling iterations)

and every tile then samples that guide as it is (its own collection paths train its PSS trees
only). Learning samples whose variance per sample is close to the tiles' also reach the image
with count weights (:func:`image_share`); a directional frame's, noisier, at a fixed lower
weight per sample, which keeps the pixel unbiased.

**Invariants.** Everything is seeded from (job seed, frame), and every decision below counts
samples, never time: the frame's guide, its decisions and the tiles rendered from it are the
same bits on every worker, whether it learnt the guide or took it from the farm's cache
(``worker.farm.shared_frame_guide``). Unbiasedness is unchanged: the guide is fixed before any
image sample is drawn from it, and the kernel weights each sample by the density it was drawn
with. The decisions travel with the guide (``LearntFrame``: ``pays``, ``zero_ratio``, ... in one
blob) and into the tiles' statistics (``renders_as``).

**Does the frame need the guide?** (``world_auto``.) The guide exists to find light that BSDF
sampling and NEE rarely find. The learning pass's first iteration is unguided and 1 spp
(:func:`measured_schedule`), so it measures the paper's zero-radiance ratio (Table 1)

    zero_ratio = (paths that gathered no emission + emitter samples that brought nothing)
                 / (paths + emitter samples)

and the frame keeps its world guide iff ``zero_ratio >= world_zero_ratio``. Otherwise it stops
learning there and its tiles render exactly as the farm preset would (first-bounce trees,
adaptive), or, below ``trees_zero_ratio``, with Mitsuba's path alone.

**Several lights.** Below ``world_zero_ratio`` the noise is in how much light the samples
bring, and with several emitters much of it is NEE choosing emitters that bring little. Such a
frame (2 to ``MAX_LIGHTS`` emitters, ``light_guide`` on) learns on for the light guide alone
(``WorldGuide.directions`` False: every direction is the BSDF's, the cells choose NEE's
emitters; ``renders_as`` "lights"), at least ``light_learn_min_spp`` a pixel.

**Does the light guide pay?** Its frame costs more than the farm preset's, and where the noise
is not NEE's choice it buys nothing for that. So the last learning iteration measures it: every
other lane selects NEE's emitters as the scene does (``WorldGuide.compare_lights``), and
``gain_meter.GainMeter`` compares the two halves' relative variance per sample; below
``light_min_gain`` the frame renders as it would without the world guide. Both halves are
unbiased, so the measuring samples may still reach the image.

**Do the directions pay?** (``world_min_efficiency``, off by default.) After learning, a
measuring pass from the learnt guide with every other lane the plain path tracer
(:func:`_measure_directions`) weighs the directions' gain per sample against their cost in
vertices times ``guided_vertex_cost``; a frame whose directions do not pay renders with
Mitsuba's path, every learning sample in its image.
"""

from __future__ import annotations

import math
import numpy as np

from worker.engine.accumulate import LUMINANCE, LearntImage, PixelSums
from worker.engine.adaptive import region_mean_luminance
from worker.engine.guiding.gain_meter import GainMeter
from worker.engine.learning_pass import (LearningPass, LearningSamples, learn_schedule, learn_spp,  # noqa: F401
                                         measured_schedule, trace_rows)
from worker.engine.sample_layout import half_of_lanes, half_of_lanes_spp, pixel_regions


def learn_frame_guide(renderer, seed_key: tuple, spp: int, key_frame: bool = False):
    """The frame's world guide, learnt by ``renderer`` (a ``FrameRenderer``) from seeds of
    ``seed_key``, at the learning share of ``spp`` (``world_learn_fraction``; a ``key_frame``
    whose guide other frames reuse, ``reuse_key_learn_fraction``; with adaptive sampling, of
    ``RenderSpec.learning_basis_spp``); returns a ``LearntFrame``: the built guide, the
    first iteration's ``zero_ratio`` and, with ``world_auto``, ``pays``, whether the frame
    uses it (the module docstring; one that does not is returned after that iteration), and the
    ``learning_image``, the learning samples that reach the image (:func:`image_share`).

    Each iteration traces the frame in bands of whole rows, as few wavefronts as the record
    buffers allow (a wavefront has a fixed cost of a few ms: per tile, it was a quarter of the
    learning time at 320x180).
    """
    learning = LearningPass(renderer, seed_key, spp, key_frame)
    learning.run()
    return finish_learning(learning)


def finish_learning(learning: LearningPass):
    """A finished learning pass's ``LearntFrame``: the guide and its decisions, the directions'
    measuring pass if asked for (``world_min_efficiency``), and the learning samples that reach
    the image (:func:`image_share`)."""
    frame, guiding = learning.frame, learning.guiding
    traced = learning.learning_samples()
    if finish_traces(learning):
        _measure_directions(learning.renderer, frame, learning.seed_key,
                            learn_spp(learning.total, guiding.world_measure_fraction),
                            learning.lum_sum, learning.samples_so_far, traced)
    if guiding.learning_in_image:
        frame.learning_image = LearntImage.pooled(*image_share(frame, traced, guiding.directional_learning_weight))
    return frame


def finish_traces(learning: LearningPass) -> bool:
    """Whether :func:`finish_learning` traces (the directions' measuring pass, which changes the
    guide) rather than only making the learning image from the samples already traced."""
    frame, guiding = learning.frame, learning.guiding
    return bool(frame.pays and frame.directions and guiding.world_auto and guiding.world_min_efficiency > 0)


def refresh_frame_guide(renderer, seed_key: tuple, spp: int, key_frame):
    """This frame's ``LearntFrame`` when it reuses ``key_frame``'s (its key frame's
    (``GuidingSpec.reuse``): the key frame's records and decisions, refreshed by one learning
    iteration over this frame at ``reuse_refresh`` of ``spp``, drawn from the key frame's guide.

    The frame skips the learning pass (a quarter of its spp on top, with the doubling
    iterations' host work), and its refresh samples are guided from the start, by a guide
    learnt from a whole pass: they reach the image as a learnt frame's guided iterations do
    (:func:`image_share`). The decisions (``pays``, lights only, ``light_gain``) are the key
    frame's: a frame whose key renders without the guide does too, and learns nothing.
    Unbiased as any frame guide is: it is fixed before the tiles draw from it, and a pure
    function of (the key frame's guide, this frame's seeds), so every worker gets its bits.
    """
    guiding = renderer.spec.guiding
    frame = key_frame.seed(renderer.new_world_guide(key_frame.layout))
    world = frame.world
    refresh_spp = learn_spp(renderer.spec.learning_basis_spp(spp), guiding.reuse_refresh) \
        if guiding.reuse_refresh > 0 else 0
    if not frame.pays or refresh_spp == 0:
        return frame
    width, height = renderer.width, renderer.height
    # The guide-driven roulette compares a path with its region's mean: the key frame's, where
    # its learning image covers a frame of this size (else Mitsuba's rule alone).
    lane_pixel = None
    learnt = key_frame.image()
    if learnt is not None and len(learnt.mean) == width * height:

        pixel_region, num_regions = pixel_regions(width, height, guiding.region_size)
        region_mean = region_mean_luminance(learnt.mean.astype(np.float64) @ LUMINANCE, pixel_region, num_regions)
        lane_pixel = region_mean[pixel_region].astype(np.float32)
    sums = renderer.new_pixel_sums(0, 0, width, height)
    _trace_frame(renderer, world, world.arrays, tuple(seed_key) + ("world-refresh",), refresh_spp, lane_pixel,
                 sums, np.zeros(width * height))
    sums.count = refresh_spp
    world.build()
    if guiding.learning_in_image:
        weight = guiding.directional_learning_weight if world.directions else 1.0
        frame.learning_image = LearntImage.pooled([sums], weight)
    return frame


def image_share(frame, traced: LearningSamples, directional_weight: float) -> tuple[list[PixelSums], float]:
    """The learning samples that reach the image, beside the tiles' own, and what each of them
    weighs against a tile sample there (``directional_weight`` for a directional frame, else 1).

    Every learning sample is unbiased, so any of them may join the tiles' samples with count
    weights (the tiles' ``combine`` "all"), and any fixed weight keeps the pixel unbiased. A set
    whose relative variance per sample is r times the tiles' lowers the pixel's variance iff
    r < 2 + (its samples / the tiles'), so each kind of frame takes the sets whose r was measured
    below that (the measurements: docs/findings.md, "The learning pass"):

    - a frame that keeps the directional guide: the iterations after the unguided first one, and
      the measuring pass's samples, at ``directional_weight`` each (their r is 2 to 4: a guide
      from fewer samples and no PSS trees; at half weight they still lower the variance for any
      r below about 4 with a quarter of the spp learnt);
    - a frame that keeps the light guide alone: the guided iterations, and of the measuring one
      the lanes that selected with the guide (the half that selected as the scene does is worse,
      the more so the more the light guide gains);
    - a frame whose measured directions did not pay: every learning sample, at full weight (it
      renders with Mitsuba's path, whose variance per sample they are close to);
    - a frame that renders without the world guide: all of them, but the light guide's only where
      its learning measured it no worse than the scene's own selection (``light_gain`` >= 1; else
      the unguided first iteration alone).
    """
    weight = 1.0
    if frame.pays and frame.directions:
        chosen, weight = [traced.guided, traced.measured_directions], directional_weight
    elif frame.pays:
        # (A lights-only frame that pays was measured: it keeps the light guide on its gain.)
        chosen = [traced.guided, traced.measured_with_guide]
    elif frame.light_gain is not None and frame.light_gain >= 1.0:
        chosen = [traced.first, traced.guided, traced.measured]
    elif traced.measured_directions is not None:
        # The directions measured no gain worth their cost: the frame renders with Mitsuba's path
        # and every learning sample joins it at full weight. Each is unbiased; the guided ones
        # measured at least path's variance per sample where gain >= 1 (veach-bidir 1.23-1.35),
        # and a set with r < 2 + (its samples / the tiles') lowers the pixel's variance anyway.
        chosen = [traced.first, traced.guided, traced.measured_directions]
    else:
        chosen = [traced.first]
    return [sums for sums in chosen if sums is not None], weight


def _measure_directions(renderer, frame, seed_key: tuple, measure_spp: int, lum_sum: np.ndarray,
                        samples_so_far: int, traced: "LearningSamples") -> None:
    """Whether the frame keeps the directions it learnt: one more pass over the frame, drawn from
    the learnt guide, whose odd lanes are the plain path tracer (``world_guide_kernel.PLAIN_LANE``).
    ``GainMeter`` compares the two halves' relative variance per sample (``direction_gain``), their
    vertex counts give the time (:func:`direction_cost`), and the frame keeps the guide iff

        direction_gain >= world_min_efficiency x direction_cost

    i.e. the guided kernel's efficiency, 1 / (variance x time) per sample, is at least that of
    Mitsuba's path. Measured after learning, with the guide the tiles will use: a measurement
    drawn from a guide still learning under-reads its gain (docs/findings.md, "The world guide"). The
    pass's records join the guide (it is rebuilt) and its samples the image (``image_share``):
    both halves are unbiased. Every number is counted from samples: every worker decides the same."""

    guiding, world = renderer.spec.guiding, frame.world
    width, height = renderer.width, renderer.height
    pixel_region, num_regions = pixel_regions(width, height, guiding.region_size)
    region_mean = region_mean_luminance(lum_sum / max(samples_so_far, 1), pixel_region, num_regions)
    meter = GainMeter(width, height)
    vertices = np.zeros(2, dtype=np.int64)  # [guided lanes, plain lanes]: their paths' vertices
    plain_sums = renderer.new_pixel_sums(0, 0, width, height)

    def per_band(band, pass_spp, out, rgb, lum):
        lanes = np.arange(len(lum))
        plain = (lanes & 1) == 1
        meter.add_samples(band.start + lanes // pass_spp, lum, plain)
        vertices[0] += int(out.path_vertices[~plain].sum())
        vertices[1] += int(out.path_vertices[plain].sum())
        # A frame that drops the guide takes these lanes into the image: they are path's samples.
        keep = half_of_lanes(plain.reshape(-1, pass_spp))
        plain_sums.add_band(band.start, rgb, pass_spp, keep, out.film_offset, out.alpha)

    sums = renderer.new_pixel_sums(0, 0, width, height)
    measure_sum = np.zeros_like(lum_sum)
    passes = _trace_frame(renderer, world, world.arrays, tuple(seed_key) + ("world-measure",), measure_spp,
                          region_mean[pixel_region].astype(np.float32), sums, measure_sum, per_band,
                          alternate_directions=True)
    sums.count = measure_spp
    plain_sums.count = half_of_lanes_spp(measure_spp, passes)
    traced.measured_directions, traced.measured_unguided = sums, plain_sums
    pixel_mean = (lum_sum + measure_sum) / (samples_so_far + measure_spp)
    frame.direction_gain = meter.gain(pixel_mean)
    frame.direction_cost = direction_cost(vertices, guiding.guided_vertex_cost)
    if not frame.direction_gain >= guiding.world_min_efficiency * frame.direction_cost:  # (nan: no)
        frame.pays = False
    world.build()


def direction_cost(vertices: np.ndarray, vertex_cost: float) -> float:
    """Time per sample of the guided kernel over Mitsuba's ``path``, modelled from the vertex
    counts of the measuring iteration's two halves ([guided lanes, BSDF lanes], the same number
    of lanes each):

        cost = vertex_cost x vertices_guided / vertices_BSDF

    ``vertex_cost`` is the guided kernel's time per vertex over ``path``'s, a property of the two
    kernels on the machine (``benchmarks/experiments/vertex_cost.py`` measures it per scene); the vertex
    ratio is the frame's own: the guide-driven roulette and the guide's directions make paths
    longer or shorter. Counted, not timed: every worker that learns the frame decides the same.
    nan when the BSDF lanes traced no vertex."""
    guided, plain = (float(v) for v in vertices)
    return vertex_cost * guided / plain if plain > 0 else math.nan


def _trace_frame(renderer, world, arrays, seed_tag: tuple, iteration_spp: int, lane_pixel, sums: PixelSums,
                 lum_sum: np.ndarray, per_band=None, alternate_directions: bool = False) -> int:
    """:func:`trace_rows` over the whole frame."""
    return trace_rows(renderer, world, arrays, seed_tag, iteration_spp, lane_pixel, sums, lum_sum,
                      (0, renderer.height), per_band, alternate_directions)

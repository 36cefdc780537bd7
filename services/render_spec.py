"""What to render: the per-frame render parameters shared by the CLI, the API and the workers.

These are pydantic models so that the HTTP API validates exactly what the worker
will run, and so that a spec travels through Redis as JSON unchanged.
"""

from __future__ import annotations

import bisect
import math

from dataclasses import dataclass
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_serializer, model_validator

from services.guiding_tree import flatten, to_tree, tree_model

# What a preset changes from the field defaults below (which are the paper's). A field the
# caller gives always wins over its preset.
GUIDING_PRESETS: dict[str, dict[str, Any]] = {
    # Guo et al. 2018 as published: n = m = 2, guide probability 0.5, 1/8 collecting, the last
    # iteration only in the image.
    "paper": {},
    # The farm's default until the relay measured better: guiding the first bounce (a
    # 2D tree) gains more per sample than n = 2 on every scene measured, counting the
    # collection samples in the image is free variance reduction, and adaptive guiding keeps a
    # region's tree only where it measured a gain (Mitsuba's path renders tiles with none).
    "farm": {"guided_bounces": 1, "combine": "all", "adaptive": True},
    # The default. The paper's future work, the relay race: the farm preset's first-bounce trees, and a
    # world-space guide (worker/engine/guiding/world_guide.py) for every later bounce, learnt once per
    # frame (worker/engine/frame_guide.py: per tile, records were too few; BENCHMARKS.md).
    # Not adaptive: with the frame's guide, adaptive guiding lost on every scene measured
    # (its uniform iteration, and regions it switched off that did gain; BENCHMARKS.md).
    # world_auto: the learning pass measures whether the frame needs the world guide (most
    # unguided samples find no light); where not, it renders exactly as the farm preset would.
    "relay": {"guided_bounces": 1, "combine": "all", "adaptive": False, "world_guide": True,
              "world_scope": "frame", "world_auto": True},
}


class GuidingSpec(BaseModel):
    """Primary sample space guiding knobs (Guo et al. 2018), and the relay's world and light guides.

    ``preset`` fills the fields a caller leaves out: ``"relay"`` (the default), ``"farm"`` (its
    first-bounce trees alone) or ``"paper"`` (the published method; the field defaults below are
    the paper's). ``GuidingSpec(preset="paper", combine="all")`` is the paper's method with one
    lever changed.

    One flat model for the engine (``guiding.world_alpha``); people write and read it as a tree,
    three choices on top and the research knobs under ``expert`` by part (services/guiding_tree.py:
    ``{"preset": "relay", "expert": {"world": {"alpha": 0.4}}}``; docs/knobs.md lists them). It is
    validated from the tree or from flat fields, and dumps as the tree.
    """

    model_config = ConfigDict(extra="forbid")

    preset: Literal["farm", "paper", "relay"] = Field(
        "relay", description="defaults for the fields not given: relay (the farm preset plus a world-space guide "
                             "after the first bounce on frames that need one), farm "
                             "(first-bounce trees only) or paper (Guo et al.)")
    enabled: bool = Field(True, description="guide at all (false: the guided kernel with uniform numbers)")
    pss_trees: bool = Field(True, description="guide the first guided_bounces in primary sample space (k-d trees)")
    guided_bounces: int = Field(2, ge=1, le=4, description="n: bounces whose BSDF samples come from the tree")
    dims_per_bounce: Literal[2, 3] = Field(2, description="m: 2 = BSDF direction sample, 3 adds the lobe choice")
    guide_prob: float = Field(0.5, ge=0.0, lt=1.0, description="probability of drawing u from the tree (else uniform)")
    collect_fraction: float = Field(0.125, gt=0.0, lt=1.0, description="share of the spp budget spent on collection")
    collect_iterations: int | None = Field(
        None, ge=1, le=16, description="collection iterations; default: 1, or 2 above 1024 spp (the paper)")
    max_tree_depth: int = Field(20, ge=1, le=30, description="deepest level of a k-d tree")
    split_threshold: int = Field(64, ge=2, description="records in a leaf before it splits")
    split_on: Literal["records", "light"] = Field(
        "records", description="what counts toward a split: every record (the paper) or only records "
                               "that brought back light")
    region_size: int = Field(16, ge=4, le=256, description="guiding region (one tree) edge in pixels")
    nee_first_bounce: bool = Field(True, description="false = the paper's protocol: no NEE at the first vertex")
    emitter_sampling: bool = Field(True, description="false = no NEE at any vertex: BSDF sampling alone finds the "
                                                     "light (the literature's BSDF-only baseline)")
    combine: Literal["last", "all", "inverse_variance"] = Field(
        "last", description="which iterations reach the image: the paper's last only, all samples, or "
                            "inverse-variance weights (see worker/engine/accumulate.py)")
    adaptive: bool = Field(
        False, description="measure before guiding (worker/engine/adaptive.py): the first collection iteration is "
                           "uniform, the second guided; a region keeps its tree for the render iteration "
                           "only where the guided samples measured less error per unit of cost, and a tile "
                           "with no such region renders the rest with Mitsuba's path")
    adaptive_cost: float = Field(
        1.25, ge=1.0, le=10.0, description="cost of a guided sample relative to one of Mitsuba's path "
                                           "(adaptive guiding's break-even)")

    world_guide: bool = Field(
        False, description="the relay race: a world-space directional guide per tile for the bounces after "
                           "the PSS trees (worker/engine/guiding/world_guide.py)")
    world_from_bounce: int | None = Field(
        None, ge=0, le=64, description="first bounce the world guide serves; default: the one after the PSS "
                                       "trees' bounces (0 when pss_trees is false)")
    world_bounces: int = Field(
        4, ge=1, le=64, description="world guide: how many bounces it serves, from world_from_bounce on (each "
                                    "guided vertex can double a path's weight: deep paths stay with the BSDF)")
    world_rr: float = Field(
        4.0, ge=0.0, le=1000.0, description="world guide: guide-driven Russian roulette window (0 = Mitsuba's "
                                            "throughput rule only); a path survives with at least this times "
                                            "its expected contribution over the pixel's value (where the guide "
                                            "samples directions; a frame with the light guide alone uses "
                                            "Mitsuba's rule)")
    world_cells: int = Field(512, ge=1, le=1 << 14, description="world guide: grid cells over its box "
                                                                 "(world_extent; each holds 6 distributions, "
                                                                 "one per normal orientation)")
    world_extent: Literal["paths", "scene"] = Field(
        "paths", description="world guide: the box its grid spans: where a probe of camera paths finds its "
                             "vertices (paths: the trimmed box of their positions, worker/engine/path_extent.py; "
                             "an interior keeps its cells when the scene also holds its surroundings) or the "
                             "scene's whole bounding box (scene)")
    world_resolution: Literal[4, 8, 16, 32] = Field(
        16, description="world guide: R x R direction bins per cell (refined from 8 x 8 where records say)")
    world_alpha: float = Field(0.5, ge=0.0, lt=1.0, description="world guide: probability of sampling the guide "
                                                                "(else the BSDF) where a cell learnt one")
    world_weight_bound: float = Field(
        4.0, ge=0.0, description="world guide: the most the guide may multiply a path's weight over BSDF "
                                 "sampling's, over all its guided vertices (worker/engine/integrators/pss_guided.py); "
                                 "0 = no bound (each vertex alone is bounded by 1 / (1 - world_alpha))")
    world_min_records: int = Field(32, ge=1, description="world guide: lit records a cell needs before it guides")
    light_guide: bool = Field(
        True, description="world guide: its cells also choose which emitter next-event estimation samples, in "
                          "proportion to the direct light each brought there (scenes with 2 to 64 emitters; "
                          "worker/engine/guiding/light_guide.py)")
    light_mix: float = Field(
        0.1, gt=0.0, le=1.0, description="light guide: share of the scene's own emitter selection kept in "
                                         "every cell's (a defensive mixture: no emitter's probability falls "
                                         "below this times the scene's)")
    light_learn_fraction: float = Field(
        0.0625, gt=0.0, le=1.0, description="world_auto: the learning pass's samples per pixel, as a share of "
                                            "spp, of a frame that keeps the light guide alone")
    light_learn_max_spp: int = Field(
        16, ge=2, description="world_auto: at most this many samples per pixel for a learning pass of the "
                              "light guide alone (beyond it the guide gains nothing measurable)")
    light_learn_min_spp: int = Field(
        4, ge=1, description="world_auto: at least this many samples per pixel for a learning pass of the "
                             "light guide alone (fewer measure too little to pass light_min_gain)")
    light_min_gain: float = Field(
        1.4, ge=0.0, description="world_auto: a frame that learnt the light guide alone renders with it only "
                                 "where its learning pass measured at least this cut in relative variance per "
                                 "sample (gain_meter.GainMeter), else as it would without it (the light "
                                 "guide's frame costs more than the farm preset's)")
    world_scope: Literal["tile", "frame"] = Field(
        "tile", description="world guide: learnt by each tile from its own paths (tile), or once per frame "
                            "from a learning pass over the whole frame that every tile starts from (frame; "
                            "worker/engine/frame_guide.py)")
    world_auto: bool = Field(
        False, description="world_scope frame: keep the world guide only on a frame that needs it, where most "
                           "unguided paths and emitter samples find no light (the learning pass's first "
                           "iteration measures it against world_zero_ratio); any other frame stops learning "
                           "there and renders as the farm preset would (worker/engine/frame_guide.py)")
    world_min_efficiency: float = Field(
        0.0, ge=0.0, description="world_auto: a frame keeps the world guide's directions only where a measuring pass "
                                 "after its learning found their efficiency, 1 / (variance x time) per sample, at "
                                 "least this times Mitsuba's path's, else renders with path (worker/engine/frame_guide.py; "
                                 "1 is the break-even); 0, the default = do not measure, keep them on the zero ratio "
                                 "(a frame that drops them has already spent its learning)")
    world_measure_fraction: float = Field(
        0.25, gt=0.0, le=1.0, description="world_min_efficiency: the measuring pass's samples per pixel, as a share "
                                          "of the learning pass's (its samples reach the image)")
    guided_vertex_cost: float = Field(
        1.30, gt=0.0, description="the guided kernel's time per path vertex over Mitsuba's path's, on this kind of "
                                  "machine (benchmarks/experiments/vertex_cost.py): world_min_efficiency's cost model")
    world_zero_ratio: float = Field(
        0.6, ge=0.0, le=1.0, description="world_auto: the zero-radiance ratio (paths and emitter samples that "
                                         "brought back nothing, over all) from which a frame keeps its world "
                                         "guide")
    trees_zero_ratio: float = Field(
        0.25, ge=0.0, le=1.0, description="world_auto: below this zero-radiance ratio a frame that drops its "
                                          "world guide drops the PSS trees too and renders with Mitsuba's path")
    learning_in_image: bool = Field(
        True, description="world_scope frame: the learning pass's samples whose variance is close to the "
                          "tiles' also reach the image, with count weights, a directional frame's at "
                          "directional_learning_weight each (frame_guide.image_share); off: none does")
    directional_learning_weight: float = Field(
        0.5, ge=0.0, le=1.0, description="world_scope frame, a frame that keeps its directional guide: the "
                                         "weight of each of its learning samples after the first iteration "
                                         "against one of the tiles' in the image (they are noisier: "
                                         "frame_guide.image_share); a fixed weight keeps every "
                                         "pixel unbiased; 0: none reaches the image")
    world_learn_fraction: float = Field(
        0.25, gt=0.0, le=1.0, description="world_scope frame: the learning pass's samples per pixel, as a "
                                           "share of spp (traced on top of the frame's spp; those close "
                                           "enough to the tiles' variance also reach the image: "
                                           "frame_guide.image_share)")
    reuse: Literal["none", "previous_frame"] = Field(
        "none", description="world_scope frame, an animation: a frame reuses the world guide of an earlier "
                            "frame instead of learning its own (previous_frame: the key frame of its group "
                            "of reuse_frames, refreshed by a short pass over this frame; "
                            "worker/engine/frame_guide.refresh_frame_guide); every frame stays bit-identical on "
                            "any worker")
    reuse_frames: int = Field(
        12, ge=1, le=1 << 20, description="reuse: frames per group (in the job's frame order); the group's key "
                                          "frame (reuse_key) learns its guide, the others reuse it")
    reuse_key: Literal["first", "middle"] = Field(
        "middle", description="reuse: which frame of a group learns the guide the others reuse (middle: "
                              "the frames it serves are at most half a group away)")
    reuse_key_learn_fraction: float = Field(
        1.0, gt=0.0, le=4.0, description="reuse: the learning pass of a group's key frame, as a share of spp "
                                         "(its guide serves the group: learnt longer than a frame's own, "
                                         "world_learn_fraction)")
    reuse_refresh: float = Field(
        0.0625, ge=0.0, le=1.0, description="reuse: samples per pixel of the refresh pass over a frame that "
                                            "reuses a guide, as a share of spp (0: the key frame's guide as "
                                            "it is)")

    @model_validator(mode="before")
    @classmethod
    def _fill_from_preset(cls, data: Any) -> Any:
        data = flatten(data)  # the tree people write (services/guiding_tree.py), or flat fields
        if isinstance(data, dict):
            preset = data.get("preset", "relay")
            if preset in GUIDING_PRESETS:  # an unknown name fails the field's own validation
                given = data
                data = {**GUIDING_PRESETS[preset], **given}
                if data.get("world_scope") == "tile" and "world_auto" not in given:
                    data["world_auto"] = False  # a preset's frame-only measurement, for a tile-scoped guide
        return data

    @model_validator(mode="after")
    def _check_adaptive(self) -> "GuidingSpec":
        if self.adaptive and self.collect_iterations is not None and self.collect_iterations < 2:
            raise ValueError("adaptive guiding (on in the farm preset) needs collect_iterations >= 2, a "
                             "uniform and a guided iteration to compare: leave collect_iterations unset, "
                             "raise it, or set adaptive to false")
        return self

    @model_validator(mode="after")
    def _check_world(self) -> "GuidingSpec":
        if (self.world_guide and self.pss_trees and self.world_from_bounce is not None
                and self.world_from_bounce < self.guided_bounces):
            raise ValueError(f"world_from_bounce {self.world_from_bounce} is one of the {self.guided_bounces} "
                             "bounces the PSS trees guide; a bounce takes one guide: raise world_from_bounce "
                             "or set pss_trees to false")
        if self.world_auto and self.world_guide and self.world_scope != "frame":
            raise ValueError("world_auto measures the frame's learning pass: it needs world_scope frame; "
                             "set world_scope to frame or world_auto to false")
        if self.reuse != "none" and not (self.enabled and self.world_guide and self.world_scope == "frame"):
            raise ValueError(f"reuse {self.reuse!r} reuses a frame's world guide: it needs world_guide on with "
                             "world_scope frame (the relay preset); set reuse to none or use the relay preset")
        if not self.pss_trees and not self.world_guide and self.enabled:
            raise ValueError("pss_trees and world_guide are both off: nothing guides; set enabled to false "
                             "to render unguided")
        return self

    @model_serializer(mode="wrap")
    def _as_tree(self, handler) -> dict:
        """Written as the tree (job records, the API's answers, the EXR header), read back as it."""
        return to_tree(handler(self))

    @classmethod
    def __get_pydantic_json_schema__(cls, core_schema, handler):
        # The API's schema shows the tree (its models made from these fields), not the flat fields.
        return handler(_GUIDING_TREE.__pydantic_core_schema__)

    @property
    def world_first_bounce(self) -> int:
        """The first bounce the world guide serves."""
        if self.world_from_bounce is not None:
            return self.world_from_bounce
        return self.guided_bounces if self.pss_trees else 0

    @classmethod
    def paper(cls, **fields) -> "GuidingSpec":
        """The paper's method, with ``fields`` changed."""
        return cls(preset="paper", **fields)

    @property
    def dims(self) -> int:
        return self.guided_bounces * self.dims_per_bounce


#: The nested models of the guiding tree (the API's schema), made from GuidingSpec's own fields.
_GUIDING_TREE = tree_model(GuidingSpec)


@dataclass(frozen=True)
class AovKind:
    """A first-hit channel a job may ask for (``RenderSpec.aovs``): Mitsuba's ``aov`` type, the
    EXR channels of its layer, and whether it keeps float32 whatever the film's component format
    (a depth or a position in half floats keeps 3 significant digits)."""

    mitsuba_type: str
    channels: str
    float32: bool = False


#: The AOVs by the names a job uses; the EXR layer is the name, its channels ``name.R`` etc.
AOVS: dict[str, AovKind] = {
    "albedo": AovKind("albedo", "RGB"),
    "normal": AovKind("sh_normal", "XYZ"),        # the shading normal, world space
    "geo_normal": AovKind("geo_normal", "XYZ"),
    "depth": AovKind("depth", "Z", float32=True),  # distance along the camera ray (0: no hit)
    "position": AovKind("position", "XYZ", float32=True),
    "uv": AovKind("uv", "UV"),
}

#: What the denoiser reads besides the beauty (Open Image Denoise's auxiliary images).
DENOISE_AOVS = ("albedo", "normal")


def aov_channel_names(names) -> list[str]:
    """The EXR channels of the AOVs ``names``, in order: ``albedo.R``, ``albedo.G``, ..., ``depth.Z``."""
    return [f"{name}.{channel}" for name in names for channel in AOVS[name].channels]


class RenderSpec(BaseModel):
    """How to render one frame of a scene."""

    model_config = ConfigDict(extra="forbid")

    spp: int = Field(64, ge=1, le=1 << 20)
    max_depth: int | None = Field(
        None, ge=-1, le=1024, description="longest path (Mitsuba's max_depth, -1 = infinite); default: the scene's, else 8")
    rr_depth: int = Field(5, ge=1, description="depth at which Russian roulette starts")
    resolution: tuple[int, int] | None = Field(
        None, description="(width, height): as if the film's width and height were set to it in the scene "
                          "(the camera's fov_axis rule then fixes the field of view, as in Mitsuba); "
                          "default: the scene's film")
    integrator: Literal["pss_guided", "path"] = "pss_guided"
    tile_size: int = Field(64, ge=8, le=1024, description="queued tile edge in pixels")
    guiding: GuidingSpec = Field(default_factory=GuidingSpec)
    aovs: list[Literal[tuple(AOVS)]] = Field(  # type: ignore[valid-type]
        default_factory=list, description="first-hit channels written as layers of the EXR (albedo, normal, "
                                          "geo_normal, depth, position, uv), weighed by the film's filter")
    aov_spp: int | None = Field(None, ge=1, le=1 << 20, description="samples per pixel of the AOVs; default: "
                                                                    "the smaller of spp and 32")
    noise_threshold: float | None = Field(
        None, gt=0.0, le=1.0, description="adaptive sampling: a guiding region (16x16 pixels) stops taking "
                                          "samples once its estimated relative standard error is below this "
                                          "(e.g. 0.02); spp is then the most a pixel gets, min_spp the "
                                          "fewest; null: every pixel gets spp (worker/engine/tile_runner.py)")
    min_spp: int | None = Field(
        None, ge=2, le=1 << 20, description="adaptive sampling: samples per pixel of the render iteration "
                                            "before the first stop decision (every pixel also has the "
                                            "collection's and learning's, sized from spp); default: a "
                                            "sixteenth of spp, at least 16 (at most spp)")
    background_spp: int | None = Field(
        16, ge=1, le=1 << 20, description="samples per pixel of a tile whose camera rays cannot reach the "
                                          "scene's bounding box (only the environment; pinhole cameras; "
                                          "worker/engine/scene_features.py), if fewer than spp; null: such tiles "
                                          "render at spp like the others")
    time_limit_s: float | None = Field(
        None, gt=0.0, le=7 * 86400.0, description="a time budget per frame, in seconds: the frame renders "
                                                   "at the spp that fits it (spp is then the most it gets), "
                                                   "chosen once per frame from pilot renders and the farm's "
                                                   "live workers (worker/engine/frame_budget.py); null: spp")
    denoise: bool = Field(False, description="also write a layer denoised by Intel Open Image Denoise with the "
                                             "albedo and normal AOVs (rendered for it if not asked for); the "
                                             "noisy beauty stays")

    @model_validator(mode="after")
    def _check(self) -> "RenderSpec":
        if self.resolution is not None and (min(self.resolution) < 1 or max(self.resolution) > 16384):
            raise ValueError(f"resolution {self.resolution} is out of range: use 1..16384 pixels per side")
        if self.noise_threshold is not None and self.guiding.combine == "inverse_variance":
            raise ValueError("noise_threshold gives pixels their own sample counts, which combine "
                             "inverse_variance cannot weigh: use combine all or last")
        if self.time_limit_s is not None and self.noise_threshold is not None:
            raise ValueError("time_limit_s and noise_threshold both decide how many samples a frame takes: "
                             "give one of them")
        if self.time_limit_s is not None and self.guiding.reuse != "none":
            raise ValueError("time_limit_s with guiding.reuse is not supported yet (a reused frame's key frame "
                             "would need its own budget first): drop one of them")
        if self.min_spp is not None and self.min_spp > self.spp:
            raise ValueError(f"min_spp {self.min_spp} is above spp {self.spp}: spp is the most a pixel gets")
        if len(set(self.aovs)) != len(self.aovs):
            raise ValueError(f"aovs {self.aovs} names one more than once")
        return self

    @property
    def rendered_aovs(self) -> list[str]:
        """The AOVs the tiles render: those asked for, and the denoiser's."""
        extra = [name for name in DENOISE_AOVS if self.denoise and name not in self.aovs]
        return list(self.aovs) + extra

    def learning_basis_spp(self, spp: int) -> int:
        """The spp a frame's learning pass and a tile's collection iterations are sized for: the
        frame's ``spp``; with ``noise_threshold``, where ``spp`` is only the most a pixel gets,
        sqrt(min_spp x spp) (spp / 4 with the default min_spp). Sized for the cap, a frame whose
        regions stopped at a quarter of it had spent three quarters of its samples learning: on
        veach-ajar that made adaptive sampling 0.8x a fixed budget at equal error (BENCHMARKS.md)."""
        if self.noise_threshold is None:
            return spp
        return max(1, round(math.sqrt(self.adaptive_min_spp(spp) * spp)))

    def adaptive_min_spp(self, spp: int | None = None) -> int:
        """Samples per pixel of the render iteration before adaptive sampling may stop a pixel,
        for a budget of ``spp`` (default: the spec's)."""
        spp = self.spp if spp is None else int(spp)
        return min(spp, self.min_spp if self.min_spp is not None else max(16, spp // 16))

    def aov_samples(self, spp: int | None = None) -> int:
        """Samples per pixel of the AOVs of a frame of ``spp`` (default: the spec's)."""
        return self.aov_spp if self.aov_spp is not None else min(self.spp if spp is None else int(spp), 32)

    @property
    def guided(self) -> bool:
        """True when samples come from trees (pss_guided with guiding on)."""
        return self.integrator == "pss_guided" and self.guiding.enabled


def cropped_film_message(resolution: tuple[int, int], crop_size: tuple[int, int],
                         crop_offset: tuple[int, int], film_size: tuple[int, int]) -> str:
    """Why ``resolution`` cannot be rendered: the film renders a crop window of its frame, whose
    place in another frame size is not defined (``resolution`` sets the film's width and height)."""
    return (f"resolution {resolution[0]}x{resolution[1]} cannot resize a film that renders a crop window "
            f"({crop_size[0]}x{crop_size[1]} at {crop_offset[0]},{crop_offset[1]} of {film_size[0]}x{film_size[1]}): "
            "leave resolution out, or remove the film's crop_offset_x/y and crop_width/height")


def reuse_key_frame(frames: list[int], frame: int, group: int, key: str = "first") -> int:
    """The frame whose world guide ``frame`` reuses (``GuidingSpec.reuse``): the job's frames in
    order cut into groups of ``group``, the ``key`` ("first" or "middle") of its group. A
    function of the job alone, so every worker picks the same key frame."""
    ordered = sorted(frames)
    position = bisect.bisect_left(ordered, frame)
    if position == len(ordered) or ordered[position] != frame:
        raise ValueError(f"frame {frame} is not one of the job's frames")
    start = position - position % group
    return ordered[start + _key_offset(len(ordered) - start, group, key)]


def reuse_key_frames(frames: list[int], group: int, key: str = "first") -> list[int]:
    """Every key frame of :func:`reuse_key_frame`, one per group."""
    ordered = sorted(frames)
    return [ordered[start + _key_offset(len(ordered) - start, group, key)] for start in range(0, len(ordered), group)]


def _key_offset(left: int, group: int, key: str) -> int:
    """Where the key frame sits in a group of min(group, left) frames."""
    if key == "first":
        return 0
    if key == "middle":  # (the frames it serves are at most half a group away)
        return (min(group, left) - 1) // 2
    raise ValueError(f"reuse_key {key!r}: use first or middle")


@dataclass(frozen=True)
class Tile:
    """A rectangle of a frame, in pixels: the unit of work in the queue."""

    index: int
    x0: int
    y0: int
    width: int
    height: int


def tile_count(width: int, height: int, tile_size: int) -> int:
    """How many tiles :func:`split_tiles` makes, without making them (a job's size is checked
    from this before anything is built)."""
    return -(-width // tile_size) * -(-height // tile_size)


def split_tiles(width: int, height: int, tile_size: int) -> list[Tile]:
    """Row-major tiles of ``tile_size`` pixels; the last row and column may be smaller."""
    tiles = []
    for y0 in range(0, height, tile_size):
        for x0 in range(0, width, tile_size):
            tiles.append(Tile(len(tiles), x0, y0, min(tile_size, width - x0), min(tile_size, height - y0)))
    return tiles


if __name__ == "__main__":  # python -m services.render_spec > docs/knobs.md
    from services.guiding_tree import knobs_page

    print(knobs_page(GuidingSpec), end="")

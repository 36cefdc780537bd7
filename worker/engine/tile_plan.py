"""What renders a tile, decided before its first sample: Mitsuba's path, the farm's trees, the relay.

A tile renders with

- **Mitsuba's path** where guiding has nothing to gain: the scene has nothing to guide, the
  tile sees only the background (``RenderSpec.background_spp``), or the frame's learning pass
  found that hardly any unguided sample misses the light, or that its learnt directions do not
  pay for their cost (``GuidingSpec.world_min_efficiency``; worker/engine/frame_guide.py);
- **the first-bounce trees alone** (the farm preset, adaptive) where the frame's guide does not
  pay but samples still miss the light;
- **the relay**: the trees and the frame's world guide (learnt once per frame, or reused from a
  key frame's), or a world guide the tile learns itself (``world_scope`` tile).

The plan also lists the iterations of the schedule (worker/engine/schedule.py) and what the frame
decided, for the tile's statistics. Deciding spends no samples of the tile: the frame's learning
pass runs here only when this tile is the frame's first on this worker.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from services.render_spec import GuidingSpec, Tile
from worker.engine.schedule import Iteration, plan_iterations


@dataclass
class TilePlan:
    """How one tile renders (see the module's docstring)."""

    budget: int               # samples per pixel of the tile (a background tile's may be fewer)
    frame_budget: int         # the frame's samples per pixel (the AOVs keep it)
    background: bool          # the tile's camera rays can reach only the background
    guided: bool              # the guided kernel guides (trees or world guide); False: unguided
    guiding: GuidingSpec      # the spec's, or the farm preset's where the frame's guide does not pay
    native_path: bool         # Mitsuba's path traces every iteration
    world: object = None      # the WorldGuide the kernel samples after the first bounce, or None
    frame: object = None      # the frame's LearntFrame (world_scope frame), its guide used or not
    frame_guide_s: float = 0.0  # learning the frame's guide, when this tile was the frame's first
    iterations: list[Iteration] = field(default_factory=list)
    report: dict = field(default_factory=dict)  # what the frame decided, into the tile's timings

    @property
    def uses_trees(self) -> bool:
        """The first-bounce k-d trees guide (and collect) in this tile."""
        return self.guided and self.guiding.pss_trees

    @property
    def adaptive(self) -> bool:
        """Adaptive guiding (worker/engine/adaptive.py) decides per region before the render iteration:
        it needs a uniform and a guided collection iteration to compare."""
        return self.guided and self.guiding.adaptive and sum(it.collect for it in self.iterations) >= 2


def plan_tile(renderer, tile: Tile, seed_key: tuple, budget: int, frame_guide=None) -> TilePlan:
    """The plan of ``tile`` of ``renderer``'s frame at ``budget`` spp; ``frame_guide`` is the
    frame's learnt guide if the caller has it (the farm's cache), else the renderer learns it
    (or finds the one it kept)."""
    spec, guiding = renderer.spec, renderer.spec.guiding
    background = renderer.background_only(tile)
    plan = TilePlan(budget=min(budget, spec.background_spp) if background else budget, frame_budget=budget,
                    background=background, guided=spec.guided, guiding=guiding, native_path=False)
    # Work the scene cannot use (worker/engine/scene_features.py): a frame with nothing to guide, or a
    # tile whose rays can only see the background, renders with Mitsuba's path.
    if plan.guided and (background or renderer.features.nothing_to_guide):
        plan.guided, plan.native_path = False, True
    elif renderer.frame_scoped_world:
        _follow_the_frame(renderer, plan, seed_key, frame_guide)
    elif renderer.world_layout is not None and plan.guided:
        plan.world = renderer.new_world_guide()  # the tile learns its own (world_scope tile)
    if renderer.features.skips:
        plan.report["scene_skips"] = renderer.features.skips
    plan.iterations = plan_iterations(plan.budget, plan.guiding if plan.guided else None,
                                      spec.learning_basis_spp(plan.budget))
    return plan


def _follow_the_frame(renderer, plan: TilePlan, seed_key: tuple, frame_guide) -> None:
    """A world_scope frame tile: sample the frame's guide where it pays, else render as the
    frame's learning pass decided (the farm's trees, or Mitsuba's path)."""
    guiding = plan.guiding
    t0 = time.perf_counter()
    # (Without the job's frames, a frame that reuses guides is its own group's key frame.)
    frame = frame_guide if frame_guide is not None else renderer.frame_guide(
        seed_key, plan.budget, key_frame=guiding.reuse != "none")
    plan.frame_guide_s = time.perf_counter() - t0
    plan.frame, plan.world = frame, frame.world
    zero_ratio = frame.zero_ratio
    if not frame.pays:
        # Most of the frame's unguided samples already find light: it renders as the farm preset
        # would, with adaptive first-bounce trees, or, where hardly any sample misses the light,
        # with Mitsuba's path alone. (A frame whose learnt directions measured no gain worth
        # their cost has spent its learning: Mitsuba's path, the cheapest kernel, renders it.)
        plan.native_path = (zero_ratio is not None and zero_ratio < guiding.trees_zero_ratio) or \
            frame.direction_gain is not None
        plan.world = None
        plan.guiding = guiding.model_copy(update={"world_guide": False, "adaptive": True})
        plan.guided = plan.guiding.pss_trees and not plan.native_path
    if guiding.world_auto:
        renders_as = ("path" if plan.native_path else "farm") if plan.world is None else (
            "relay" if plan.world.directions else "lights")
        plan.report.update(renders_as=renders_as, world_zero_ratio=zero_ratio)
        if frame.light_gain is not None:
            plan.report["light_gain"] = frame.light_gain
        if frame.direction_gain is not None:  # the directions' measured efficiency
            plan.report.update(direction_gain=frame.direction_gain,
                               direction_cost=frame.direction_cost)
    if guiding.reuse != "none":  # drawn from its key frame's guide (refreshed), or its own
        plan.report["world_guide_reused"] = frame.reused

"""The world guide's weight bound (``world_weight_bound``, worker/engine/integrators/pss_guided.py).

Known answers: a bound of 1 leaves the guide no room at all (every vertex is BSDF-sampled, the
same bits as a guide probability of 0), a bound no path reaches changes no bit, and a bound in
between keeps the frame unbiased (tests/worker/test_unbiased.py has the statistical test)."""

import pytest

from services.render_spec import GuidingSpec, RenderSpec, split_tiles
from tests.worker.render_helpers import SCENES
from worker.engine.tile_runner import FrameRenderer

DOOR_GAP = SCENES / "door-gap" / "scene.xml"


def frame_bytes(**guiding) -> list[bytes]:
    spec = RenderSpec(spp=16, resolution=(32, 18), tile_size=16,
                      guiding=GuidingSpec(world_cells=8, world_min_records=4, world_auto=False, **guiding))
    renderer = FrameRenderer(DOOR_GAP, spec, {"frame": "5"})
    # Each variant learns its frame's guide with its own kernel: with a bound of 1, as with a guide
    # probability of 0, no direction of the learning is guided either, so both learn the same guide.
    return [renderer.render_tile(tile, ("bound", 1)).rgb.tobytes() for tile in split_tiles(32, 18, 16)]


def test_a_bound_of_one_leaves_the_guide_no_vertex_and_one_never_reached_changes_nothing():
    assert GuidingSpec().world_weight_bound == 4.0  # the default
    unbounded = frame_bytes(world_weight_bound=0.0)
    assert frame_bytes(world_weight_bound=1e9) == unbounded
    none = frame_bytes(world_weight_bound=1.0)
    assert none != unbounded
    assert none == frame_bytes(world_alpha=0.0)  # no guided direction anywhere: the same walk
    # 2 at alpha 0.5: a path's first guided vertex, no more (not the unbounded frame, not the unguided).
    assert frame_bytes(world_weight_bound=2.0) not in (unbounded, none)


@pytest.mark.parametrize("bound", [0.0, 1.0, 4.0])
def test_the_bound_must_not_be_negative(bound):
    assert GuidingSpec(world_weight_bound=bound).world_weight_bound == bound
    with pytest.raises(ValueError):
        GuidingSpec(world_weight_bound=-1.0)

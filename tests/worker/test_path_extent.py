"""The world guide's grid spans where the camera's paths go (worker/engine/path_extent.py)."""

import numpy as np

from services.render_spec import GuidingSpec, RenderSpec
from tests.worker.render_helpers import SCENES
from worker.engine.path_extent import MARGIN, trimmed_box
from worker.engine.tile_runner import FrameRenderer

SUN_ROOM = SCENES / "sun-room" / "scene.xml"  # a 6 x 6 x 2.6 m room inside a ground of 120 x 120 m


def test_the_box_leaves_out_the_few_far_vertices_and_keeps_the_many():
    rng = np.random.default_rng(3)
    room = rng.uniform([0, 0, 0], [6, 6, 2.6], size=(9900, 3))
    garden = rng.uniform([-60, -60, 0], [60, 60, 0], size=(100, 3))  # 1% seen through the window
    lo, hi = trimmed_box(np.concatenate([room, garden]), [-60, -60, 0], [60, 60, 2.6])
    # The trimmed quantiles sit just inside the room, the margin widens them by MARGIN of the extent.
    np.testing.assert_allclose(lo, [0 - MARGIN * 6, 0 - MARGIN * 6, 0], atol=0.25)
    np.testing.assert_allclose(hi, [6 + MARGIN * 6, 6 + MARGIN * 6, 2.6], atol=0.25)


def test_the_box_never_leaves_the_scene_and_a_flat_axis_keeps_the_scenes_extent():
    points = np.array([[0.0, 0.0, 1.0], [1.0, 2.0, 1.0], [2.0, 4.0, 1.0]] * 10)
    lo, hi = trimmed_box(points, [0.5, -1.0, 0.0], [10.0, 10.0, 2.0])
    assert lo[0] >= 0.5 and hi[0] <= 10.0
    assert (lo[2], hi[2]) == (0.0, 2.0)  # every vertex at z = 1: the scene's z range
    assert trimmed_box(np.zeros((0, 3)), [0, 0, 0], [1, 1, 1]) is None


def test_an_interior_inside_a_large_ground_gets_its_cells_in_the_room_on_every_renderer():
    spec = RenderSpec(spp=4, resolution=(32, 24))
    first = FrameRenderer(SUN_ROOM, spec).world_layout
    assert first == FrameRenderer(SUN_ROOM, spec).world_layout  # the probe is seeded: every worker's grid
    assert all(-3.6 < v < -2.9 for v in first.bbox_min[:2]) and all(2.9 < v < 3.6 for v in first.bbox_max[:2])
    scene_box = FrameRenderer(SUN_ROOM, spec.model_copy(
        update={"guiding": GuidingSpec(world_extent="scene")})).world_layout
    assert scene_box.bbox_min[0] < -59 and scene_box.bbox_max[1] > 59
    # The same number of cells, about 100 times denser in the room.
    assert np.prod(first.dims) <= spec.guiding.world_cells and np.prod(scene_box.dims) <= spec.guiding.world_cells
    room_cells = np.prod([d * 6.0 / (h - l) for d, l, h in zip(first.dims[:2], first.bbox_min, first.bbox_max)])
    room_cells_scene_box = np.prod([d * 6.0 / (h - l) for d, l, h in
                                    zip(scene_box.dims[:2], scene_box.bbox_min, scene_box.bbox_max)])
    assert room_cells > 50 * room_cells_scene_box

"""A frame's world guide (worker/engine/frame_guide.py, worker/farm/shared_frame_guide.py): its schedule, its
determinism, and one learning per frame across workers sharing a real Redis."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import redis

from services import keys
from compositor.assembly import assemble_frame, summarize
from services.render_spec import GuidingSpec, RenderSpec, split_tiles
from worker.engine.frame_guide import learn_frame_guide, learn_schedule, learn_spp
from worker.engine.learnt_frame import LearntFrame
from worker.farm.shared_frame_guide import SharedFrameGuides
from worker.engine.tile_runner import FrameRenderer
from tests.worker.render_helpers import SCENES

DOOR_GAP = SCENES / "door-gap" / "scene.xml"
# A dense guide (few cells, few records needed) so that these tiny frames learn one; kept on the
# zero ratio alone (world_min_efficiency 0): these tests are about the guide, not the decision.
FRAME_GUIDING = GuidingSpec(preset="relay", world_scope="frame", world_cells=8, world_min_records=4,
                            world_min_efficiency=0.0)


def test_learning_iterations_double_and_sum_to_the_budget():
    assert learn_schedule(1) == [1]
    assert learn_schedule(2) == [2]
    assert learn_schedule(3) == [1, 2]
    assert learn_schedule(8) == [1, 2, 5]
    assert learn_schedule(15) == [2, 4, 9]
    assert learn_schedule(32) == [4, 8, 20]
    assert learn_schedule(0) == []
    for total in range(1, 300):
        schedule = learn_schedule(total)
        assert sum(schedule) == total and all(b >= a for a, b in zip(schedule, schedule[1:]))
    assert learn_spp(64, 0.125) == 8 and learn_spp(2, 0.125) == 1


def new_renderer():
    return FrameRenderer(DOOR_GAP, RenderSpec(spp=16, resolution=(32, 18), tile_size=16, guiding=FRAME_GUIDING),
                         {"frame": "5"})


@pytest.fixture(scope="module")
def renderer():
    return new_renderer()


def test_every_tile_starts_from_the_same_frame_guide_and_gets_the_same_bits_from_its_bytes(renderer):
    guide = learn_frame_guide(renderer, ("seed", 5), 16)
    assert guide.world.learnt_cells > 0
    again = learn_frame_guide(renderer, ("seed", 5), 16)
    np.testing.assert_array_equal(again.world.arrays.prob, guide.world.arrays.prob)   # deterministic
    other_seed = learn_frame_guide(renderer, ("seed", 6), 16)
    assert not np.array_equal(other_seed.world.arrays.prob, guide.world.arrays.prob)  # ... from its seeds
    shipped = renderer.load_frame_guide(guide.to_bytes())
    for tile in split_tiles(32, 18, 16):
        a = renderer.render_tile(tile, ("seed", 5), frame_guide=guide)
        b = renderer.render_tile(tile, ("seed", 5), frame_guide=shipped)
        c = renderer.render_tile(tile, ("seed", 5))  # learnt by the renderer itself
        for other in (b, c):
            np.testing.assert_array_equal(other.rgb, a.rgb)
            np.testing.assert_array_equal(other.variance, a.variance)
            assert other.regions == a.regions
        assert a.timings["world_learnt_cells"] >= guide.world.learnt_cells
    # The tiles only read it: the frame's guide is what it was.
    np.testing.assert_array_equal(guide.world.arrays.prob, again.world.arrays.prob)


def test_workers_learn_a_frame_guide_once_and_take_over_a_dead_workers_lock(redis_url):
    client = redis.Redis.from_url(redis_url)
    first = SharedFrameGuides(client, "worker-a", lock_ttl_s=2.0)
    second = SharedFrameGuides(client, "worker-b", lock_ttl_s=2.0)
    renderers = {"worker-a": new_renderer(), "worker-b": new_renderer()}  # each worker loads its own
    # Two workers ask at once: one learns, the other waits for it and loads the bytes. Each
    # worker's heartbeat renews its lock while it learns, as farm_worker's does (without it a
    # learning pass slowed past the 2 s by a loaded machine lost its lock and both learnt).
    got = {}
    threads = [threading.Thread(target=lambda s=s: got.setdefault(
        s.name, s.get("job1", 5, renderers[s.name], ("seed", 5)))) for s in (first, second)]
    beating = threading.Event()

    def heartbeats():
        while not beating.wait(0.2):
            first.renew()
            second.renew()

    heart = threading.Thread(target=heartbeats)
    heart.start()
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    # A worker that merged every iteration renders from its own guide at once, and its learning
    # image comes from the one that finishes it (or it loaded the finished guide: it came late).
    for guide in got.values():
        guide.image()
    beating.set()
    heart.join()
    assert first.learnt + second.learnt == 1 and first.loaded + second.loaded <= 1
    np.testing.assert_array_equal(got["worker-a"].world.arrays.prob, got["worker-b"].world.arrays.prob)
    assert client.get(keys.frame_guide("job1", 5)) is not None
    assert client.get(keys.frame_guide_lock("job1", 5)) is None  # released
    # Asked again, a worker uses the guide its renderer holds: no Redis read, no learning.
    counts = (first.learnt, first.loaded)
    assert first.get("job1", 5, renderers["worker-a"], ("seed", 5)) is got["worker-a"]
    assert (first.learnt, first.loaded) == counts

    # A worker died while learning frame 6: its lock expires, and the next worker learns it.
    client.set(keys.frame_guide_lock("job1", 6), "dead-worker", px=600)
    learnt_before, start = second.learnt, time.monotonic()
    guide = second.get("job1", 6, renderers["worker-b"], ("seed", 6))
    guide.image()  # (the learning image, finished beside the tiles)
    assert time.monotonic() - start >= 0.5  # it waited for the dead worker's lock
    assert second.learnt == learnt_before + 1
    assert guide.world.learnt_cells > 0 and client.get(keys.frame_guide("job1", 6)) is not None


# ------------------------------------------- world_auto: does the frame need the guide? ---
DIRECT = SCENES / "direct" / "scene.xml"


def test_a_frame_whose_samples_find_their_light_drops_the_guide_and_renders_as_the_farm_preset():
    """... with the learning pass's one unguided sample per pixel in the image too (count
    weights, frame_guide.image_share): the tiles are the farm preset's samples bit for bit,
    and their pixels (64 x the farm's + the learning's) / 65."""
    # direct: one area light seen by every vertex: most paths and emitter samples find light.
    spec = RenderSpec(spp=64, resolution=(32, 32), tile_size=16,
                      guiding=GuidingSpec(preset="relay", world_cells=8, world_min_records=4))
    assert spec.guiding.world_auto  # the relay preset measures
    relay = FrameRenderer(DIRECT, spec)
    guide = learn_frame_guide(relay, ("seed", 1), 64)
    assert guide.zero_ratio < spec.guiding.world_zero_ratio and not guide.pays
    assert guide.world.learnt_cells == 0  # learning stopped after the first (unguided) iteration
    shipped = relay.load_frame_guide(guide.to_bytes())
    assert not shipped.pays and shipped.zero_ratio == guide.zero_ratio
    learnt = shipped.learning_image
    assert learnt.count == 1
    np.testing.assert_array_equal(learnt.mean, guide.learning_image.mean)

    farm = FrameRenderer(DIRECT, spec.model_copy(update={"guiding": GuidingSpec(preset="farm")}))
    results = []
    for tile in split_tiles(32, 32, 16):
        ours, theirs = relay.render_tile(tile, ("seed", 1), frame_guide=shipped), farm.render_tile(tile, ("seed", 1))
        learnt_tile = learnt.mean.reshape(32, 32, 3)[tile.y0:tile.y0 + tile.height, tile.x0:tile.x0 + tile.width]
        np.testing.assert_allclose(ours.rgb, (64 * theirs.rgb.astype(np.float64) + learnt_tile) / 65,
                                   rtol=1e-5, atol=1e-7)
        assert (ours.spp == 65).all() and (theirs.spp == 64).all()
        assert ours.timings["renders_as"] == "farm" and ours.timings["learning_spp_in_image"] == 1
        assert ours.timings["world_zero_ratio"] == guide.zero_ratio
        assert "world_learnt_cells" not in ours.timings
        results.append(ours)
    # ... and the frame's stats say so.
    summary = summarize(assemble_frame(32, 32, results)[3])
    assert summary["renders_as"] == "farm" and summary["world_zero_ratio"] == guide.zero_ratio
    assert summary["learning_spp_in_image"] == 1


def test_a_frame_lit_through_a_door_gap_keeps_its_guide_and_weighs_its_learning_samples_down(renderer):
    """A directional frame's learning samples after the first iteration (2-4x the tiles'
    variance per sample: image_share) reach the image at a fixed weight each,
    directional_learning_weight (1/2) of a tile sample's: pixels = (16 x the tile's own +
    1/2 x n x the learning's) / (16 + n / 2), the tile's own samples unchanged."""
    guide = learn_frame_guide(renderer, ("seed", 5), 64)  # 16 learning spp: [1, 2, 4, 9]
    assert renderer.spec.guiding.world_auto
    assert guide.zero_ratio >= renderer.spec.guiding.world_zero_ratio and guide.pays
    assert guide.world.learnt_cells > 0
    learnt = renderer.load_frame_guide(guide.to_bytes()).learning_image  # (as shipped)
    assert learnt.count == 15 and learnt.sample_weight == 0.5
    none = renderer.load_frame_guide(guide.to_bytes())
    none.learning_image = None
    for tile in split_tiles(32, 18, 16):
        ours = renderer.render_tile(tile, ("seed", 5), frame_guide=guide)
        alone = renderer.render_tile(tile, ("seed", 5), frame_guide=none)
        learnt_tile = learnt.mean.reshape(18, 32, 3)[tile.y0:tile.y0 + tile.height, tile.x0:tile.x0 + tile.width]
        np.testing.assert_allclose(ours.rgb, (16 * alone.rgb.astype(np.float64) + 7.5 * learnt_tile) / 23.5,
                                   rtol=1e-5, atol=1e-7)
        assert ours.timings["renders_as"] == "relay" and ours.timings["world_learnt_cells"] > 0
        assert ours.timings["learning_spp_in_image"] == 15 and (ours.spp == 31).all()
        assert alone.timings["learning_spp_in_image"] == 0 and (alone.spp == 16).all()
    # Weight 0: none of them does.
    spec = renderer.spec.model_copy(update={"guiding": FRAME_GUIDING.model_copy(
        update={"directional_learning_weight": 0.0})})
    assert learn_frame_guide(FrameRenderer(DOOR_GAP, spec, {"frame": "5"}), ("seed", 5), 64).learning_image is None


def test_the_measurement_is_for_frame_scoped_guides():
    assert GuidingSpec(preset="relay").world_auto
    assert not GuidingSpec(preset="relay", world_scope="tile").world_auto  # the preset's, dropped
    with pytest.raises(ValueError, match="world_auto measures the frame's learning pass"):
        GuidingSpec(preset="relay", world_scope="tile", world_auto=True)


def test_a_measured_learning_pass_decides_after_one_sample_per_pixel():
    from worker.engine.frame_guide import measured_schedule

    assert measured_schedule(128) == [1, 18, 36, 73]
    assert measured_schedule(8) == [1, 1, 2, 4]
    assert measured_schedule(2) == [1, 1] and measured_schedule(1) == [1]
    for total in range(1, 300):
        assert sum(measured_schedule(total)) == total and measured_schedule(total)[0] == 1


def test_a_frame_where_hardly_any_sample_misses_the_light_renders_with_mitsubas_path():
    # trees_zero_ratio 1: every frame that drops its world guide drops the trees too (the
    # default, 0.25, sends e.g. mitsuba-matpreview there). Its tiles are then Mitsuba's path,
    # what --integrator path renders from the same seeds, and the learning's one sample per
    # pixel (count weights: (32 x path's + the learning's) / 33).
    spec = RenderSpec(spp=32, resolution=(32, 32), tile_size=16,
                      guiding=GuidingSpec(preset="relay", world_cells=8, world_min_records=4, trees_zero_ratio=1.0))
    relay = FrameRenderer(DIRECT, spec)
    native = FrameRenderer(DIRECT, spec.model_copy(update={"integrator": "path"}))
    learnt = relay.frame_guide(("seed", 2)).learning_image
    assert learnt.count == 1
    for tile in split_tiles(32, 32, 16):
        ours, theirs = relay.render_tile(tile, ("seed", 2)), native.render_tile(tile, ("seed", 2))
        learnt_tile = learnt.mean.reshape(32, 32, 3)[tile.y0:tile.y0 + tile.height, tile.x0:tile.x0 + tile.width]
        np.testing.assert_allclose(ours.rgb, (32 * theirs.rgb.astype(np.float64) + learnt_tile) / 33,
                                   rtol=1e-5, atol=1e-7)
        assert ours.timings["renders_as"] == "path"
        assert {it["sampler"] for region in ours.regions for it in region["iterations"]} == {"path"}


# ------------------------------------------------------------ reuse across frames ---
def test_a_frames_key_frame_is_the_first_of_its_group_in_the_jobs_order():
    from services.render_spec import reuse_key_frame, reuse_key_frames

    frames = [7, 1, 2, 3, 4, 5, 10]  # as a job may list them; groups follow the sorted order
    assert [reuse_key_frame(frames, f, 3) for f in sorted(frames)] == [1, 1, 1, 4, 4, 4, 10]
    assert reuse_key_frames(frames, 3) == [1, 4, 10]
    assert [reuse_key_frame(frames, f, 1) for f in sorted(frames)] == sorted(frames)
    with pytest.raises(ValueError, match="frame 6 is not one of the job's frames"):
        reuse_key_frame(frames, 6, 3)


def test_reuse_needs_the_frames_world_guide():
    with pytest.raises(ValueError, match="reuse 'previous_frame' reuses a frame's world guide"):
        GuidingSpec(preset="farm", reuse="previous_frame")
    with pytest.raises(ValueError, match="world_scope frame"):
        GuidingSpec(preset="relay", world_scope="tile", reuse="previous_frame")
    assert GuidingSpec(reuse="previous_frame").reuse_frames == 12


def reuse_renderer(frame: int, **guiding):
    spec = RenderSpec(spp=16, resolution=(32, 18), tile_size=16,
                      guiding=FRAME_GUIDING.model_copy(update={"reuse": "previous_frame", **guiding}))
    return FrameRenderer(DOOR_GAP, spec, {"frame": str(frame)})


def test_a_reused_guide_is_its_key_frames_refreshed_over_the_frame_with_the_same_bits_on_any_worker():
    from worker.engine.frame_guide import refresh_frame_guide

    key_renderer, renderer = reuse_renderer(4), reuse_renderer(5)
    key = learn_frame_guide(key_renderer, ("seed", 4), 16, key_frame=True)
    own = learn_frame_guide(key_renderer, ("seed", 4), 16)
    assert key.world.records > own.world.records  # a key frame learns longer (reuse_key_learn_fraction 1, not 1/4)
    assert key.pays and key.learning_image is not None

    reused = refresh_frame_guide(renderer, ("seed", 5), 16, key)
    again = refresh_frame_guide(renderer, ("seed", 5), 16, key)
    # A worker that read the key frame's guide from Redis gets the same guide, and the same tiles.
    shipped_key = renderer.load_frame_guide(key.to_bytes())
    from_bytes = refresh_frame_guide(renderer, ("seed", 5), 16, shipped_key)
    for other in (again, from_bytes):
        np.testing.assert_array_equal(other.world.arrays.prob, reused.world.arrays.prob)
        np.testing.assert_array_equal(other.learning_image.mean, reused.learning_image.mean)
    # The key frame's records, and the refresh's on top of them; the decision is the key frame's.
    assert reused.world.records > key.world.records and reused.pays == key.pays and reused.zero_ratio == key.zero_ratio
    for name in key.world.STATE_FIELDS:
        assert (getattr(reused.world, name) >= getattr(key.world, name)).all()
    # Only this frame's samples reach its image: the refresh's 1 spp (1/16 of 16), never the key's.
    assert reused.learning_image.count == learn_spp(16, 0.0625) == 1
    assert key.learning_image.count > 1
    for tile in split_tiles(32, 18, 16):
        a = renderer.render_tile(tile, ("seed", 5), frame_guide=reused)
        b = renderer.render_tile(tile, ("seed", 5), frame_guide=from_bytes)
        np.testing.assert_array_equal(a.rgb, b.rgb)
        assert a.regions == b.regions
    # The key frame's guide is read, never changed.
    np.testing.assert_array_equal(shipped_key.world.arrays.prob, key.world.arrays.prob)

    # Without a refresh the frame draws from the key frame's guide as it is, with none of its pixels.
    bare = refresh_frame_guide(reuse_renderer(5, reuse_refresh=0.0), ("seed", 5), 16, key)
    np.testing.assert_array_equal(bare.world.arrays.prob, key.world.arrays.prob)
    assert bare.world.records == key.world.records and bare.learning_image is None


def test_a_guide_of_another_layout_or_scene_is_refused_when_seeding():
    from worker.engine.guiding.world_guide import GridLayout

    renderer = reuse_renderer(5)
    key = learn_frame_guide(renderer, ("seed", 5), 16, key_frame=True)
    other = renderer.new_world_guide(GridLayout((0, 0, 0), (1, 1, 1), (1, 1, 1)))
    with pytest.raises(ValueError, match="make this guide on the key frame's layout"):
        key.seed(other)
    # The guide's bytes name the grid it was learnt on: a frame whose scene box moved seeds on it.
    assert LearntFrame.layout_in(key.to_bytes()) == key.layout


def test_a_groups_key_frame_may_be_its_middle_one():
    from services.render_spec import reuse_key_frame, reuse_key_frames

    frames = list(range(1, 11))
    assert [reuse_key_frame(frames, f, 4, "middle") for f in frames] == [2, 2, 2, 2, 6, 6, 6, 6, 9, 9]
    assert reuse_key_frames(frames, 4, "middle") == [2, 6, 9]
    assert reuse_key_frames(frames, 4) == [1, 5, 9]


def test_the_directions_cost_is_counted_from_the_two_halves_vertices():
    from worker.engine.frame_guide import direction_cost

    assert direction_cost(np.array([300, 200]), 1.35) == pytest.approx(1.35 * 1.5)
    assert direction_cost(np.array([200, 200]), 1.2) == pytest.approx(1.2)
    assert np.isnan(direction_cost(np.array([10, 0]), 1.2))


def test_a_directional_frame_keeps_its_guide_only_where_the_measured_efficiency_pays():
    """After learning, a measuring pass draws from the learnt guide with its odd lanes the plain path
    tracer; the frame keeps the directions iff gain >= world_min_efficiency x cost
    (worker/engine/frame_guide.py). door-gap through its gap: the guide measures a gain; a bar no guide
    can pass drops it, and the frame renders with Mitsuba's path, every learning sample in its
    image."""
    def learn(min_efficiency):
        guiding = FRAME_GUIDING.model_copy(update={"world_min_efficiency": min_efficiency})
        spec = RenderSpec(spp=64, resolution=(32, 18), tile_size=16, guiding=guiding)
        renderer = FrameRenderer(DOOR_GAP, spec, {"frame": "5"})
        # 16 learning spp ([1, 2, 4, 9]), then a 4-spp measuring pass (world_measure_fraction 1/4).
        return renderer, learn_frame_guide(renderer, ("seed", 5), 64)

    renderer, kept = learn(1e-3)
    assert kept.pays and kept.direction_gain > 1.0 and 1.0 < kept.direction_cost < 3.0
    assert kept.learning_image.count == 15 + 4 and kept.learning_image.sample_weight == 0.5
    shipped = renderer.load_frame_guide(kept.to_bytes())
    assert (shipped.direction_gain, shipped.direction_cost) == (kept.direction_gain, kept.direction_cost)
    renderer, dropped = learn(1e3)
    assert not dropped.pays
    # The same samples decided both (counted, not timed): the same measured numbers.
    assert (dropped.direction_gain, dropped.direction_cost) == (kept.direction_gain, kept.direction_cost)
    # In the image: every learning sample at full weight (16 spp learnt, 4 measured).
    assert dropped.learning_image.count == 16 + 4 and dropped.learning_image.sample_weight == 1.0
    tile = renderer.render_tile(split_tiles(32, 18, 16)[0], ("seed", 5))
    assert tile.timings["renders_as"] == "path"  # (its learning spent: the cheapest kernel)
    assert tile.timings["direction_gain"] == dropped.direction_gain
    assert tile.timings["direction_cost"] == dropped.direction_cost
    # Off (0): no measuring pass, no numbers.
    off = learn_frame_guide(FrameRenderer(DOOR_GAP, RenderSpec(spp=64, resolution=(32, 18), tile_size=16,
                                                               guiding=FRAME_GUIDING), {"frame": "5"}),
                            ("seed", 5), 64)
    assert off.pays and off.direction_gain is None and off.direction_cost is None

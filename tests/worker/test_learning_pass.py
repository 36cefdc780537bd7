"""A frame's learning pass in parts (worker/engine/learning_pass.py): whatever order the parts are
traced and merged in, and whether they went through bytes (as between farm workers), the frame's
guide, decisions and learning image are the bits of a one-process learning pass."""

from __future__ import annotations

from pathlib import Path

import pytest

from services.render_spec import RenderSpec
from worker.engine.frame_guide import finish_learning, learn_frame_guide
from worker.engine.learning_pass import PART_ROWS, LearningPart, LearningPass, part_rows
from worker.engine.tile_runner import FrameRenderer

SCENES = Path(__file__).resolve().parents[2] / "scenes"


def test_parts_cover_every_row_once():
    for height in (1, 31, 32, 33, 90, 1080):
        rows = part_rows(height)
        assert rows[0][0] == 0 and rows[-1][1] == height
        assert all(a[1] == b[0] for a, b in zip(rows, rows[1:]))
        assert all(0 < y1 - y0 <= PART_ROWS for y0, y1 in rows)


@pytest.mark.parametrize("scene, params, renders_as", [
    ("door-gap", {"frame": "5"}, "relay"),     # directions: several iterations of world records
    ("many-lights", {}, "lights"),             # the light guide: its measuring iteration's GainMeter
])
def test_parts_in_any_order_and_through_bytes_give_the_one_process_guide(scene, params, renders_as):
    spec = RenderSpec(spp=32, resolution=(48, 72), tile_size=16)  # 3 parts of rows
    renderer = FrameRenderer(str(SCENES / scene / "scene.xml"), spec, params)
    alone = learn_frame_guide(renderer, ("parts", 1), 32)
    assert (alone.pays, alone.directions) == ((True, True) if renders_as == "relay" else (True, False))

    shared = LearningPass(renderer, ("parts", 1), 32)
    arrivals = {}  # iteration -> {part index: (as traced, as it arrived)}
    while not shared.done:
        count = len(shared.parts())
        assert count == 3
        parts = [shared.trace_part(index) for index in reversed(range(count))]
        # Every other part arrives as another worker would send it: its guide data now, its
        # samples only when the pass finishes.
        arrived = [LearningPart.from_bytes(shared, p.guide_bytes()) if p.index % 2 else p for p in parts]
        arrivals[shared.iteration] = {p.index: (p, a) for p, a in zip(parts, arrived)}
        shared.merge(arrived)
    assert shared.needs_pixels() == sorted(arrivals)
    for iteration in shared.needs_pixels():
        for sent, arrived in arrivals[iteration].values():
            if arrived is not sent:
                arrived.add_pixels(shared, sent.pixel_bytes())
        shared.add_pixels(iteration, [arrived for _, arrived in arrivals[iteration].values()])
    assert finish_learning(shared).to_bytes() == alone.to_bytes()


def test_merging_needs_every_part_of_the_iteration():
    renderer = FrameRenderer(str(SCENES / "door-gap" / "scene.xml"), RenderSpec(spp=16, resolution=(16, 40)),
                             {"frame": "5"})
    learning = LearningPass(renderer, ("parts", 2), 16)
    first = learning.trace_part(0)
    with pytest.raises(ValueError, match="needs parts 0-1"):
        learning.merge([first])
    with pytest.raises(ValueError, match="every part with its samples"):
        learning.add_pixels(0, [first])
    with pytest.raises(ValueError, match="at iteration 0"):
        learning.learning_samples()


def test_a_world_delta_adds_exactly_what_the_records_did():
    """WorldDelta keeps only the entries a part's records changed (energy and lit_bins share one
    support: a bin has energy exactly where it has lit records): added to an empty guide, it gives
    the dense sums, zero-valued and clamped records included."""
    import numpy as np

    from worker.engine.guiding.world_guide import GridLayout, WorldGuide
    from worker.engine.learning_pass import WorldDelta

    layout = GridLayout.for_box((0, 0, 0), (1, 1, 1), 8)
    dense, rng = WorldGuide(layout, capacity=layout.num_cells), np.random.default_rng(3)
    for _ in range(3):
        index = rng.integers(0, dense.energy.size, 5000)
        value = np.where(rng.random(5000) < 0.3, 0.0, rng.exponential(size=5000) ** 3)  # heavy tail: clamped
        dense.add(index, value, vertices=3000)
    again = WorldGuide(layout, capacity=layout.num_cells)
    WorldDelta.of(dense).add_to(again)
    for name in WorldGuide.STATE_FIELDS:
        np.testing.assert_array_equal(getattr(again, name), getattr(dense, name))
    assert again.records == dense.records == 15000


def test_a_wavefront_reading_a_guide_already_wrapped_gives_the_bits_of_a_fresh_tracer():
    """The tracer wraps a built guide's arrays once (wavefront._world_inputs) and gives each later
    wavefront its own lanes: part 1 traced after part 0 (the guide's inputs kept, other lanes)
    is part 1 traced by a tracer that never saw the guide."""
    import numpy as np

    spec = RenderSpec(spp=32, resolution=(48, 72), tile_size=16)
    passes = []
    for _ in range(2):
        renderer = FrameRenderer(str(SCENES / "door-gap" / "scene.xml"), spec, {"frame": "5"})
        learning = LearningPass(renderer, ("cache", 1), 32)
        learning.merge([learning.trace_part(index) for index in range(len(learning.parts()))])
        passes.append(learning)  # at iteration 1: a built guide and the roulette's region means
    passes[0].trace_part(0)
    after_another, fresh = passes[0].trace_part(1), passes[1].trace_part(1)
    np.testing.assert_array_equal(after_another.sums.rgb, fresh.sums.rgb)
    np.testing.assert_array_equal(after_another.lum_sum, fresh.lum_sum)


def test_an_iterations_parts_are_added_in_part_order_whatever_order_they_arrive():
    """Floating-point sums depend on their order: with this seed, adding door-gap's three parts
    last to first would change bits of the guide (checked by adding them so). Merged in any
    order, they give the in-order pass's bytes."""
    spec = RenderSpec(spp=32, resolution=(48, 72))
    renderer = FrameRenderer(str(SCENES / "door-gap" / "scene.xml"), spec, {"frame": "5"})
    in_order = learn_frame_guide(renderer, ("o", 1), 32).to_bytes()
    reversed_arrival = LearningPass(renderer, ("o", 1), 32)
    while not reversed_arrival.done:
        reversed_arrival.merge([reversed_arrival.trace_part(i) for i in reversed(range(len(reversed_arrival.parts())))])
    assert finish_learning(reversed_arrival).to_bytes() == in_order
    assert [p.index for p in reversed_arrival.pixels[0]] == [0, 1, 2]

"""A frame's learnt guide: the world guide (only the distribution) and the frame's decisions, one blob."""

from __future__ import annotations

import io
import threading
import zlib

import numpy as np
import pytest

from tests.worker.guiding.test_world_guide import random_guide
from worker.engine.accumulate import LearntImage
from worker.engine.guiding.world_guide import WorldGuide
from worker.engine.learnt_frame import LearntFrame


def empty_like(guide: WorldGuide) -> WorldGuide:
    return WorldGuide(guide.layout, capacity=guide.capacity, resolution=guide.resolution,
                      min_records=guide.min_records)


def test_the_decisions_and_the_learning_image_travel_with_the_guide():
    guide, _ = random_guide(seed=4)
    image = LearntImage(np.full((6, 3), 0.25), np.full(6, 0.5), count=3, sample_weight=0.5)
    frame = LearntFrame(guide, pays=False, zero_ratio=0.42, light_gain=None, direction_gain=1.3,
                        direction_cost=1.4, reused=True, learning_image=image)
    shipped = LearntFrame.from_bytes(empty_like(guide), frame.to_bytes())
    assert (shipped.pays, shipped.zero_ratio, shipped.light_gain, shipped.direction_gain, shipped.direction_cost,
            shipped.reused) == (False, 0.42, None, 1.3, 1.4, True)
    np.testing.assert_array_equal(shipped.world.arrays.prob, guide.arrays.prob)
    assert shipped.learning_image.count == 3 and shipped.learning_image.sample_weight == 0.5
    np.testing.assert_array_equal(shipped.learning_image.mean, image.mean)


def test_the_world_guide_carries_no_decision_of_a_frame():
    guide, _ = random_guide(seed=5)
    assert not {"pays", "zero_ratio", "light_gain", "direction_gain", "reused", "learning_count"} & set(guide.state_arrays())
    assert not any(hasattr(guide, name) for name in ("pays", "zero_ratio", "learning_image", "reused"))
    # A frame without decisions of its own yet: the guide uses it, nothing measured.
    plain = LearntFrame.from_bytes(empty_like(guide), LearntFrame(guide).to_bytes())
    assert plain.pays and plain.zero_ratio is None and plain.learning_image is None and not plain.reused


def test_a_key_frame_seeds_another_with_its_records_and_decisions_but_not_its_pixels():
    guide, _ = random_guide(seed=6)
    key = LearntFrame(guide, pays=True, zero_ratio=0.9,
                      learning_image=LearntImage(np.zeros((6, 3)), np.zeros(6), count=2))
    seeded = key.seed(empty_like(guide))
    assert seeded.reused and seeded.pays and seeded.zero_ratio == 0.9 and seeded.learning_image is None
    assert seeded.world is not guide and seeded.world.records == guide.records
    np.testing.assert_array_equal(seeded.world.arrays.prob, guide.arrays.prob)


def test_an_older_workers_blob_still_loads():
    """Blobs were compressed .npz files (a zip) before they were zlib'd .npz: a guide an older
    worker stored in Redis loads the same."""
    guide, _ = random_guide(seed=7)
    frame = LearntFrame(guide, pays=True, zero_ratio=0.7)
    buffer = io.BytesIO()
    with np.load(io.BytesIO(zlib.decompress(frame.to_bytes()))) as blob:
        np.savez_compressed(buffer, **{name: blob[name] for name in blob.files})
    older = buffer.getvalue()
    assert older[:2] == b"PK" and frame.to_bytes()[:2] != b"PK"
    loaded = LearntFrame.from_bytes(empty_like(guide), older)
    assert loaded.zero_ratio == 0.7 and loaded.pays
    np.testing.assert_array_equal(loaded.world.arrays.prob, guide.arrays.prob)
    assert LearntFrame.layout_in(older) == LearntFrame.layout_in(frame.to_bytes()) == guide.layout


def test_a_pending_learning_image_waits_for_its_fetch_and_fetches_again_after_a_failure():
    from worker.engine.learnt_frame import PendingImage

    image = LearntImage(np.ones((6, 3)), np.zeros(6), count=2)
    release, calls = threading.Event(), []

    def fetch():
        calls.append(1)
        release.wait(10)
        if len(calls) <= 2:
            raise ConnectionError("redis is away")
        return image

    frame = LearntFrame(object(), pending_image=PendingImage(fetch))
    assert frame.pending_image._thread.is_alive()  # (the fetch runs beside the caller)
    release.set()
    with pytest.raises(ConnectionError):  # the thread's fetch failed, and so does the first retry ...
        frame.image()
    assert frame.image() is image and len(calls) == 3  # ... the next retry gets it
    assert frame.image() is image and len(calls) == 3 and frame.pending_image is None

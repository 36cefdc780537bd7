"""The farm's one-maker-per-value rule for frame guides (worker/farm/shared_frame_guide.py), on a real
Redis: a worker that finds the lock taken does other work once (``meanwhile``), then waits;
learning ahead (``wait=False``) never waits and never makes what another worker is making."""

from __future__ import annotations

import threading
import time

import numpy as np
import redis

from worker.farm.shared_frame_guide import SharedFrameGuides


def guides(redis_url: str, name: str) -> SharedFrameGuides:
    return SharedFrameGuides(redis.Redis.from_url(redis_url), name, lock_ttl_s=5.0, poll_s=0.02)


def test_a_waiting_worker_does_its_other_work_once_then_takes_the_makers_value(redis_url):
    maker, waiter = guides(redis_url, "maker"), guides(redis_url, "waiter")
    started, release = threading.Event(), threading.Event()

    def slow_make() -> bytes:
        started.set()
        release.wait(10)
        return b"the guide"

    made = threading.Thread(target=maker._once, args=("value", "lock", slow_make))
    made.start()
    assert started.wait(10)
    other_work = []

    def meanwhile():
        other_work.append(time.monotonic())
        release.set()  # the maker finishes while the waiter works

    def must_not_make() -> bytes:
        raise AssertionError("the waiter made a value another worker held the lock for")

    assert waiter._once("value", "lock", must_not_make, meanwhile) == b"the guide"
    made.join(10)
    assert len(other_work) == 1


def test_without_waiting_a_held_lock_gives_none_and_a_free_one_makes_the_value(redis_url):
    first, second = guides(redis_url, "first"), guides(redis_url, "second")
    client = redis.Redis.from_url(redis_url)
    client.set("lock", b"first")
    assert second._once("value", "lock", lambda: b"never", wait=False) is None
    assert client.get("value") is None
    client.delete("lock")
    assert second._once("value", "lock", lambda: b"made", wait=False) == b"made"
    assert client.get("value") == b"made" and client.get("lock") is None
    # A value that exists is read, not made again.
    assert first._once("value", "lock", lambda: b"again", wait=False) == b"made"


class ClientThatLocksLate(redis.Redis):
    """A real Redis client that, just before its first lock attempt, runs ``before_lock``: it
    forces the interleaving where another worker stores the value and frees the lock between
    this worker's read of the value and its ``SET NX`` (it happened in CI: a frame's guide was
    learnt twice)."""

    before_lock = None

    def set(self, name, value, *args, nx=False, **kwargs):
        if nx and self.before_lock is not None:
            hook, self.before_lock = self.before_lock, None
            hook()
        return super().set(name, value, *args, nx=nx, **kwargs)


def test_a_value_stored_just_before_the_lock_is_won_is_read_not_made_again(redis_url):
    first = guides(redis_url, "first")
    late = SharedFrameGuides(ClientThatLocksLate.from_url(redis_url), "late", lock_ttl_s=5.0, poll_s=0.02)
    late.r.before_lock = lambda: first._once("value", "lock", lambda: b"first's guide")

    def must_not_make() -> bytes:
        raise AssertionError("made a value another worker had just stored")

    assert late._once("value", "lock", must_not_make) == b"first's guide"
    assert redis.Redis.from_url(redis_url).get("lock") is None  # and the lock is freed


def test_a_frame_learnt_in_parts_is_the_one_process_guide_and_its_parts_are_dropped(redis_url):
    """A worker that finds a part's lock held by a worker that died first does its other work
    (the learning begun elsewhere: in an animation, the next frame's guide), then waits for the
    lock to expire, traces that part itself, and stores the frame's guide: the bits of a
    one-process learning pass. Once the guide is in, the frame's learning hash is deleted."""
    from pathlib import Path

    from services import keys
    from services.render_spec import RenderSpec
    from worker.engine.frame_guide import learn_frame_guide
    from worker.engine.tile_runner import FrameRenderer

    scene = Path(__file__).resolve().parents[2] / "scenes" / "door-gap" / "scene.xml"
    spec = RenderSpec(spp=32, resolution=(32, 40), tile_size=16)  # 2 parts an iteration
    client = redis.Redis.from_url(redis_url)
    # What the dead worker left: the pass marked as begun by it, one part's lock.
    client.hset(keys.frame_learning("job", 5), "started", b"a-dead-worker")
    client.set(keys.frame_learning_part_lock("job", 5, 0, 1), b"a-dead-worker", px=300)
    survivor = SharedFrameGuides(client, "survivor", lock_ttl_s=5.0, poll_s=0.02)
    started, other_work = time.monotonic(), []
    guide = survivor.get("job", 5, FrameRenderer(str(scene), spec, {"frame": "5"}), ("seed", 5),
                         meanwhile=lambda: other_work.append(survivor.parts_traced))
    assert other_work == [0]  # before it traced anything, once
    assert time.monotonic() - started >= 0.3  # it waited for the dead worker's lock
    guide.image()  # (the learning image is finished beside the tiles: wait for it)
    assert survivor.parts_traced == 2 * 4 and survivor.learnt == 1  # 2 parts x [1, 1, 2, 4] spp iterations
    alone = learn_frame_guide(FrameRenderer(str(scene), spec, {"frame": "5"}), ("seed", 5), 32)
    assert guide.to_bytes() == alone.to_bytes() == client.get(keys.frame_guide("job", 5))
    assert not client.exists(keys.frame_learning("job", 5))


def test_a_learner_renders_from_its_own_merged_guide_while_another_finishes_the_learning_image(redis_url):
    """A worker that merged every iteration holds the frame's guide: ``get`` returns it at once,
    while the frame guide's lock is another worker's (the one finishing the learning image), and
    the image comes when that worker stores the frame's blob, the bits of a one-process pass. If
    the finisher dies instead, this worker's thread takes the finish over once its lock expires."""
    from pathlib import Path

    from services import keys
    from services.render_spec import RenderSpec
    from worker.engine.frame_guide import learn_frame_guide
    from worker.engine.tile_runner import FrameRenderer

    scene = Path(__file__).resolve().parents[2] / "scenes" / "door-gap" / "scene.xml"
    spec = RenderSpec(spp=32, resolution=(32, 40), tile_size=16)
    alone = learn_frame_guide(FrameRenderer(str(scene), spec, {"frame": "5"}), ("seed", 5), 32)
    client = redis.Redis.from_url(redis_url)
    for job, finisher_lives in (("lives", True), ("dies", False)):
        client.set(keys.frame_guide_lock(job, 5), b"the-finisher", px=60_000 if finisher_lives else 1500)
        worker = SharedFrameGuides(client, "worker", lock_ttl_s=5.0, poll_s=0.02)
        guide = worker.get(job, 5, FrameRenderer(str(scene), spec, {"frame": "5"}), ("seed", 5))
        assert guide.pending_image is not None and worker.learnt == 0  # its tiles may start now
        np.testing.assert_array_equal(guide.world.arrays.prob, alone.world.arrays.prob)  # the same guide
        if finisher_lives:
            time.sleep(0.2)
            assert guide.pending_image._thread.is_alive()  # (its image waits for the finisher's blob)
            client.set(keys.frame_guide(job, 5), alone.to_bytes())
        started = time.monotonic()
        image = guide.image()
        np.testing.assert_array_equal(image.mean, alone.learning_image.mean)
        assert guide.to_bytes() == alone.to_bytes() == client.get(keys.frame_guide(job, 5))
        assert worker.learnt == (0 if finisher_lives else 1)
        if not finisher_lives:
            assert time.monotonic() - started >= 0.5  # it waited for the dead finisher's lock

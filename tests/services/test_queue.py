"""The tile queue against a real Redis: claiming, fencing, exactly-once, reclaiming, retries."""

from __future__ import annotations

import time

from services import keys
from services.jobs import FrameStatus, JobStatus
from services.queue import ClaimOutcome, FailOutcome, HeartbeatOutcome, SubmitOutcome, TaskQueue
from tests.services.farm_helpers import fake_result, make_record


def take(queue: TaskQueue, consumer: str):
    """next_task + claim; returns (task, token)."""
    task = queue.next_task(consumer, block_ms=10)
    assert task is not None, "expected a task in the queue"
    outcome, token = queue.claim(task, consumer)
    assert outcome == ClaimOutcome.ok, token
    return task, token


def test_job_creation_queues_one_task_per_tile(farm):
    record = make_record(frames=(1, 2))
    state = farm.jobs.create(record, farm.queue)
    assert state.status == JobStatus.queued
    assert state.tiles_total == 2 * 4  # 32x18 in 16 px tiles: 2 x 2 per frame
    assert farm.redis.xlen(keys.task_stream("normal")) == 8


def test_a_whole_frame_goes_to_the_compositor_exactly_once(farm):
    record = make_record()
    farm.jobs.create(record, farm.queue)
    for _ in range(4):
        task, token = take(farm.queue, "w1")
        assert farm.queue.submit(task, token, "w1", fake_result(task.tile).to_bytes()) == SubmitOutcome.accepted
        # A retried submit of the same attempt is acknowledged but not counted again.
        assert farm.queue.submit(task, token, "w1", b"again") in (SubmitOutcome.stale, SubmitOutcome.duplicate)
    state = farm.jobs.get(record.id)
    assert state.status == JobStatus.running
    assert state.tiles_done == 4 and state.frames[0].status == FrameStatus.compositing
    assert farm.redis.xlen(keys.FRAME_STREAM) == 1
    assert farm.queue.next_task("w1", block_ms=10) is None
    assert farm.redis.xlen(keys.task_stream("normal")) == 0  # acked entries are deleted


def test_late_result_with_a_stale_token_is_rejected(farm, make_settings, redis_url):
    """Worker A goes silent, B takes the tile over after the idle timeout; A's late result loses."""
    queue = TaskQueue(farm.redis, idle_timeout_s=0.2, max_attempts=3)
    record = make_record(size=(16, 16))
    farm.jobs.create(record, queue)
    task_a, token_a = take(queue, "worker-a")
    time.sleep(0.3)  # no heartbeat from A
    task_b = queue.next_task("worker-b", block_ms=10)
    assert task_b is not None and task_b.reclaimed and task_b.message_id == task_a.message_id
    outcome, token_b = queue.claim(task_b, "worker-b")
    assert outcome == ClaimOutcome.ok and int(token_b) == int(token_a) + 1

    assert queue.heartbeat(task_a, token_a, "worker-a") == HeartbeatOutcome.lost
    assert queue.submit(task_a, token_a, "worker-a", fake_result(task_a.tile, 7.0).to_bytes()) == SubmitOutcome.stale
    assert queue.submit(task_b, token_b, "worker-b", fake_result(task_b.tile, 1.0).to_bytes()) == SubmitOutcome.accepted
    # B's heartbeat racing its own accepted submit: released, not "taken over" (A is still lost).
    assert queue.heartbeat(task_b, token_b, "worker-b") == HeartbeatOutcome.released
    assert queue.heartbeat(task_a, token_a, "worker-a") == HeartbeatOutcome.lost
    stored = farm.redis_bin.hgetall(keys.tile_result(record.id, 1, 0))
    assert stored[b"worker"] == b"worker-b" and stored[b"token"] == token_b.encode()

    state = farm.jobs.get(record.id)
    assert state.tiles_done == 1
    assert [e.worker for e in state.errors] == ["worker-a"] and "went silent" in state.errors[0].error
    assert farm.redis.hget(keys.COUNTERS, "tiles_reclaimed") == "1"


def test_a_tile_silent_since_before_redis_started_is_taken_over_without_counting_a_failure(farm):
    """A Redis restart silences every worker's heartbeat: a tile whose last heartbeat is older
    than the server is taken over as any silent tile, but not counted as a failed attempt (the
    same tile with a heartbeat after the start is: the test above)."""
    queue = TaskQueue(farm.redis, idle_timeout_s=0.2, max_attempts=1)  # one failure would fail the job
    record = make_record(size=(16, 16))
    farm.jobs.create(record, queue)
    task_a, token_a = take(queue, "worker-a")
    started_at = time.time() - float(farm.redis.info("server")["uptime_in_seconds"])
    # What the AOF brings back after a restart: the claim, with its last heartbeat before the start.
    farm.redis.hset(keys.tile_state(record.id, 1, 0), "heartbeat_at", started_at - 5.0)
    time.sleep(0.3)
    task_b = queue.next_task("worker-b", block_ms=10)
    assert task_b is not None and task_b.reclaimed
    outcome, token_b = queue.claim(task_b, "worker-b")
    assert outcome == ClaimOutcome.ok, token_b
    assert farm.redis.hget(keys.tile_state(record.id, 1, 0), "failures") is None
    state = farm.jobs.get(record.id)
    assert state.status == JobStatus.running and state.errors == []
    assert queue.submit(task_a, token_a, "worker-a", fake_result(task_a.tile).to_bytes()) == SubmitOutcome.stale
    assert queue.submit(task_b, token_b, "worker-b", fake_result(task_b.tile).to_bytes()) == SubmitOutcome.accepted


def test_heartbeat_keeps_a_long_tile_from_being_reclaimed(farm):
    queue = TaskQueue(farm.redis, idle_timeout_s=0.3, max_attempts=3)
    farm.jobs.create(make_record(size=(16, 16)), queue)
    task, token = take(queue, "worker-a")
    for _ in range(4):  # 0.6 s of rendering, a heartbeat every 0.15 s
        time.sleep(0.15)
        assert queue.heartbeat(task, token, "worker-a") == HeartbeatOutcome.ok
        assert queue.next_task("worker-b", block_ms=10) is None


def test_a_tile_that_fails_max_attempts_times_fails_its_job_with_the_error(farm):
    queue = TaskQueue(farm.redis, idle_timeout_s=60, max_attempts=2)
    record = make_record(size=(16, 16))
    farm.jobs.create(record, queue)
    task, token = take(queue, "w1")
    assert queue.fail(task, token, "w1", "RuntimeError: out of memory") == FailOutcome.retry
    task, token = take(queue, "w2")  # the requeued task, a fresh stream entry
    assert queue.fail(task, token, "w2", "RuntimeError: out of memory again") == FailOutcome.failed
    state = farm.jobs.get(record.id)
    assert state.status == JobStatus.failed
    assert state.error == "frame 1 tile 0 failed 2 times; last: RuntimeError: out of memory again"
    assert state.frames[0].status == FrameStatus.failed
    assert [e.attempt for e in state.errors] == [1, 2]
    assert queue.next_task("w1", block_ms=10) is None


def test_a_permanent_error_fails_the_job_at_once(farm):
    record = make_record()
    farm.jobs.create(record, farm.queue)
    task, token = take(farm.queue, "w1")
    assert farm.queue.fail(task, token, "w1", "the scene does not load", permanent=True) == FailOutcome.failed
    assert farm.jobs.get(record.id).error == "frame 1: the scene does not load"
    # The job's other tasks are dropped as workers reach them.
    for _ in range(3):
        task = farm.queue.next_task("w1", block_ms=10)
        assert farm.queue.claim(task, "w1")[0] == ClaimOutcome.skip
    assert farm.queue.next_task("w1", block_ms=10) is None


def test_workers_that_keep_dying_fail_the_tile(farm):
    queue = TaskQueue(farm.redis, idle_timeout_s=0.05, max_attempts=2)
    record = make_record(size=(16, 16))
    farm.jobs.create(record, queue)
    take(queue, "w1")
    time.sleep(0.1)
    take(queue, "w2")  # w1's attempt counts as failed
    time.sleep(0.1)
    task = queue.next_task("w3", block_ms=10)
    assert queue.claim(task, "w3")[0] == ClaimOutcome.failed
    state = farm.jobs.get(record.id)
    assert state.status == JobStatus.failed and "went silent" in state.error


def test_cancelled_job_drops_results_and_tasks(farm):
    record = make_record()
    farm.jobs.create(record, farm.queue)
    task, token = take(farm.queue, "w1")
    farm.jobs.cancel(record.id)
    assert farm.queue.submit(task, token, "w1", fake_result(task.tile).to_bytes()) == SubmitOutcome.inactive
    assert not farm.redis.exists(keys.tile_result(record.id, 1, task.tile.index))
    for _ in range(3):
        task = farm.queue.next_task("w1", block_ms=10)
        assert farm.queue.claim(task, "w1")[0] == ClaimOutcome.skip
    assert farm.jobs.get(record.id).status == JobStatus.cancelled


def test_hand_back_requeues_at_once_and_fences_the_old_attempt(farm):
    record = make_record(size=(16, 16))
    farm.jobs.create(record, farm.queue)
    task, token = take(farm.queue, "stopping-worker")
    assert farm.queue.hand_back(task, token, "stopping-worker")
    task2, token2 = take(farm.queue, "w2")
    assert farm.queue.submit(task, token, "stopping-worker", b"late") == SubmitOutcome.stale
    assert farm.queue.submit(task2, token2, "w2", fake_result(task2.tile).to_bytes()) == SubmitOutcome.accepted
    assert farm.jobs.get(record.id).errors == []  # handing back is not a failure


def test_higher_priority_lanes_are_served_first(farm):
    low, high = make_record(size=(16, 16), priority="low"), make_record(size=(16, 16), priority="high")
    farm.jobs.create(low, farm.queue)
    farm.jobs.create(high, farm.queue)
    assert farm.queue.next_task("w1", block_ms=10).job_id == high.id
    assert farm.queue.next_task("w1", block_ms=10).job_id == low.id


def test_a_tile_counts_in_the_first_histogram_bucket_it_does_not_exceed():
    from services.queue import TILE_SECONDS_LABELS, tile_seconds_bucket

    assert [tile_seconds_bucket(s) for s in (0.0, 0.1, 0.11, 7.0, 600.0, 600.5)] == \
        ["0.1", "0.1", "0.25", "10", "600", "+Inf"]
    assert TILE_SECONDS_LABELS[0] == "0.1" and TILE_SECONDS_LABELS[-1] == "+Inf"


def test_a_stale_task_behind_many_live_ones_is_found_in_one_look(farm):
    """The reclaim script scans the whole pending list (XPENDING's IDLE filter), not a window of it:
    two silent tiles among 25 whose worker keeps beating for the rest are taken over, one per look,
    and a look is due at most every reclaim_every_s (a quarter of the idle timeout)."""
    queue = TaskQueue(farm.redis, idle_timeout_s=0.4, max_attempts=3)
    assert queue.reclaim_every_s == 0.1
    record = make_record(size=(80, 80))  # 25 tiles
    farm.jobs.create(record, queue)
    taken = [take(queue, "worker-a") for _ in range(25)]
    silent = [taken[20][0], taken[22][0]]
    deadline = time.monotonic() + 0.6
    while time.monotonic() < deadline:  # A beats for every tile but one
        for task, token in taken:
            if task not in silent:
                assert queue.heartbeat(task, token, "worker-a") == HeartbeatOutcome.ok
        time.sleep(0.05)
    task_b = queue.next_task("worker-b", block_ms=10)
    assert task_b is not None and task_b.reclaimed and task_b.message_id == silent[0].message_id
    assert queue.next_task("worker-b", block_ms=10) is None  # the second is stale too, but no look is due
    time.sleep(queue.reclaim_every_s)
    task_c = queue.next_task("worker-b", block_ms=10)
    assert task_c is not None and task_c.reclaimed and task_c.message_id == silent[1].message_id


def test_a_job_that_requires_tags_goes_to_the_workers_that_have_them_first_and_only(farm):
    from services.queue import pools_for

    plain, gpu, gpu_highmem = make_record(), make_record(), make_record()
    gpu = gpu.model_copy(update={"requires": ["gpu"]})
    gpu_highmem = gpu_highmem.model_copy(update={"requires": ["highmem", "gpu"]})
    for record in (plain, gpu, gpu_highmem):
        farm.jobs.create(record, farm.queue)
    assert pools_for({"gpu"}, {"gpu", "gpu+highmem"}) == ["gpu", ""]
    assert pools_for({"gpu", "highmem"}, {"gpu", "gpu+highmem"}) == ["gpu+highmem", "gpu", ""]

    def taken(tags, consumer):
        queue = TaskQueue(farm.redis, tags=frozenset(tags))
        jobs = []
        while (task := queue.next_task(consumer, block_ms=10)) is not None:
            jobs.append(task.job_id)
        return jobs

    tiles = plain.tile_count(1)
    assert taken(set(), "untagged") == [plain.id] * tiles  # neither tagged job's tiles
    assert taken({"gpu"}, "gpu-only") == [gpu.id] * tiles  # the gpu job's; not the one that needs highmem too
    assert taken({"gpu", "highmem", "ssd"}, "big") == [gpu_highmem.id] * tiles

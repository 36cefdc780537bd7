"""Frame lists and job records."""

from __future__ import annotations

import pytest

from services.jobs import JobNotActive, JobNotFound, JobStatus, parse_frames
from tests.services.farm_helpers import make_record


@pytest.mark.parametrize("value, frames", [
    ("1-3", [1, 2, 3]), ("1-7:3", [1, 4, 7]), ("5, 1,2-3", [1, 2, 3, 5]), (4, [4]), ([3, 1], [1, 3]), ("0", [0]),
])
def test_parse_frames(value, frames):
    assert parse_frames(value) == frames


@pytest.mark.parametrize("value, message", [
    ("3-1", "must go up"), ("a-b", "not a frame range"), ("1,1", "appears twice"), ([], "empty"),
    ("1-20000", "at most"), ([-1], ">= 0"),
])
def test_parse_frames_says_what_is_wrong(value, message):
    with pytest.raises(ValueError, match=message):
        parse_frames(value)


def test_frame_params_set_frame_only_when_the_scene_declares_it():
    record = make_record(frames=(1, 2))
    record.params = {"light": "1"}
    record.per_frame = {2: {"light": "5"}}
    assert record.frame_params(1) == {"light": "1", "frame": "1"}
    assert record.frame_params(2) == {"light": "5", "frame": "2"}
    record.scene.param_names = ["light"]
    assert record.frame_params(2) == {"light": "5"}
    assert record.frame_spec(1).resolution == (32, 18)


def test_cancel_only_active_jobs(farm):
    record = make_record()
    farm.jobs.create(record, farm.queue)
    assert farm.jobs.cancel(record.id).status == JobStatus.cancelled
    with pytest.raises(JobNotActive, match="cancelled"):
        farm.jobs.cancel(record.id)
    with pytest.raises(JobNotFound):
        farm.jobs.get("nope")
    assert [s.record.id for s in farm.jobs.list()] == [record.id]
    assert farm.jobs.list(status=JobStatus.running) == []


def test_a_key_frames_guide_outlives_its_frame_until_the_job_ends(farm):
    # reuse: frames 1-4 in groups of 2, key frames 1 and 3 (the first of each). Compositing a
    # frame purges its own guide, but not a key frame's, which its group's frames still read;
    # the job's end purges those.
    from services import keys
    from services.render_spec import GuidingSpec

    record = make_record(frames=(1, 2, 3, 4), guiding=GuidingSpec(reuse="previous_frame", reuse_frames=2,
                                                                  reuse_key="first"))
    for frame in record.frames:
        farm.redis.set(keys.frame_guide(record.id, frame), "guide")
    farm.jobs.purge_tiles(record, [1, 2])
    assert [farm.redis.exists(keys.frame_guide(record.id, f)) for f in (1, 2, 3, 4)] == [1, 0, 1, 1]
    farm.jobs.purge_reused_guides(record)
    assert [farm.redis.exists(keys.frame_guide(record.id, f)) for f in (1, 2, 3, 4)] == [0, 0, 0, 1]
    # Without reuse a frame's guide goes with its frame.
    plain = make_record(frames=(1, 2))
    farm.redis.set(keys.frame_guide(plain.id, 1), "guide")
    farm.jobs.purge_tiles(plain, [1])
    assert not farm.redis.exists(keys.frame_guide(plain.id, 1))


def test_jobs_that_ended_before_the_retention_are_forgotten_and_the_others_kept(farm):
    import time

    from services import keys
    from tests.services.farm_helpers import fake_result

    now = time.time()
    old_done, old_running, new_cancelled = (make_record() for _ in range(3))
    for record in (old_done, old_running, new_cancelled):
        farm.jobs.create(record, farm.queue)
        farm.redis.sadd(keys.scene_jobs(record.scene.sha256), record.id)
    task = farm.queue.next_task("w1", block_ms=10)  # a tile of old_done: state and result keys
    _, token = farm.queue.claim(task, "w1")
    farm.queue.submit(task, token, "w1", fake_result(task.tile, 1.0).to_bytes())
    farm.redis.hset(keys.job(old_done.id), mapping={"status": "done", "finished_at": now - 7200})
    farm.redis.hset(keys.job(old_running.id), "status", "running")
    farm.jobs.cancel(new_cancelled.id)
    farm.redis.zadd(keys.JOB_INDEX, {old_done.id: now - 9000, old_running.id: now - 9000})

    assert farm.jobs.collect_ended(3600, now=now) == [old_done.id]
    assert not list(farm.redis.scan_iter(match=f"*{old_done.id}*"))  # every key of it, the index's entry
    assert not farm.redis.sismember(keys.scene_jobs(old_done.scene.sha256), old_done.id)
    with pytest.raises(JobNotFound):
        farm.jobs.get(old_done.id)
    assert {s.record.id for s in farm.jobs.list()} == {old_running.id, new_cancelled.id}
    assert farm.jobs.collect_ended(3600, now=now) == []
    assert farm.jobs.collect_ended(0, now=now + 1) == [new_cancelled.id]  # ended: kept no longer

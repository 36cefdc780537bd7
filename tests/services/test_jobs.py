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


def _stream_jobs(farm) -> list[str]:
    """The job of each task in the normal lane's stream, in queue order."""
    from services import keys

    return [fields["job"] for _, fields in farm.redis.xrange(keys.task_stream("normal", ""))]


def _owned(owner: str, **kwargs):
    record = make_record(**kwargs)
    record.owner = owner
    return record


def test_a_users_jobs_past_its_cap_are_held_and_start_oldest_first_as_its_own_end(farm):
    # Fair share in one lane: alice (cap 1) submits three jobs, then bob one. Only alice's first
    # has tiles queued; bob's come right after them, not after all of alice's. As alice's jobs
    # end, her held ones start in the order she submitted them.
    first, second, third = (_owned("alice") for _ in range(3))
    for record in (first, second, third):
        farm.jobs.create(record, farm.queue, max_running_jobs=1)
    bobs = _owned("bob")
    farm.jobs.create(bobs, farm.queue)
    assert _stream_jobs(farm) == [first.id] * 4 + [bobs.id] * 4  # four tiles a job
    held = farm.jobs.get(third.id)
    assert held.status == JobStatus.queued and held.held.startswith("held: user alice has 1 job rendering")
    assert farm.jobs.get(first.id).held is None and farm.jobs.rendering_count("alice") == 1
    assert farm.jobs.release_waiting(farm.queue) == {}  # her first still renders

    farm.jobs.cancel(first.id)
    assert farm.jobs.release_waiting(farm.queue) == {second.id: "queued"}
    assert _stream_jobs(farm)[-4:] == [second.id] * 4 and farm.jobs.get(second.id).held is None
    assert farm.jobs.get(third.id).held is not None
    farm.redis.hset(f"pssfarm:job:{second.id}", "status", "done")
    assert farm.jobs.release_waiting(farm.queue) == {third.id: "queued"}
    assert farm.jobs.release_waiting(farm.queue) == {}


def test_racing_releases_never_start_more_of_a_users_jobs_than_its_cap(farm):
    # Seven of a user's jobs under a cap of 2, then both rendering ones end; six callers release
    # at once (compositors, say): exactly two start, her oldest two held. Twenty rounds, as the
    # race's window is narrow (without the watch on her admissions, some round starts three).
    import threading

    from services.farm import Farm

    callers = [Farm.from_settings(farm.settings) for _ in range(6)]
    for round_ in range(20):
        owner = f"carol{round_}"
        records = [_owned(owner) for _ in range(7)]
        for record in records:
            farm.jobs.create(record, farm.queue, max_running_jobs=2)
        for record in records[:2]:
            farm.jobs.cancel(record.id)
        barrier, outcomes, errors = threading.Barrier(len(callers)), [], []

        def release(caller):
            barrier.wait()
            try:
                outcomes.append(caller.jobs.release_waiting(caller.queue))
            except Exception as exc:  # noqa: BLE001 - the test fails on any
                errors.append(exc)

        threads = [threading.Thread(target=release, args=(caller,)) for caller in callers]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        assert not errors, f"round {round_}: {errors[0]!r}"
        started = {job for outcome in outcomes for job in outcome}
        assert started == {records[2].id, records[3].id}, f"round {round_}"
        assert farm.jobs.rendering_count(owner) == 2
        assert [farm.jobs.get(r.id).held is not None for r in records[4:]] == [True] * 3
        for record in records[2:]:
            farm.jobs.cancel(record.id)
    for caller in callers:
        caller.close()


def test_a_job_after_another_is_held_for_its_cap_once_that_one_is_done(farm):
    dave_rendering, dependency = _owned("dave"), _owned("erin")
    farm.jobs.create(dave_rendering, farm.queue, max_running_jobs=1)
    farm.jobs.create(dependency, farm.queue)
    follower = _owned("dave")
    follower.after = [dependency.id]
    farm.jobs.create(follower, farm.queue, max_running_jobs=1)
    waiting = farm.jobs.get(follower.id)
    assert waiting.waiting_on == [dependency.id] and waiting.held is None  # its jobs first, then the cap
    farm.redis.hset(f"pssfarm:job:{dependency.id}", "status", "done")
    assert farm.jobs.release_waiting(farm.queue) == {}
    held = farm.jobs.get(follower.id)
    assert held.waiting_on == [] and held.held.startswith("held: user dave")
    farm.jobs.cancel(dave_rendering.id)
    assert farm.jobs.release_waiting(farm.queue) == {follower.id: "queued"}
    assert farm.jobs.get(follower.id).held is None


def test_an_admission_between_a_release_reading_the_count_and_acting_on_it_wins(farm):
    # The race above, made to happen: right after the release has counted frank's rendering jobs
    # (0 of his 1), another submit of his is admitted. The release must then not start his held
    # job too: it watches his admissions, so its MULTI fails and the job stays held.
    from services.jobs import JobStore

    class CountThenAdmit(JobStore):
        """A job store whose every count is followed, before it is acted on, by ``admit``."""

        admit = None

        def rendering_count(self, owner):
            count = super().rendering_count(owner)
            if self.admit is not None:
                admit, self.admit = self.admit, None
                admit()
            return count

    rendering, held, late = (_owned("frank") for _ in range(3))
    for record in (rendering, held):
        farm.jobs.create(record, farm.queue, max_running_jobs=1)
    farm.jobs.cancel(rendering.id)
    store = CountThenAdmit(farm.redis)
    store.admit = lambda: farm.jobs.create(late, farm.queue, max_running_jobs=1)
    assert store.release_waiting(farm.queue) == {}
    assert farm.jobs.get(late.id).held is None and farm.jobs.get(held.id).held is not None
    assert farm.jobs.rendering_count("frank") == 1
    # The same for a submit: one admitted in between makes the second wait.
    farm.jobs.cancel(late.id)
    store.admit = lambda: farm.jobs.release_waiting(farm.queue)  # admits the held one
    newest = _owned("frank")
    assert store.create(newest, farm.queue, max_running_jobs=1).held is not None
    assert farm.jobs.rendering_count("frank") == 1


def test_a_users_many_held_jobs_are_counted_once_per_pass_not_once_each(farm):
    # The compositor releases every step: a user's 200 held jobs must not each count the user's
    # 201 jobs (40,000 reads a step); one count per (user, cap) and pass.
    def hmget_calls() -> int:
        return int(farm.redis.info("commandstats").get("cmdstat_hmget", {}).get("calls", 0))

    records = [_owned("ivan") for _ in range(201)]
    for record in records:
        farm.jobs.create(record, farm.queue, max_running_jobs=1)
    before = hmget_calls()
    assert farm.jobs.release_waiting(farm.queue) == {}
    reads = hmget_calls() - before
    assert reads <= 3 * len(records), reads  # each held job's own read, and one count of ivan's jobs

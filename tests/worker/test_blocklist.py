"""A worker whose tiles of one job keep failing stops taking that job's tiles (worker_blocklist_after)."""

from __future__ import annotations

from services import keys
from tests.services.farm_helpers import make_record
from worker.farm.process import FarmWorker


def test_a_worker_that_failed_a_jobs_tiles_three_times_in_a_row_leaves_the_rest_to_the_others(farm):
    record = make_record(size=(64, 16))  # four tiles
    farm.jobs.create(record, farm.queue)
    worker = FarmWorker(farm, name="w-broken")
    for _ in range(2):
        worker._count_failure(record.id)
    assert farm.jobs.get(record.id).blocklist == []  # two in a row: not yet
    worker._count_failure(record.id)
    assert farm.jobs.get(record.id).blocklist == ["w-broken"]

    task = farm.queue.next_task("w-broken", block_ms=10)
    worker._work(task)  # given back unclaimed, not rendered
    assert farm.redis.hget(keys.tile_state(record.id, 1, task.tile.index), "owner") is None  # never claimed
    others = []
    while (other := farm.queue.next_task("w-fine", block_ms=10)) is not None:
        others.append(other.tile.index)
    assert sorted(others) == [0, 1, 2, 3]  # every tile, the given-back one included, for another worker

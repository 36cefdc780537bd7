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

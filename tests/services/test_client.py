"""The farm's Python client against a real API and Redis: each failure is a typed error whose
exit_code is the command line's for the same case (cli.connection), and wait(check=True) raises
JobFailed for a job that did not end done."""

from __future__ import annotations

from pathlib import Path

import pytest

from cli.connection import EXIT_JOB_FAILED, EXIT_UNREACHABLE, EXIT_USAGE
from services.client import (BadRequest, FarmClient, FarmError, FarmUnreachable, JobFailed, NotFound,
                             Unauthorized)
from services.stack import free_port
from tests.conftest import ApiServer

DOOR_GAP = Path(__file__).resolve().parents[2] / "scenes" / "door-gap" / "scene.xml"
TOKEN = "test-token"  # make_settings' own


@pytest.fixture
def api(redis_url, make_settings):
    with ApiServer(make_settings(redis_url)) as server:
        yield server


def test_each_refusal_is_a_typed_error_with_the_command_lines_exit_code(api):
    with FarmClient(api.url, TOKEN) as farm:
        with pytest.raises(NotFound) as missing:
            farm.job("no-such-job")
        with pytest.raises(BadRequest) as bad:
            farm.submit(DOOR_GAP, {"frames": "1", "spp": 0})
    with FarmClient(api.url, "a-wrong-token") as stranger, pytest.raises(Unauthorized) as refused:
        stranger.jobs()
    with FarmClient(f"http://127.0.0.1:{free_port()}", "t", timeout=2) as nowhere, \
            pytest.raises(FarmUnreachable) as unreachable:
        nowhere.jobs()
    assert [e.value.exit_code for e in (missing, bad, refused, unreachable)] == [EXIT_USAGE] * 3 + [EXIT_UNREACHABLE]
    assert "spp" in str(bad.value) and missing.value.status_code == 404
    assert all(isinstance(e.value, FarmError) for e in (missing, bad, refused, unreachable))


def test_waiting_with_check_raises_job_failed_for_a_cancelled_job(api):
    # No worker runs: the job stays queued until it is cancelled.
    with FarmClient(api.url, TOKEN) as farm:
        job = farm.submit(DOOR_GAP, {"frames": "1", "spp": 4, "resolution": [32, 18]})
        farm.cancel(job["id"])
        assert farm.wait(job["id"])["status"] == "cancelled"  # without check: the final job
        with pytest.raises(JobFailed) as failed:
            farm.wait(job["id"], check=True)
    assert failed.value.exit_code == EXIT_JOB_FAILED and failed.value.job["status"] == "cancelled"
    assert str(failed.value).startswith(f"job {job['id']} cancelled")


def test_the_clients_typed_answers_have_the_keys_the_api_sends():
    from api.schemas import FramePublic, JobPublic, WorkerPublic
    from services.client import Frame, Job, Worker

    for typed, model in ((Job, JobPublic), (Frame, FramePublic), (Worker, WorkerPublic)):
        assert set(typed.__annotations__) == set(model.model_fields), (typed.__name__, set(typed.__annotations__)
                                                                       ^ set(model.model_fields))

"""Every operation of the API's OpenAPI schema, fuzzed by schemathesis: no answer is a 5xx.

Requests are generated from the schema (valid and invalid bodies, parameters and paths) and
sent in process to the app, with the farm's bearer token and a real Redis of this module's
own. Where a path names a job, it names a real one (a random id would stop every request at
the 404 and test nothing behind it), except for the event stream, which would follow that job
until it ends. A server error (500, or a 503 without Retry-After: the designed 503s, a busy
upload bound or an unreachable Redis, carry one) fails the test with the request that caused
it. ``MAX_EXAMPLES`` per operation keeps the run short in ``make test``; raise it locally
(``PSSFARM_FUZZ_EXAMPLES=500``) for a longer hunt.

The schema is read from an app made at import (schemathesis's ``from_fixture`` fails under
pytest 9: it reads the removed ``Function._nodeid``); the module's fixture gives that app a
farm on its own Redis (Redis clients connect on first use, so the import-time farm never does;
the app's lifespan, which schemathesis starts once, uses whichever farm the app holds).
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, settings

from api.main import create_app
from services.farm import Farm
from services.settings import Settings
from tests.conftest import start_redis

MAX_EXAMPLES = int(os.environ.get("PSSFARM_FUZZ_EXAMPLES", "25"))
DOOR_GAP = Path(__file__).resolve().parents[2] / "scenes" / "door-gap" / "scene.xml"
TOKEN = "test-token"

APP = create_app(Settings(_env_file=None, redis_url="redis://127.0.0.1:1/0", api_token=TOKEN,
                          data_dir=tempfile.mkdtemp(prefix="pssfarm-fuzz-")))
schema = schemathesis.openapi.from_dict(APP.openapi())
schema.app = APP  # (what from_asgi sets: cases are called in process)


@pytest.fixture(scope="module")
def job_id(tmp_path_factory):
    """The id of a real job (two frames, queued: no worker runs), on the app's live farm."""
    url, redis_process = start_redis(tmp_path_factory.mktemp("fuzz-redis"))
    unused = APP.state.farm
    APP.state.farm = Farm.from_settings(Settings(_env_file=None, redis_url=url, api_token=TOKEN,
                                                 data_dir=tmp_path_factory.mktemp("fuzz-data")))
    APP.state.farm.queue.ensure_groups()  # (what the lifespan does when uvicorn serves it)
    spec = {"frames": "1-2", "spp": 4, "resolution": [32, 18], "tile_size": 16}
    response = TestClient(APP).post("/jobs", headers={"Authorization": f"Bearer {TOKEN}"},
                                    files={"scene": ("scene.xml", DOOR_GAP.read_bytes())},
                                    data={"spec": json.dumps(spec)})
    assert response.status_code == 201, response.text
    yield response.json()["id"]
    APP.state.farm.close()
    APP.state.farm = unused
    redis_process.terminate()
    redis_process.wait(10)


@schema.parametrize()
@settings(max_examples=MAX_EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck))
def test_no_request_gets_a_server_error(case, job_id):
    if "job_id" in (case.path_parameters or {}) and not case.path.endswith("/events"):
        case.path_parameters["job_id"] = job_id
    response = case.call(headers={"Authorization": f"Bearer {TOKEN}"})
    if response.status_code == 503:
        assert "retry-after" in {k.lower() for k in response.headers}, response.text
    else:
        assert response.status_code < 500, \
            f"{case.method} {case.formatted_path}: {response.status_code} {response.text[:500]}"

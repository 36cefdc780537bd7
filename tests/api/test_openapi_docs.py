"""The OpenAPI page (`/openapi.json`, shown at `/docs`) documents the farm's fields and routes:
each route says what it does, the fields users set or read have a description and an example,
the ``spec`` form field of ``POST /jobs`` points at JobCreate's schema, and every example on the
page is one the API itself accepts (each is validated against its own model here)."""

from __future__ import annotations

from typing import Annotated

import pytest
from pydantic import BaseModel, TypeAdapter

from api.main import create_app
from api.routes.users import UserCreate, UserCreated, UserPublic
from api.schemas import JobCreate, JobPublic, NotifySpec, WorkerPublic

#: The fields of the farm's features (users, pools, dependencies, notifications, full stores,
#: fair share), by the component that holds them: each needs a description and an example.
DOCUMENTED_FIELDS = {
    "JobCreate": ["after", "requires"],
    "JobPublic": ["after", "owner", "requires", "waiting_for_worker", "blocklist", "notify", "notifications",
                  "waiting_on", "held", "warning"],
    "NotifySpec": ["url", "events"],
    "WorkerPublic": ["tags"],
    "UserCreate": ["name", "role", "max_running_jobs"],
    "UserPublic": ["name", "role", "created_at", "max_running_jobs"],
    "UserCreated": ["token"],
}
MODELS: dict[str, type[BaseModel]] = {m.__name__: m for m in (
    JobCreate, JobPublic, NotifySpec, WorkerPublic, UserCreate, UserPublic, UserCreated)}


@pytest.fixture(scope="module")
def openapi(tmp_path_factory):
    from services.settings import Settings

    settings = Settings(api_token="docs-token", redis_url="redis://127.0.0.1:1/0",
                        data_dir=tmp_path_factory.mktemp("data"))
    return create_app(settings).openapi()  # builds the page; reaches no Redis


def test_every_route_says_what_it_does(openapi):
    undocumented = [f"{method.upper()} {path}" for path, ops in openapi["paths"].items()
                    for method, op in ops.items() if not (op.get("description") or "").strip()]
    assert undocumented == []


def test_the_features_fields_have_a_description_and_an_example(openapi):
    schemas = openapi["components"]["schemas"]
    missing = [f"{model}.{field}: {what}" for model, fields in DOCUMENTED_FIELDS.items() for field in fields
               for what in ("description", "examples") if what not in schemas[model]["properties"][field]]
    assert missing == []


def test_every_example_on_the_page_is_accepted_by_its_model(openapi):
    schemas = openapi["components"]["schemas"]
    checked = 0
    for name, model in MODELS.items():
        for example in schemas[name].get("examples", []):
            model.model_validate(example)
            checked += 1
        for field, shown in schemas[name]["properties"].items():
            for example in shown.get("examples", []):
                info = model.model_fields[field]  # (its constraints too: a pattern, a bound)
                TypeAdapter(Annotated[info.annotation, info]).validate_python(example)
                checked += 1
    assert checked >= 30  # (the page has that many; a lost examples list would show here)


def test_the_job_spec_form_field_points_at_job_create_and_its_example_submits(openapi):
    body = openapi["components"]["schemas"]["Body_create_job_jobs_post"]["properties"]["spec"]
    assert body["contentMediaType"] == "application/json"
    assert body["contentSchema"] == {"$ref": "#/components/schemas/JobCreate"}
    job_create = openapi["components"]["schemas"]["JobCreate"]
    assert {"frames", "spp", "after", "requires", "notify", "guiding"} <= set(job_create["properties"])
    assert JobCreate.model_validate(job_create["examples"][0]).frames == list(range(1, 25))
    refs = {ref.split("/")[-1] for ref in _refs(openapi)}
    assert refs <= set(openapi["components"]["schemas"]), refs - set(openapi["components"]["schemas"])


def _refs(node):
    if isinstance(node, dict):
        if isinstance(node.get("$ref"), str):
            yield node["$ref"]
        for value in node.values():
            yield from _refs(value)
    elif isinstance(node, list):
        for value in node:
            yield from _refs(value)

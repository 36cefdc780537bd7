"""Users and roles over HTTP (services/users.py, api/routes/users.py): per-user tokens, stored
hashed; admin / submit / view; a submit user sees and acts on its own jobs only; a revoked token
is refused; a user's cap on jobs at once holds the ones past it."""

from __future__ import annotations

import json

import httpx
import pytest
import redis

from tests.api.test_jobs_api import DOOR_GAP, SPEC
from tests.conftest import ApiServer

ADMIN = {"Authorization": "Bearer test-token"}


@pytest.fixture
def api(redis_url, make_settings):
    with ApiServer(make_settings(redis_url)) as server:
        with httpx.Client(base_url=server.url, timeout=30) as client:
            yield client


def bearer(token: str) -> dict:
    return {"Authorization": f"Bearer {token}"}


def submit(api, headers):
    return api.post("/jobs", files={"scene": ("scene.xml", DOOR_GAP.read_bytes())},
                    data={"spec": json.dumps(SPEC)}, headers=headers)


def test_each_role_sees_and_does_what_it_may_and_a_revoked_token_is_refused(api, redis_url):
    made = {}
    for name, role, cap in (("alice", "submit", 1), ("bob", "submit", None), ("carol", "view", None)):
        response = api.post("/users", json={"name": name, "role": role, "max_running_jobs": cap}, headers=ADMIN)
        assert response.status_code == 201, response.text
        made[name] = response.json()["token"]
    # Only the token's hash is stored.
    stored = redis.Redis.from_url(redis_url, decode_responses=True).hgetall("pssfarm:users")
    assert set(stored) == {"alice", "bob", "carol"} and not any(t in "".join(stored.values()) for t in made.values())
    alice, bob, carol = (bearer(made[n]) for n in ("alice", "bob", "carol"))

    job = submit(api, alice).json()
    assert job["owner"] == "alice"
    # One past her cap: accepted and held, none of its tiles queued (so bob's jobs are not behind it).
    capped = submit(api, alice)
    assert capped.status_code == 201 and capped.json()["status"] == "queued"
    assert capped.json()["held"].startswith("held: user alice has 1 job rendering, its most at once")
    assert redis.Redis.from_url(redis_url).xlen("pssfarm:tasks:normal") == job["tiles_total"]
    assert api.post(f"/jobs/{capped.json()['id']}/cancel", headers=alice).json()["status"] == "cancelled"
    # bob, another submitter: alice's job does not exist for him.
    assert api.get("/jobs", headers=bob).json() == []
    assert api.get(f"/jobs/{job['id']}", headers=bob).status_code == 404
    assert api.post(f"/jobs/{job['id']}/cancel", headers=bob).status_code == 404
    assert api.get(f"/jobs/{job['id']}/frames/1/tiles", headers=bob).status_code == 404
    # carol, a viewer: sees every job, changes nothing.
    assert job["id"] in [j["id"] for j in api.get("/jobs", headers=carol).json()]
    refused = api.post(f"/jobs/{job['id']}/cancel", headers=carol)
    assert refused.status_code == 403 and "role view" in refused.json()["detail"]
    assert submit(api, carol).status_code == 403
    # Only the admin manages users.
    assert api.get("/users", headers=alice).status_code == 403
    assert [u["name"] for u in api.get("/users", headers=ADMIN).json()] == ["alice", "bob", "carol"]
    assert "token" not in api.get("/users", headers=ADMIN).json()[0]
    # alice cancels her own; the admin sees it.
    assert api.post(f"/jobs/{job['id']}/cancel", headers=alice).json()["status"] == "cancelled"
    assert api.get(f"/jobs/{job['id']}", headers=ADMIN).json()["owner"] == "alice"
    # Revoked: refused from the next request on.
    assert api.delete("/users/alice", headers=ADMIN).status_code == 200
    gone = api.get("/jobs", headers=alice)
    assert gone.status_code == 401 and "revoked" in gone.json()["detail"]


def test_bad_user_requests_say_what_is_wrong(api):
    assert api.post("/users", json={"name": "Has Space", "role": "submit"}, headers=ADMIN).status_code == 422
    assert api.post("/users", json={"name": "dave", "role": "owner"}, headers=ADMIN).status_code == 422
    assert api.post("/users", json={"name": "dave", "role": "view"}, headers=ADMIN).status_code == 201
    again = api.post("/users", json={"name": "dave", "role": "view"}, headers=ADMIN)
    assert again.status_code == 409 and "already" in again.json()["detail"]
    assert api.delete("/users/nobody", headers=ADMIN).status_code == 404
    assert api.post("/users", json={"name": "admin", "role": "view"}, headers=ADMIN).status_code == 409

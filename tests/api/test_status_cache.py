"""Status polls that arrive together share one answer (api/status_cache.py): computed once per
job and page, at most ``ttl_s`` old, dropped by this API's own change (a cancel), errors given
to the waiting polls and not kept. The cache alone, then the real API under uvicorn."""

from __future__ import annotations

import asyncio
import json

import httpx
import pytest

from api.status_cache import StatusCache
from tests.api.test_jobs_api import SPEC, TOKEN, submit
from tests.conftest import ApiServer


def test_polls_that_arrive_together_compute_one_answer_until_it_is_older_than_the_ttl():
    async def scenario():
        cache, computed = StatusCache(ttl_s=0.2), []

        async def compute() -> bytes:
            computed.append(1)
            await asyncio.sleep(0.05)  # the Redis read, meanwhile the other polls arrive
            return f"answer {len(computed)}".encode()

        bodies = await asyncio.gather(*(cache.get(("job", 0, 10), compute) for _ in range(50)))
        assert set(bodies) == {b"answer 1"} and len(computed) == 1
        assert await cache.get(("job", 0, 10), compute) == b"answer 1"  # still fresh
        assert await cache.get(("job", 10, 10), compute) == b"answer 2"  # another page: its own
        await asyncio.sleep(0.25)
        assert await cache.get(("job", 0, 10), compute) == b"answer 3"  # older than the ttl
        cache.invalidate("job")
        assert await cache.get(("job", 0, 10), compute) == b"answer 4"  # dropped by a change
        assert cache.computed == 4

    asyncio.run(scenario())


def test_an_error_reaches_every_waiting_poll_and_is_not_kept():
    async def scenario():
        cache, calls = StatusCache(ttl_s=10), []

        async def missing() -> bytes:
            calls.append(1)
            await asyncio.sleep(0.02)
            raise LookupError("no job 'x'")

        results = await asyncio.gather(*(cache.get(("x", 0, 10), missing) for _ in range(5)),
                                       return_exceptions=True)
        assert all(isinstance(r, LookupError) for r in results) and len(calls) == 1
        with pytest.raises(LookupError):
            await cache.get(("x", 0, 10), missing)
        assert len(calls) == 2  # computed again: an error is not an answer

    asyncio.run(scenario())


def test_an_answer_computed_across_a_change_is_given_but_not_kept():
    async def scenario():
        cache, versions = StatusCache(ttl_s=10), iter([b"before the cancel", b"after it"])

        async def compute() -> bytes:
            body = next(versions)
            await asyncio.sleep(0.05)
            return body

        first = asyncio.create_task(cache.get(("job", 0, 10), compute))
        await asyncio.sleep(0.01)
        cache.invalidate("job")  # the job changed while its answer was being read
        assert await first == b"before the cancel"
        assert await cache.get(("job", 0, 10), compute) == b"after it"

    asyncio.run(scenario())


def test_a_ttl_of_zero_computes_every_answer():
    async def scenario():
        cache, count = StatusCache(ttl_s=0), []

        async def compute() -> bytes:
            count.append(1)
            return b"x"

        await asyncio.gather(*(cache.get("k", compute) for _ in range(3)))
        assert len(count) == 3

    asyncio.run(scenario())


def test_the_api_answers_concurrent_polls_of_a_job_once_and_shows_its_own_cancel_at_once(redis_url, make_settings):
    # A long ttl, so that only the cancel's invalidation can make the cancelled status visible.
    with ApiServer(make_settings(redis_url, api_status_cache_s=5.0)) as server:
        cache = server.server.config.app.state.status_cache
        with httpx.Client(base_url=server.url, headers=TOKEN, timeout=10) as client:
            job = submit(client, SPEC).json()
        before = cache.computed

        async def polls() -> list[httpx.Response]:
            async with httpx.AsyncClient(base_url=server.url, headers=TOKEN, timeout=30) as client:
                return await asyncio.gather(*(client.get(f"/jobs/{job['id']}") for _ in range(40)))

        answers = asyncio.run(polls())
        assert {a.status_code for a in answers} == {200}
        assert len({a.content for a in answers}) == 1
        assert cache.computed - before == 1  # 40 polls, one Redis read and encoding
        polled = answers[0].json()
        assert polled["id"] == job["id"] and polled["status"] == "queued"
        assert answers[0].headers["content-type"] == "application/json"
        # The same fields and values as the submit's answer (FastAPI's own encoding of the model).
        assert json.loads(answers[0].content) == job
        with httpx.Client(base_url=server.url, headers=TOKEN, timeout=10) as client:
            assert client.post(f"/jobs/{job['id']}/cancel").json()["status"] == "cancelled"
            assert client.get(f"/jobs/{job['id']}").json()["status"] == "cancelled"
            # Errors are still errors, with their messages.
            missing = client.get("/jobs/nope")
            assert missing.status_code == 404 and "no job 'nope'" in missing.json()["detail"]
            past = client.get(f"/jobs/{job['id']}", params={"frames_offset": 99})
            assert past.status_code == 422 and "past the job's" in past.json()["detail"]

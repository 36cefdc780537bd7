"""Load on a local farm: concurrent status polls and submissions against `pssfarm up` (issue #11).

    .venv/bin/python benchmarks/experiments/load_test.py [POLLS] [SUBMITS]

Starts `pssfarm up --workers 2` on loopback (its own Redis, data in a temporary folder), measures
POLLS concurrent GET /healthz while the farm is idle, submits one job the workers keep
rendering, then measures, each in the same run: POLLS (200) concurrent
GET /healthz (the baseline: the server and the client, no Redis), POLLS concurrent GET
/jobs/{id} of that job, and SUBMITS (20) concurrent POST /jobs of a small scene (door-gap, one
32x18 frame at 4 spp). Prints p50, p99 and the errors of each; every round is run three times
and the last is reported (the connections are open by then, as a poller's are).

The client is aiohttp (the `bench` extra), not the farm's httpx: httpx's AsyncClient is itself
slow under hundreds of concurrent requests (encode/httpx#3215): against a FastAPI route that
does nothing, 200 concurrent GETs took 2.5-5.5 s with httpx and 0.12 s with aiohttp on the
2-core VM (RELIABILITY.md). PSSFARM_WORKER_NICE, PSSFARM_API_STATUS_CACHE_S and PSSFARM_UPLOAD_WAIT_S in
the environment reach the farm it starts (0 for the last two: the API without its load levers).
"""

from __future__ import annotations

import asyncio
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import aiohttp


from tests.conftest import start_up  # noqa: E402

DOOR_GAP = Path(__file__).resolve().parents[2] / "scenes" / "door-gap" / "scene.xml"
SMALL = {"frames": "1", "spp": 4, "resolution": [32, 18], "tile_size": 16}
LONG = {"frames": "1-50", "spp": 64, "resolution": [64, 36], "tile_size": 16}
ROUNDS = 3


async def timed(session: aiohttp.ClientSession, method: str, url: str, form=None) -> tuple[float, int | str]:
    start = time.perf_counter()
    try:
        data = form() if form is not None else None  # (a FormData is consumed by its request)
        async with session.request(method, url, data=data) as response:
            await response.read()
            return time.perf_counter() - start, response.status
    except aiohttp.ClientError as exc:
        return time.perf_counter() - start, type(exc).__name__


def report(name: str, results: list[tuple[float, int | str]], ok: int) -> None:
    times = sorted(t for t, _ in results)
    errors = [code for _, code in results if code != ok]
    p99 = times[min(len(times) - 1, int(round(0.99 * (len(times) - 1))))]
    print(f"{name:34s} n={len(results):4d}  p50 {1000 * statistics.median(times):7.1f} ms  "
          f"p99 {1000 * p99:7.1f} ms  errors {len(errors)} {sorted(set(map(str, errors)))}", flush=True)


async def rounds(session, count: int, method: str, url: str, form=None):
    for _ in range(ROUNDS):
        results = await asyncio.gather(*(timed(session, method, url, form) for _ in range(count)))
    return results


async def workers_idle(session, count: int, timeout_s: float = 120) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        async with session.get("/workers") as response:
            workers = await response.json() if response.status == 200 else []
        if sum(w["status"] == "idle" for w in workers) >= count:
            await asyncio.sleep(1.0)
            return
        await asyncio.sleep(0.5)
    raise SystemExit(f"{count} workers did not come up within {timeout_s} s")


async def main(polls: int, submits: int) -> None:
    folder = Path(tempfile.mkdtemp(prefix="pssfarm-load-"))
    # The farm's settings under test pass through (start_up gives its farm a clean environment).
    passed = {k: v for k, v in os.environ.items()
              if k in ("PSSFARM_WORKER_NICE", "PSSFARM_API_STATUS_CACHE_S", "PSSFARM_UPLOAD_WAIT_S")}
    farm = start_up(folder, workers=2, **passed)
    scene = DOOR_GAP.read_bytes()

    def submission(spec: dict):
        def form():
            data = aiohttp.FormData()
            data.add_field("scene", scene, filename="scene.xml")
            data.add_field("spec", json.dumps(spec))
            return data
        return form

    try:
        connector = aiohttp.TCPConnector(limit=polls + submits)
        headers = {"Authorization": f"Bearer {farm.token}"}
        timeout = aiohttp.ClientTimeout(total=60)
        async with aiohttp.ClientSession(farm.url, headers=headers, connector=connector, timeout=timeout) as session:
            # The farm idle first: what the API does with both cores, once the workers have
            # started (loading Mitsuba takes both cores for seconds: measured during it, the
            # same rounds read 2x slower).
            await workers_idle(session, 2)
            report(f"idle: GET /healthz x{polls}", await rounds(session, polls, "GET", "/healthz"), 200)
            async with session.post("/jobs", data=submission(LONG)()) as response:
                job = await response.json()
            await asyncio.sleep(3.0)  # the workers are rendering it
            report(f"rendering: GET /healthz x{polls}", await rounds(session, polls, "GET", "/healthz"), 200)
            report(f"rendering: GET /jobs/{{id}} x{polls}",
                   await rounds(session, polls, "GET", f"/jobs/{job['id']}"), 200)
            report(f"rendering: POST /jobs x{submits}",
                   await rounds(session, submits, "POST", "/jobs", submission(SMALL)), 201)
            one = [await timed(session, "POST", "/jobs", submission(SMALL)) for _ in range(5)]
            report("rendering: POST /jobs, one by one", one, 201)
    finally:
        farm.stop()


if __name__ == "__main__":
    asyncio.run(main(int(sys.argv[1]) if len(sys.argv) > 1 else 200, int(sys.argv[2]) if len(sys.argv) > 2 else 20))

"""Load on a local farm: concurrent status polls and submissions against `pssfarm up` (issue #11).

    .venv/bin/python benchmarks/load_test.py [POLLS] [SUBMITS]

Starts `pssfarm up --workers 2` on loopback (its own Redis, data in a temporary folder), measures
POLLS concurrent GET /healthz while the farm is idle, submits one job the workers keep
rendering, then measures, each in the same run: POLLS (200) concurrent
GET /healthz (the baseline: the server and the client, no Redis), POLLS concurrent GET
/jobs/{id} of that job, and SUBMITS (20) concurrent POST /jobs of a small scene (door-gap, one
32x18 frame at 4 spp). Prints p50, p99 and the errors of each.
"""

from __future__ import annotations

import asyncio
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.conftest import start_up  # noqa: E402

DOOR_GAP = Path(__file__).resolve().parents[1] / "scenes" / "door-gap" / "scene.xml"
SMALL = {"frames": "1", "spp": 4, "resolution": [32, 18], "tile_size": 16}
LONG = {"frames": "1-50", "spp": 64, "resolution": [64, 36], "tile_size": 16}


async def timed(client: httpx.AsyncClient, method: str, url: str, **kwargs) -> tuple[float, int | str]:
    start = time.perf_counter()
    try:
        response = await client.request(method, url, **kwargs)
        return time.perf_counter() - start, response.status_code
    except httpx.HTTPError as exc:
        return time.perf_counter() - start, type(exc).__name__


def report(name: str, results: list[tuple[float, int | str]], ok: int) -> None:
    times = sorted(t for t, _ in results)
    errors = [code for _, code in results if code != ok]
    p99 = times[min(len(times) - 1, int(round(0.99 * (len(times) - 1))))]
    print(f"{name:28s} n={len(results):4d}  p50 {1000 * statistics.median(times):7.1f} ms  "
          f"p99 {1000 * p99:7.1f} ms  errors {len(errors)} {sorted(set(map(str, errors)))}", flush=True)


async def main(polls: int, submits: int) -> None:
    folder = Path(tempfile.mkdtemp(prefix="pssfarm-load-"))
    farm = start_up(folder, workers=2)
    scene = DOOR_GAP.read_bytes()
    try:
        limits = httpx.Limits(max_connections=polls + submits)
        headers = {"Authorization": f"Bearer {farm.token}"}
        async with httpx.AsyncClient(base_url=farm.url, headers=headers, timeout=60, limits=limits) as client:
            for _ in range(2):  # the farm idle first: what the API does with both cores
                health = await asyncio.gather(*(timed(client, "GET", "/healthz") for _ in range(polls)))
            report(f"idle: GET /healthz x{polls}", health, 200)
            job = (await client.post("/jobs", files={"scene": ("scene.xml", scene)},
                                     data={"spec": json.dumps(LONG)})).json()
            await asyncio.sleep(3.0)  # the workers are rendering it
            for _ in range(2):  # the second round is the one to read: connections are open
                health = await asyncio.gather(*(timed(client, "GET", "/healthz") for _ in range(polls)))
                status = await asyncio.gather(*(timed(client, "GET", f"/jobs/{job['id']}") for _ in range(polls)))
            report(f"rendering: GET /healthz x{polls}", health, 200)
            report(f"rendering: GET /jobs/{{id}} x{polls}", status, 200)
            posts = await asyncio.gather(*(timed(client, "POST", "/jobs", files={"scene": ("scene.xml", scene)},
                                                 data={"spec": json.dumps(SMALL)}) for _ in range(submits)))
            report(f"rendering: POST /jobs x{submits}", posts, 201)
            one = [await timed(client, "POST", "/jobs", files={"scene": ("scene.xml", scene)},
                               data={"spec": json.dumps(SMALL)}) for _ in range(5)]
            report("rendering: POST /jobs, one by one", one, 201)
    finally:
        farm.stop()


if __name__ == "__main__":
    asyncio.run(main(int(sys.argv[1]) if len(sys.argv) > 1 else 200, int(sys.argv[2]) if len(sys.argv) > 2 else 20))

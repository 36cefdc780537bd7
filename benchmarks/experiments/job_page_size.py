"""Size and time of GET /jobs/{id} for a 10,000-frame job: the default page against the whole job.

    .venv/bin/python benchmarks/experiments/job_page_size.py

Starts its own redis-server and the real API (uvicorn) on free loopback ports, submits
door-gap with frames 1-10000 (one 32x18 tile each; nothing renders it), and times five GETs
of each form (medians).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import httpx


from services.settings import Settings  # noqa: E402
from tests.conftest import ApiServer, start_redis  # noqa: E402

SCENE = Path(__file__).resolve().parents[2] / "scenes" / "door-gap" / "scene.xml"


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        url, redis_process = start_redis(Path(tmp) / "redis")
        try:
            settings = Settings(redis_url=url, data_dir=Path(tmp) / "data", api_token="bench-token")
            with ApiServer(settings) as server, httpx.Client(
                    base_url=server.url, headers={"Authorization": "Bearer bench-token"}, timeout=60) as client:
                spec = '{"frames": "1-10000", "spp": 1, "resolution": [32, 18], "tile_size": 32}'
                job = client.post("/jobs", files={"scene": ("scene.xml", SCENE.read_bytes())},
                                  data={"spec": spec}).raise_for_status().json()
                for label, params in (("default page", {}), ("whole job", {"frames_limit": 10_000})):
                    times, size = [], 0
                    for _ in range(5):
                        start = time.monotonic()
                        response = client.get(f"/jobs/{job['id']}", params=params).raise_for_status()
                        times.append(time.monotonic() - start)
                        size = len(response.content)
                    times.sort()
                    print(f"{label:12s} {size:9d} bytes  median {times[2] * 1000:5.0f} ms "
                          f"({times[0] * 1000:.0f}-{times[-1] * 1000:.0f})")
        finally:
            redis_process.kill()


if __name__ == "__main__":
    main()

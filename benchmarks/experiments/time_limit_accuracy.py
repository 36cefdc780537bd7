"""How close a ``time_limit_s`` frame ends to its limit on `pssfarm up --workers 2` (issue #13).

    .venv/bin/python benchmarks/experiments/time_limit_accuracy.py SCENE WxH LIMITS REPEATS [KEY=VALUE...]

Starts `pssfarm up --workers 2 --worker-threads 1` on loopback (its own Redis, data in a temporary
folder), then for each limit in LIMITS (comma-separated seconds), REPEATS times, submits a one-frame
job of SCENE at WxH with that ``time_limit_s`` (spp cap 65536, tile size 32; KEY=VALUE are scene
parameters; ``frame=N`` renders frame N) and waits for it. Prints, per job, the frame's time from its first tile's claim to the
frame written (the job's finished_at - started_at), its ratio to the limit, the spp the plan chose
and the plan's own prediction; then per limit the median and range of the ratios.
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path


from services.client import FarmClient  # noqa: E402
from tests.conftest import start_up  # noqa: E402


def main() -> None:
    if len(sys.argv) < 5:
        sys.exit(__doc__)
    scene, res = Path(sys.argv[1]), [int(v) for v in sys.argv[2].split("x")]
    limits = [float(v) for v in sys.argv[3].split(",")]
    repeats = int(sys.argv[4])
    params = dict(kv.split("=", 1) for kv in sys.argv[5:])
    frame = int(params.pop("frame", 1))  # (the farm sets the scene's `frame` from the frame number)
    with tempfile.TemporaryDirectory() as folder:
        farm = start_up(Path(folder), workers=2)
        try:
            with FarmClient(farm.url, farm.token, timeout=60) as client:
                while len(client.http.get("/workers").json()) < 2:
                    time.sleep(0.2)
                for limit in limits:
                    ratios = []
                    for _ in range(repeats):
                        job = client.submit(scene, {"frames": str(frame), "spp": 1 << 16, "resolution": res, "tile_size": 32,
                                                    "time_limit_s": limit, "params": params})
                        while (state := client.job(job["id"]))["status"] in ("queued", "running"):
                            time.sleep(0.2)
                        if state["status"] != "done":
                            print(f"job {job['id']}: {state['status']} {state.get('error')}")
                            continue
                        took = state["finished_at"] - state["started_at"]
                        tile = client.http.get(f"/jobs/{job['id']}/frames/{frame}/stats").json()["tiles"][0]
                        ratios.append(took / limit)
                        print(f"limit {limit:6.1f} s: took {took:6.2f} s ({took / limit:.3f}) at "
                              f"{tile['planned_spp']} spp, guide budget {tile['plan_learn_budget']}, "
                              f"planned after {tile['plan_after_s']:.2f} s, predicted "
                              f"{tile['plan_predicted_s']:.2f} s", flush=True)
                    if ratios:
                        print(f"limit {limit:6.1f} s: took / limit median {statistics.median(ratios):.3f} "
                              f"({min(ratios):.3f}-{max(ratios):.3f}) over {len(ratios)} jobs", flush=True)
        finally:
            farm.stop(90)


if __name__ == "__main__":
    main()

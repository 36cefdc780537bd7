"""``make demo``: a local farm renders scenes/door-gap over HTTP, end to end.

1. starts ``pssfarm up`` in the background (its own Redis, API, compositor, workers; loopback only);
2. submits scenes/door-gap/scene.xml as a 2-frame animation through the HTTP API;
3. follows it with a progress bar, downloads EXR, preview and stats of each frame into ``out/``;
4. prints a summary (time, spp, how often paths found no light before and after guiding learnt);
5. stops the farm.

Run: ``python -m cli.demo [--frames 12-13] [--spp 128] [--res 320x180] [--workers 2]``.
The farm's own log goes to ``out/farm.log``.
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx

from services.client import FarmClient
from cli.farm import follow
from services.stack import free_port

REPO = Path(__file__).resolve().parents[1]
SCENE = REPO / "scenes" / "door-gap" / "scene.xml"


def wait_for_api(url: str, up: subprocess.Popen, log: Path, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if up.poll() is not None:
            sys.exit(f"pssfarm up exited with {up.returncode}; its log:\n{log.read_text()[-3000:]}")
        try:
            if httpx.get(url + "/healthz", timeout=1.0).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.3)
    sys.exit(f"the farm did not come up within {timeout_s:.0f} s; see {log}")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", default="12-13", help="door opening angles in degrees, one per frame")
    parser.add_argument("--spp", type=int, default=128)
    parser.add_argument("--res", "--resolution", dest="resolution", default="320x180", help="WIDTHxHEIGHT")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=REPO / "out")
    args = parser.parse_args(argv)
    width, height = (int(v) for v in args.resolution.split("x"))

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    port, token = free_port(), secrets.token_urlsafe(24)
    url = f"http://127.0.0.1:{port}"
    env = {**os.environ, "PSSFARM_API_HOST": "127.0.0.1", "PSSFARM_API_PORT": str(port),
           "PSSFARM_API_TOKEN": token, "PSSFARM_DATA_DIR": str(out / "farm-data")}
    env.pop("PSSFARM_REDIS_URL", None)  # the demo's farm brings its own Redis
    log = out / "farm.log"
    threads = max(1, (os.cpu_count() or 1) // args.workers)
    print(f"starting a local farm ({args.workers} workers x {threads} threads) on {url}; log: {log}")
    with open(log, "wb") as log_file:
        up = subprocess.Popen([sys.executable, "-m", "cli", "up", "--workers", str(args.workers),
                               "--worker-threads", str(threads)], env=env, stdout=log_file,
                              stderr=subprocess.STDOUT, cwd=REPO)
    try:
        wait_for_api(url, up, log)
        spec = {"frames": args.frames, "spp": args.spp, "resolution": [width, height], "tile_size": 64,
                "name": "door-gap demo"}
        with FarmClient(url, token) as client:
            job = client.submit(SCENE, spec)
            print(f"submitted job {job['id']}: {job['frames_total']} frames of {width}x{height}, "
                  f"{job['tiles_total']} tiles, {args.spp} spp")
            job = follow(client, job)
            if job["status"] != "done":
                sys.exit(f"job {job['id']} {job['status']}: {job.get('error')}")
            paths = client.download(job, out)
            summaries = [json.loads(p.read_text())["summary"] for p in paths if p.name.endswith(".stats.json")]
    finally:
        up.send_signal(signal.SIGINT)
        try:
            up.wait(60)
        except subprocess.TimeoutExpired:
            up.kill()

    print(f"\nrendered in {job['elapsed_s']:.1f} s (worker time {sum(s['tile_total_s'] for s in summaries):.1f} s)")
    for frame, summary in zip(job["frames"], summaries):
        first = summary.get("zero_radiance_ratio_first_iteration")
        last = summary.get("zero_radiance_ratio_last_iteration")
        ratio = (f"zero-radiance ratio {first:.3f} on the first (unguided) iteration -> {last:.3f} guided"
                 if first is not None and last is not None else "zero-radiance ratio not measured")
        print(f"  frame {frame['frame']:4d}: {args.spp} spp, {ratio}")
    print("files:")
    for path in paths:
        print(f"  {path.relative_to(REPO) if path.is_relative_to(REPO) else path}")


if __name__ == "__main__":
    main()

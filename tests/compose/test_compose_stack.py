"""The compose stack started for real (`make compose-test`; not part of `make test`).

Builds the pssfarm image on a Debian 12 base made here from Debian's packages
(deploy/compose-test/make-base-image.sh), starts deploy/compose-test/docker-compose.yml (Redis,
the API, a compositor and two workers, host networking only, every server on 127.0.0.1),
submits a two-frame job over HTTP, kills a worker container while the job runs, and checks that
the job completes anyway and that its EXRs read back; then tears everything down. Prints how
long each step took (the base image and the image's dependency layer are made once and kept).
"""

from __future__ import annotations

import json
import os
import secrets
import subprocess
import time
from pathlib import Path

import httpx
import numpy as np
import pytest

from services.client import FarmClient
from services.imageio import read_exr
from tests.conftest import REPO, free_port

COMPOSE_FILE = REPO / "deploy" / "compose-test" / "docker-compose.yml"
BASE_IMAGE = os.environ.get("PSSFARM_BASE_IMAGE", "pssfarm-base:bookworm")
IMAGE = "pssfarm:compose-test"
PROJECT = "pssfarm-compose-test"
DOOR_GAP = REPO / "scenes" / "door-gap" / "scene.xml"
# Two frames of 4 x 3 tiles; enough samples that the tiles outlast the kill below.
JOB = {"frames": "1-2", "spp": 64, "resolution": [64, 36], "tile_size": 16, "params": {"max_depth": "6"}}


def run(*args: str, timeout: float = 1800, env: dict | None = None, check: bool = True) -> str:
    done = subprocess.run(list(args), capture_output=True, text=True, timeout=timeout, env=env)
    if check and done.returncode != 0:
        raise AssertionError(f"{' '.join(args)} exited {done.returncode}:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}")
    return done.stdout


def timed(label: str, timings: dict, *args: str, **kwargs) -> str:
    start = time.monotonic()
    out = run(*args, **kwargs)
    timings[label] = round(time.monotonic() - start, 1)
    print(f"{label}: {timings[label]} s", flush=True)
    return out


@pytest.fixture
def stack(tmp_path):
    timings: dict[str, float] = {}
    env = {**os.environ, "PSSFARM_API_PORT": str(free_port()), "PSSFARM_REDIS_PORT": str(free_port()),
           "PSSFARM_API_TOKEN": secrets.token_hex(16), "PSSFARM_BASE_IMAGE": BASE_IMAGE, "PSSFARM_IMAGE": IMAGE}
    timed("base image", timings, "bash", str(COMPOSE_FILE.parent / "make-base-image.sh"), BASE_IMAGE)
    # --network host: pip inside the build reaches the package index through the host's network.
    timed("image build", timings, "docker", "build", "--network", "host", "--build-arg", f"BASE={BASE_IMAGE}",
          "-t", IMAGE, str(REPO))
    compose = ["docker-compose", "-f", str(COMPOSE_FILE), "-p", PROJECT]
    timed("stack up", timings, *compose, "up", "-d", "--scale", "worker=2", env=env)
    try:
        yield compose, env, timings
    finally:
        logs = run(*compose, "logs", "--no-color", "--tail", "40", env=env, check=False)
        (tmp_path / "compose.log").write_text(logs)
        timed("stack down", timings, *compose, "down", "-v", "--timeout", "20", env=env, check=False)
        print("timings:", json.dumps(timings), flush=True)


def wait_for(predicate, timeout_s: float, what: str, poll_s: float = 0.5):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(poll_s)
    raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")


def _healthy(url: str) -> bool:
    try:
        return httpx.get(f"{url}/healthz", timeout=2).status_code == 200
    except httpx.HTTPError:
        return False


def test_the_stack_renders_a_job_through_a_killed_worker(stack, tmp_path):
    compose, env, timings = stack
    url = f"http://127.0.0.1:{env['PSSFARM_API_PORT']}"
    wait_for(lambda: _healthy(url), 120, "the API's /healthz")
    start = time.monotonic()
    with FarmClient(url, env["PSSFARM_API_TOKEN"]) as client:
        wait_for(lambda: len(client.workers()) == 2, 120, "two live workers")
        job = client.submit(DOOR_GAP, JOB)
        # Kill one worker container while it renders a tile of the job.
        busy = wait_for(lambda: next((w for w in client.workers() if w.get("job") == job["id"]), None), 300,
                        "a worker rendering the job")
        containers = run(*compose, "ps", "-q", "worker", env=env).split()
        assert len(containers) == 2
        # (Both containers share the host's name and run as PID 1: a worker's log names it.)
        victim = next(c for c in containers if f"worker {busy['name']} ready" in
                      subprocess.run(["docker", "logs", c], capture_output=True, text=True).stderr)
        run("docker", "kill", victim)
        print(f"killed worker container {victim[:12]} while {busy['name']} rendered frame {busy['frame']} "
              f"tile {busy['tile']}", flush=True)
        state = wait_for(lambda: (s := client.job(job["id"]))["status"] not in ("queued", "running") and s, 900,
                         "the job to end")
        timings["job"] = round(time.monotonic() - start, 1)
        assert state["status"] == "done", state
        assert state["tiles_done"] == state["tiles_total"] == 24
        # The killed worker's tile was taken over by the other worker once it went silent.
        print("tile errors:", [e["error"] for e in state["errors"]], flush=True)
        assert any(e["worker"] == busy["name"] and "went silent" in e["error"] for e in state["errors"]), state["errors"]
        written = client.download(state, tmp_path / "out")
    for frame in (1, 2):
        channels, header = read_exr(tmp_path / "out" / f"frame_{frame:04d}.exr")
        rgb = channels["RGB"].astype(np.float32)
        assert rgb.shape == (36, 64, 3) and np.isfinite(rgb).all() and rgb.max() > 0
        # (The frame's guide's learning samples reach the image too: a pixel has more than the spp.)
        assert (channels["spp"] >= 64).all() and header["pssfarm_spp"] == 64 and header["pssfarm_frame"] == frame
    assert len(written) == 8  # EXR, preview, stats, regions of each frame

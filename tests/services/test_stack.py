"""`pssfarm up`: the whole farm as local processes, with its own Redis, stopped by Ctrl-C (SIGINT)."""

from __future__ import annotations

import pytest

import signal
import subprocess
import time
from pathlib import Path

from services import keys
from bench.throughput import farm_job_spec, measure_farm
from services.client import FarmClient
from services.render_spec import RenderSpec
from tests.conftest import child_env, free_port, pssfarm, start_up

DOOR_GAP = Path(__file__).resolve().parents[2] / "scenes" / "door-gap" / "scene.xml"


def test_up_renders_a_job_and_stops_everything_on_ctrl_c(tmp_path):
    port = free_port()
    env = child_env(PSSFARM_DATA_DIR=str(tmp_path / "data"), PSSFARM_API_PORT=str(port))  # no PSSFARM_REDIS_URL
    up = subprocess.Popen(pssfarm("up", "--workers", "1", "--worker-threads", "1"), env=env,
                          stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        lines = []
        while not any(line.strip().startswith("token:") for line in lines):
            line = up.stdout.readline()
            assert line, f"pssfarm up ended before printing its token: {lines}"
            lines.append(line)
        token = next(line.split(":", 1)[1].strip() for line in lines if line.strip().startswith("token:"))
        assert any(f"http://127.0.0.1:{port}" in line for line in lines)
        api = ["--api", f"http://127.0.0.1:{port}", "--token", token]
        # The HTTP client: submit, follow with a progress bar, download into --out.
        submit = subprocess.run(
            pssfarm("submit", str(DOOR_GAP), "--frames", "1-2", "--spp", "4", "--resolution", "32x18",
                    "--tile-size", "16", "--param", "max_depth=4", "--out", str(tmp_path / "out"), *api),
            env=env, capture_output=True, text=True, timeout=120)
        assert submit.returncode == 0, submit.stdout + submit.stderr
        assert (tmp_path / "out" / "frame_0002.exr").is_file() and (tmp_path / "out" / "frame_0001.stats.json").is_file()
        job_id = submit.stdout.split()[1].rstrip(":")
        with FarmClient(f"http://127.0.0.1:{port}", token) as client:
            assert client.job(job_id)["params"] == {"max_depth": "4"}
            # The throughput benchmark's farm hook, against this real farm: cold then warm workers.
            spec = farm_job_spec(RenderSpec(tile_size=16), 4, [32, 18], {"frame": "3"}, "bench")
            assert spec["frames"] == "3" and spec["spp"] == 4
            report = measure_farm(client, DOOR_GAP, spec, {"first_frame_s": 1.0, "wall_s": 0.5})
            assert report["status"] == "measured", report
            assert [r["run"] for r in report["runs"]] == ["cold", "warm"]
            assert all(r["farm_s"] > 0 for r in report["runs"])
        # A bad request: the API's message, and a non-zero exit.
        bad = subprocess.run(pssfarm("submit", str(DOOR_GAP), "--spp", "0", *api), env=env,
                             capture_output=True, text=True, timeout=60)
        assert bad.returncode == 2 and "spec.spp: Input should be greater than or equal to 1" in bad.stderr
    finally:
        up.send_signal(signal.SIGINT)
        assert up.wait(60) == 0
    assert "pssfarm stopped" in up.stdout.read()
    # The embedded Redis kept an append-only file in the data folder.
    assert (tmp_path / "data" / "redis" / "appendonlydir").is_dir()
    assert (tmp_path / "data" / "jobs" / job_id / "frame_0001.exr").is_file()


def test_the_embedded_redis_never_evicts_the_farms_keys(tmp_path):
    import redis

    from services.stack import EmbeddedRedis

    server = EmbeddedRedis(tmp_path / "redis", port=free_port())
    server.start()
    try:
        client = redis.Redis.from_url(server.url)
        assert client.config_get("maxmemory-policy") == {"maxmemory-policy": "noeviction"}
        assert client.config_get("appendonly") == {"appendonly": "yes"}
    finally:
        server.stop()


def test_up_starts_again_a_worker_and_the_redis_that_died_and_the_job_completes(tmp_path):
    """`pssfarm up` supervises what it starts: kill -9 its worker mid-job, then its Redis; each
    is started again (logged), the worker's tile is taken over, and the job ends done with its
    frames written."""
    import json
    import os

    import redis as redis_py

    farm = start_up(tmp_path, workers=1, PSSFARM_TASK_IDLE_TIMEOUT_S="2")
    log = farm.log
    try:
        r = redis_py.Redis.from_url(farm.redis_url)

        def worker_pids() -> set[int]:
            states = [r.get(keys.worker(name.decode())) for name in r.smembers(keys.WORKER_INDEX)]
            return {json.loads(state)["pid"] for state in states if state}

        with FarmClient(farm.url, farm.token) as client:
            job = client.submit(DOOR_GAP, {"frames": "1-3", "spp": 16, "resolution": [64, 36], "tile_size": 16})
            deadline = time.monotonic() + 120
            while client.job(job["id"])["tiles_done"] < 1 or not worker_pids():
                assert time.monotonic() < deadline, log.read_text()
                time.sleep(0.1)
            first = worker_pids().pop()
            # Rendering is batch work: a worker runs 10 nice levels below the farm's other
            # processes (Settings.worker_nice), so the API answers promptly beside it.
            niced = min(19, os.getpriority(os.PRIO_PROCESS, 0) + 10)
            assert os.getpriority(os.PRIO_PROCESS, first) == niced
            os.kill(first, signal.SIGKILL)
            deadline = time.monotonic() + 60
            while not (worker_pids() - {first}):
                assert time.monotonic() < deadline, f"no worker came back\n{log.read_text()}"
                time.sleep(0.2)
            assert os.getpriority(os.PRIO_PROCESS, (worker_pids() - {first}).pop()) == niced  # started again
            redis_pid = int(r.info("server")["process_id"])
            os.kill(redis_pid, signal.SIGKILL)
            deadline = time.monotonic() + 240
            while True:
                try:
                    state = client.job(job["id"])
                    if state["status"] not in ("queued", "running"):
                        break
                except Exception:  # noqa: BLE001 - the API answers 503 while Redis is down
                    pass
                assert time.monotonic() < deadline, f"the job did not end\n{log.read_text()}"
                time.sleep(0.5)
            assert state["status"] == "done", state
        text = log.read_text()
        assert "worker-1 exited with code -9; starting it again" in text, text
        assert "redis exited with code -9; starting it again" in text, text
        assert "worker-1 started again (restart 1)" in text and "redis started again (restart 1)" in text, text
    finally:
        assert farm.stop(60) == 0
    for frame in (1, 2, 3):
        assert (tmp_path / "data" / "jobs" / job["id"] / f"frame_{frame:04d}.exr").is_file()


#: The time limit of the frame below, and how far from it one frame may end. Issue #13's target is
#: 10%: over repeated frames on this 2-core VM the median is within 5% of the limit and single
#: frames spread from -11% to +23% (BENCHMARKS.md, benchmarks/experiments/time_limit_accuracy.py), so one
#: frame here is held to 25%: what a plan that ignored the workers, the guide or the limit misses.
#: 20 s, not more: three runs here ended at 19.5-20.3 s (the plan made after 9 s), and the suite
#: waits on this test alone.
TIME_LIMIT_S = 20.0
TIME_TOLERANCE = 0.25


@pytest.mark.serial  # asserts on wall-clock time: run alone (Makefile)
def test_a_time_limited_frame_ends_near_its_limit_on_up_with_two_workers(tmp_path):
    """`pssfarm up --workers 2`: a one-frame job with ``time_limit_s`` (and an spp cap it cannot
    reach) ends near its limit, counted from its first tile's claim to the frame written."""
    farm = start_up(tmp_path, workers=2)
    try:
        with FarmClient(farm.url, farm.token) as client:
            deadline = time.monotonic() + 60
            while len(client.http.get("/workers").json()) < 2:
                assert time.monotonic() < deadline, farm.log.read_text()[-3000:]
                time.sleep(0.2)
            job = client.submit(DOOR_GAP, {"frames": [5], "spp": 1 << 16, "resolution": [160, 90],
                                           "tile_size": 32, "time_limit_s": TIME_LIMIT_S})
            deadline = time.monotonic() + 4 * TIME_LIMIT_S
            while (state := client.job(job["id"]))["status"] in ("queued", "running"):
                assert time.monotonic() < deadline, farm.log.read_text()[-3000:]
                time.sleep(0.2)
            assert state["status"] == "done", state
            took = state["finished_at"] - state["started_at"]
            stats = client.http.get(f"/jobs/{job['id']}/frames/5/stats").json()
            tile = stats["tiles"][0]
            print(f"time limit {TIME_LIMIT_S} s: the frame took {took:.2f} s at {tile['planned_spp']} spp "
                  f"(predicted {tile['plan_predicted_s']:.2f} s, planned after {tile['plan_after_s']:.2f} s)")
            plan_line = next(line for line in farm.log.read_text().splitlines() if "spp fit in" in line)
            print(plan_line)
            assert abs(took - TIME_LIMIT_S) <= TIME_TOLERANCE * TIME_LIMIT_S, (took, plan_line)
    finally:
        assert farm.stop(60) == 0

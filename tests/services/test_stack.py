"""`pssfarm up`: the whole farm as local processes, with its own Redis, stopped by Ctrl-C (SIGINT)."""

from __future__ import annotations

import signal
import subprocess
import time
from pathlib import Path

from services.bench.throughput import farm_job_spec, measure_farm
from services.client import FarmClient
from services.render_spec import RenderSpec
from tests.conftest import child_env, free_port, pssfarm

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

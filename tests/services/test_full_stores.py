"""A full Redis and a full disk (issue #33): nothing accepted is lost, the errors say what is
full, and the farm goes on by itself once there is room again.

- Redis at its ``maxmemory`` (``noeviction``, as the compose stack runs it; a real redis-server
  with a 24 MB cap, filled with junk keys, the cap then lowered under what it holds): submits get 503 with Retry-After, reads still answer,
  a worker's rendered tile waits and is accepted once the junk is gone.
- The compositor's data folder on a 4 MB tmpfs of the test's own, filled: the frame waits (its
  tiles kept in Redis, the job's ``warning`` says why), the API refuses new jobs with 507, and
  the frame is written once the filler is deleted. Needs root (mount); skipped otherwise.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import threading
import time

import httpx
import pytest
import redis

from compositor.assembly import frame_paths
from compositor.service import Compositor, FrameDeferred
from services import keys
from services.farm import Farm, job_dir
from services.imageio import read_exr
from services.jobs import FrameStatus, JobStatus
from services.queue import SubmitOutcome
from tests.conftest import ApiServer, free_port
from tests.services.farm_helpers import fake_result, make_record
from tests.services.test_queue import take
from worker.farm.process import FarmWorker

DOOR_GAP = os.path.join(os.path.dirname(__file__), "..", "..", "scenes", "door-gap", "scene.xml")
SPEC = {"frames": "1", "spp": 4, "resolution": [32, 18], "tile_size": 16}


def submit(url: str, token: str) -> httpx.Response:
    with open(DOOR_GAP, "rb") as scene:
        return httpx.post(f"{url}/jobs", files={"scene": ("scene.xml", scene.read())}, data={"spec": json.dumps(SPEC)},
                          headers={"Authorization": f"Bearer {token}"}, timeout=60)


@pytest.fixture
def capped_redis(tmp_path):
    port = free_port()
    process = subprocess.Popen([shutil.which("redis-server"), "--port", str(port), "--bind", "127.0.0.1",
                                "--save", "", "--maxmemory", "24mb", "--maxmemory-policy", "noeviction"],
                               stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    client = redis.Redis(port=port)
    for _ in range(200):
        try:
            client.ping()
            break
        except redis.ConnectionError:
            time.sleep(0.05)
    yield f"redis://127.0.0.1:{port}/0"
    process.terminate()
    process.wait(10)


def fill(client: redis.Redis) -> int:
    """Junk keys until Redis refuses a write, then its maxmemory set 2 MB under what it holds, so
    that every write stays refused (right at the cap, the bytes a refused command frees would let
    the next small one in); how many keys it took."""
    junk = os.urandom(1 << 20)
    for count in range(1000):
        try:
            client.set(f"junk:{count}", junk)
        except redis.exceptions.OutOfMemoryError:
            client.config_set("maxmemory", client.info("memory")["used_memory"] - (2 << 20))
            return count
    raise AssertionError("Redis took 1000 MB of junk: its maxmemory is not set")


def test_a_full_redis_refuses_submits_with_503_and_a_rendered_tile_waits_then_lands(capped_redis, make_settings):
    settings = make_settings(capped_redis)
    farm = Farm.from_settings(settings)
    try:
        farm.queue.ensure_groups()
        record = make_record(size=(16, 16))
        farm.jobs.create(record, farm.queue)
        task, token = take(farm.queue, "w1")
        data = fake_result(task.tile, value=2.0).to_bytes()
        with ApiServer(settings) as api:
            junk_keys = fill(farm.redis_bin)
            outcome = {}
            submitting = threading.Thread(target=lambda: outcome.update(
                result=FarmWorker(farm, name="w1")._submit(task, token, data, 1.0)))
            submitting.start()
            refused = submit(api.url, settings.api_token)
            assert refused.status_code == 503, refused.text
            assert "Redis is full" in refused.json()["detail"] and refused.headers["Retry-After"]
            # Reads still answer; the job accepted before is all there.
            status = httpx.get(f"{api.url}/jobs/{record.id}", headers={"Authorization": f"Bearer {settings.api_token}"})
            assert status.status_code == 200 and status.json()["tiles_total"] == 1
            assert submitting.is_alive() and not outcome  # the worker waits with its tile
            farm.redis_bin.delete(*[f"junk:{i}" for i in range(junk_keys)])
            submitting.join(30)
            assert outcome["result"] == SubmitOutcome.accepted
            assert submit(api.url, settings.api_token).status_code == 201  # room again: accepted
        assert farm.redis_bin.hget(keys.tile_result(record.id, 1, 0), "data") == data
        assert farm.jobs.get(record.id).tiles_done == 1 and len(farm.jobs.list()) == 2
    finally:
        farm.close()


@pytest.fixture
def small_disk(tmp_path):
    """A 4 MB tmpfs of the test's own."""
    folder = tmp_path / "small"
    folder.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(folder)],
                             capture_output=True, text=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here ({mounted.stderr.strip() or 'not root'})")
    yield folder
    subprocess.run(["umount", "-l", str(folder)], check=False)


def test_a_frame_a_full_disk_cannot_take_waits_with_its_tiles_and_is_written_once_there_is_room(
        redis_url, make_settings, small_disk):
    settings = make_settings(redis_url, data_dir=small_disk, min_free_disk_mb=1)
    farm = Farm.from_settings(settings)
    try:
        farm.queue.ensure_groups()
        record = make_record(frames=(1,))
        farm.jobs.create(record, farm.queue)
        while (task := farm.queue.next_task("w1", block_ms=10)) is not None:
            _, token = farm.queue.claim(task, "w1")
            farm.queue.submit(task, token, "w1", fake_result(task.tile, value=5.0).to_bytes())
        filler = small_disk / "filler"
        with open(filler, "wb") as out:
            try:
                while True:
                    out.write(b"\0" * 65536)
                    out.flush()
            except OSError:
                pass
        compositor = Compositor(farm, "c1")
        compositor.idle_timeout_ms = 0  # take the pending entry again at once
        with pytest.raises(FrameDeferred):
            compositor.step(block_ms=10)
        state = farm.jobs.get(record.id)
        assert state.status == JobStatus.running and state.frames[0].status == FrameStatus.compositing
        assert "its disk is full" in state.warning and "No space left on device" in state.warning
        assert farm.redis_bin.exists(keys.tile_result(record.id, 1, 0))  # the tiles are kept
        assert not list(job_dir(small_disk, record.id).glob("*.tmp*"))  # no half-written file left
        with ApiServer(settings) as api:
            refused = submit(api.url, settings.api_token)
            assert refused.status_code == 507 and "PSSFARM_MIN_FREE_DISK_MB" in refused.json()["detail"]
            shown = httpx.get(f"{api.url}/jobs/{record.id}", headers={"Authorization": f"Bearer {settings.api_token}"})
            assert "its disk is full" in shown.json()["warning"]
        filler.unlink()
        assert compositor.step(block_ms=10)
        state = farm.jobs.get(record.id)
        assert state.status == JobStatus.done and state.warning is None
        channels, _ = read_exr(frame_paths(job_dir(small_disk, record.id), 1).exr)
        assert channels["RGB"][0, 0, 0] == 5.0
        assert not farm.redis_bin.exists(keys.tile_result(record.id, 1, 0))
    finally:
        farm.close()


def test_the_api_a_compositor_and_a_worker_start_against_a_full_redis_and_go_on_once_there_is_room(
        capped_redis, make_settings):
    # A Redis at its maxmemory refuses XGROUP CREATE even for a group that exists (a "denyoom"
    # command is refused before it runs), and every process of the farm makes its groups as it
    # starts: restarted against a full Redis, each used to die at start.
    settings = make_settings(capped_redis)
    farm = Farm.from_settings(settings)
    auth = {"Authorization": f"Bearer {settings.api_token}"}
    try:
        farm.queue.ensure_groups()
        Compositor(farm)  # a farm that ran before: its streams and groups exist
        record = make_record(size=(16, 16))
        farm.jobs.create(record, farm.queue)
        junk_keys = fill(farm.redis_bin)
        with ApiServer(settings) as api:
            assert httpx.get(f"{api.url}/jobs/{record.id}", headers=auth).json()["tiles_total"] == 1
            assert submit(api.url, settings.api_token).status_code == 503
        Compositor(farm)
        farm.queue.ensure_groups()  # what a worker does as it starts
        farm.redis_bin.delete(*[f"junk:{i}" for i in range(junk_keys)])
        assert take(farm.queue, "w1")[0].job_id == record.id  # the job accepted before is all there

        # A Redis full before the farm ever made its streams (another tenant filled it): the
        # processes start all the same (they say why in their logs), and the first submit once
        # there is room makes the streams its tiles go into.
        farm.redis.delete(*(keys.task_stream(lane, "") for lane in ("high", "normal", "low")), keys.FRAME_STREAM)
        junk_keys = fill(farm.redis_bin)
        with ApiServer(settings) as api:
            Compositor(farm)
            assert submit(api.url, settings.api_token).status_code == 503
            farm.redis_bin.delete(*[f"junk:{i}" for i in range(junk_keys)])
            made = submit(api.url, settings.api_token)
            assert made.status_code == 201, made.text
        assert take(farm.queue, "w2")[0].job_id == made.json()["id"]
    finally:
        farm.close()

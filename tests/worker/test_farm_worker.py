"""The farm end to end: real uvicorn, a real `pssfarm compositor` and real `pssfarm worker` processes.

One farm (Redis, API, compositor) serves the whole module; workers come and go
per test. Each worker has its own data folder, as if on its own machine: scenes
reach them only through Redis. Frames are tiny (door-gap at 32x18 or 64x36).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import redis

from services import keys
from services.client import FarmAPIError, FarmClient
from compositor.assembly import assemble_frame
from services.imageio import read_exr
from services.jobs import JobStore
from services.settings import Settings
from tests.conftest import ApiServer, child_env, pssfarm

DOOR_GAP = Path(__file__).resolve().parents[2] / "scenes" / "door-gap" / "scene.xml"
#: Workers take a silent worker's tile over after this long (heartbeats come every 0.5 s).
IDLE_TIMEOUT_S = 2.0
BROKEN_SCENE = b"""<scene version="3.0.0">
  <sensor type="perspective"><film type="hdrfilm"><integer name="width" value="16"/>
    <integer name="height" value="16"/></film></sensor>
  <shape type="sphere"><bsdf type="no_such_bsdf"/></shape>
</scene>"""


class E2EFarm:
    def __init__(self, redis_url: str, root: Path):
        self.root = root
        self.redis_url = redis_url
        self.settings = Settings(_env_file=None, redis_url=redis_url, data_dir=root / "api-data",
                                 api_token="e2e-token", task_idle_timeout_s=IDLE_TIMEOUT_S)
        self.env = child_env(PSSFARM_REDIS_URL=redis_url, PSSFARM_TASK_IDLE_TIMEOUT_S=str(IDLE_TIMEOUT_S))
        self.workers: list[subprocess.Popen] = []
        self.logs: list[Path] = []

    def spawn(self, name: str, args: list[str], data_dir: Path) -> subprocess.Popen:
        # One log per process: worker numbers restart with every test, and a log reused (appended
        # to) would show an earlier test's lines to this one's waits.
        log = self.root / f"{len(self.logs) + 1:02d}-{name}.log"
        self.logs.append(log)
        with open(log, "wb") as out:
            return subprocess.Popen(pssfarm(*args), env={**self.env, "PSSFARM_DATA_DIR": str(data_dir)},
                                    stdout=out, stderr=subprocess.STDOUT)

    def start_worker(self, grace_s: float = 20) -> subprocess.Popen:
        index = len(self.workers) + 1
        worker = self.spawn(f"worker-{index}", ["worker", "--threads", "1", "--grace", str(grace_s)],
                            self.root / f"machine-{index}")
        self.workers.append(worker)
        return worker

    def stop_workers(self) -> list[int]:
        """SIGTERM every worker; their exit codes (0: stopped cleanly, -9: killed by a test)."""
        for worker in self.workers:
            if worker.poll() is None:
                worker.send_signal(signal.SIGTERM)
        codes = [worker.wait(30) for worker in self.workers]
        self.workers.clear()
        return codes

    def live_workers(self) -> list[dict]:
        """GET /workers, restricted to the worker processes of the current test."""
        pids = {w.pid for w in self.workers}
        return [w for w in self.client.http.get("/workers").json() if w["pid"] in pids]

    def log_tail(self) -> str:
        return "\n".join(f"--- {p.name}\n{p.read_text()[-3000:]}" for p in self.logs if p.exists())


@pytest.fixture(scope="module")
def e2e(redis_server, tmp_path_factory):
    redis.Redis.from_url(redis_server).flushall()
    farm = E2EFarm(redis_server, tmp_path_factory.mktemp("farm"))
    # The compositor writes where the API reads: they share the API's data folder.
    compositor = farm.spawn("compositor", ["compositor"], farm.settings.data_dir)
    with ApiServer(farm.settings) as api:
        farm.client = FarmClient(api.url, "e2e-token", timeout=30)
        yield farm
        farm.stop_workers()
        compositor.send_signal(signal.SIGTERM)
        compositor.wait(10)
        farm.client.close()


@pytest.fixture
def farm(e2e):
    yield e2e
    codes = e2e.stop_workers()
    assert all(code in (0, -signal.SIGKILL) for code in codes), (codes, e2e.log_tail())


def wait_until(predicate, timeout_s: float, farm: E2EFarm, what: str):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.1)
    pytest.fail(f"timed out waiting for {what}\n{farm.log_tail()}")


def start_two_workers(farm: E2EFarm) -> None:
    farm.start_worker()
    farm.start_worker()
    wait_until(lambda: len(farm.live_workers()) == 2, 30, farm, "two workers")


def finish(farm: E2EFarm, job: dict, timeout_s: float = 90) -> dict:
    wait_until(lambda: farm.client.job(job["id"])["status"] not in ("queued", "running"), timeout_s, farm,
               f"job {job['id']} to end")
    return farm.client.job(job["id"])


def frame_pixels(farm: E2EFarm, job: dict, frame: int, tmp_path: Path) -> dict:
    path = tmp_path / f"{job['id']}-{frame}.exr"
    path.write_bytes(farm.client.http.get(f"/jobs/{job['id']}/frames/{frame}.exr").content)
    return read_exr(path)


def test_two_frame_animation_gives_two_exrs_equal_to_a_one_process_render(farm, tmp_path):
    farm.start_worker()
    job = farm.client.submit(DOOR_GAP, {"frames": "1-2", "spp": 8, "resolution": [32, 18], "tile_size": 16,
                                        "seed": "animation"})
    job = finish(farm, job)
    assert job["status"] == "done", (job, farm.log_tail())
    assert job["tiles_done"] == job["tiles_total"] == 8
    for frame in (1, 2):
        channels, header = frame_pixels(farm, job, frame, tmp_path)
        # (door-gap's film names no component_format: hdrfilm's default, half floats)
        assert channels["RGB"].shape == (18, 32, 3) and channels["RGB"].dtype == np.float16
        assert channels["variance"].shape == (18, 32) and (channels["spp"] > 0).all()
        assert header["pssfarm_job"] == job["id"] and header["pssfarm_frame"] == frame
        assert json.loads(header["pssfarm_params"]) == {"frame": str(frame)}
        assert header["pssfarm_render_time_s"] > 0
        stats = farm.client.http.get(f"/jobs/{job['id']}/frames/{frame}/stats").json()
        assert len(stats["tiles"]) == 4 and stats["regions"]["count"] == 4
        assert "iterations[0].zero_radiance_ratio" in stats["regions"]["columns"]
        preview = farm.client.http.get(f"/jobs/{job['id']}/frames/{frame}/preview.png")
        assert preview.headers["content-type"] == "image/png"
    assert (Path(farm.settings.data_dir) / "jobs" / job["id"] / "frame_0002.stats.json").is_file()

    # The same frame rendered in this process, tile by tile, assembled by the same function.
    from worker.engine.tile_runner import FrameRenderer

    record = JobStore(redis.Redis.from_url(farm.redis_url, decode_responses=True)).record(job["id"])
    renderer = FrameRenderer(DOOR_GAP, record.frame_spec(2), record.frame_params(2))
    local = [renderer.render_tile(tile, seed_key=(record.seed, 2)) for tile in record.tiles(2)]
    rgb, spp, variance, _ = assemble_frame(32, 18, local)
    channels, _ = frame_pixels(farm, job, 2, tmp_path)
    np.testing.assert_array_equal(channels["RGB"], rgb.astype(np.float16))
    np.testing.assert_array_equal(channels["variance"], variance)
    np.testing.assert_array_equal(channels["spp"], spp.astype(np.float32))


def test_one_or_two_workers_give_identical_pixels(farm, tmp_path):
    spec = {"frames": [5], "spp": 16, "resolution": [64, 36], "tile_size": 16, "seed": "same-noise"}
    farm.start_worker()
    one = finish(farm, farm.client.submit(DOOR_GAP, spec))
    farm.start_worker()
    wait_until(lambda: len(farm.live_workers()) == 2, 30, farm, "two workers")
    before = {w["pid"]: w["tiles_done"] for w in farm.live_workers()}
    two = finish(farm, farm.client.submit(DOOR_GAP, spec))
    assert one["status"] == two["status"] == "done", farm.log_tail()
    assert one["id"] != two["id"]
    # Both workers rendered some of the 12 tiles (they publish their count with each heartbeat).
    time.sleep(0.6)
    after = {w["pid"]: w["tiles_done"] for w in farm.live_workers()}
    assert all(after[pid] > before[pid] for pid in before), (before, after)
    np.testing.assert_array_equal(frame_pixels(farm, one, 5, tmp_path)[0]["RGB"],
                                  frame_pixels(farm, two, 5, tmp_path)[0]["RGB"])


def test_a_frame_guide_is_learnt_once_and_gives_the_pixels_of_a_one_process_render(farm, tmp_path):
    # world_scope frame: every tile starts from the frame's world guide, which one of the two
    # workers learns and both use (through Redis); the compositor deletes it with the tiles. (Kept on
    # the zero ratio alone: this tiny frame's 1-spp measuring pass is no test of the decision.)
    guiding = {"preset": "relay", "world_scope": "frame", "world_cells": 8, "world_min_records": 4,
               "world_min_efficiency": 0.0}
    spec = {"frames": [5], "spp": 16, "resolution": [64, 36], "tile_size": 16, "seed": "shared-guide",
            "guiding": guiding}
    start_two_workers(farm)
    job = finish(farm, farm.client.submit(DOOR_GAP, spec))
    assert job["status"] == "done", (job, farm.log_tail())
    learnt = f"job {job['id']} frame 5: learnt the frame's world guide"
    assert sum(log.read_text().count(learnt) for log in set(farm.logs) if log.exists()) == 1, farm.log_tail()
    r = redis.Redis.from_url(farm.redis_url)
    assert r.exists(keys.frame_guide(job["id"], 5)) == 0

    from worker.engine.tile_runner import FrameRenderer

    record = JobStore(redis.Redis.from_url(farm.redis_url, decode_responses=True)).record(job["id"])
    renderer = FrameRenderer(DOOR_GAP, record.frame_spec(5), record.frame_params(5))
    local = [renderer.render_tile(tile, seed_key=(record.seed, 5)) for tile in record.tiles(5)]
    assert sum(res.timings["world_learnt_cells"] for res in local) > 0
    rgb, _, _, _ = assemble_frame(64, 36, local)
    np.testing.assert_array_equal(frame_pixels(farm, job, 5, tmp_path)[0]["RGB"], rgb.astype(np.float16))


def hold_a_learning_part(farm: E2EFarm, job_id: str, frame: int):
    """What a worker that died while tracing the first part of a frame's learning pass leaves:
    the part's lock, and no result. The frame's workers cannot go on: they wait (learning
    ahead meanwhile). Returns the lock's release (as its expiry would come), for the test to
    call once it has seen what the workers did meanwhile."""
    r = redis.Redis.from_url(farm.redis_url)
    lock = keys.frame_learning_part_lock(job_id, frame, 0, 0)
    r.hset(keys.frame_learning(job_id, frame), "started", "a-dead-worker")
    r.set(lock, "a-dead-worker", px=60_000)
    return lambda: r.delete(lock)


def logged(farm: E2EFarm, text: str) -> bool:
    return any(text in log.read_text() for log in set(farm.logs) if log.exists())


def three_frames_each_guide_learnt_once(farm: E2EFarm, guiding: dict, seed: str,
                                        held_until: str | None = None) -> tuple[dict, str]:
    """Frames 1-3 of door-gap at 32x18 on two workers: the finished job, and the farm's logs,
    in which each frame's world guide was learnt exactly once. With ``held_until`` frame 1's
    learning is held up (:func:`hold_a_learning_part`) until a log line has that text."""
    spec = {"frames": "1-3", "spp": 16, "resolution": [32, 18], "tile_size": 16, "seed": seed, "guiding": guiding}
    job = farm.client.submit(DOOR_GAP, spec)
    release = hold_a_learning_part(farm, job["id"], 1) if held_until else None
    start_two_workers(farm)
    if release is not None:
        wait_until(lambda: logged(farm, held_until.format(job=job["id"])), 60, farm, repr(held_until))
        release()
    job = finish(farm, job)
    assert job["status"] == "done", (job, farm.log_tail())
    logs = "".join(log.read_text() for log in set(farm.logs) if log.exists())
    for frame in (1, 2, 3):
        assert logs.count(f"job {job['id']} frame {frame}: learnt the frame's world guide") == 1, farm.log_tail()
    return job, logs


def test_a_worker_waiting_for_a_frame_guide_learns_the_next_frames_and_the_pixels_stay_the_same(farm, tmp_path):
    # Three frames, two workers: while frame 1's learning waits (for a part a dead worker held),
    # the workers (which claimed tiles of frame 1) learn frame 2's guide meanwhile. Each guide is
    # learnt once in the farm, and every frame has the pixels of a one-process render, whoever
    # learnt its guide when.
    guiding = {"world_cells": 8, "world_min_records": 4, "world_auto": False}
    job, logs = three_frames_each_guide_learnt_once(farm, guiding, "learn-ahead",
                                                    held_until="job {job} frame 1: learnt frame 2's guide ahead")
    assert f"job {job['id']} frame 1: learnt frame 2's guide ahead" in logs, farm.log_tail()

    from worker.engine.tile_runner import FrameRenderer

    record = JobStore(redis.Redis.from_url(farm.redis_url, decode_responses=True)).record(job["id"])
    for frame in (1, 2, 3):
        renderer = FrameRenderer(DOOR_GAP, record.frame_spec(frame), record.frame_params(frame))
        local = [renderer.render_tile(tile, seed_key=(record.seed, frame)) for tile in record.tiles(frame)]
        rgb, _, _, _ = assemble_frame(32, 18, local)
        np.testing.assert_array_equal(frame_pixels(farm, job, frame, tmp_path)[0]["RGB"], rgb.astype(np.float16))


def test_learning_ahead_a_next_frame_that_does_not_load_fails_only_that_frame(farm):
    # Frame 2's parameters break its scene (queued past the API, which would refuse them). The
    # worker that learns ahead while frame 1's guide waits logs the failure and goes
    # on: frame 1 is not failed by it; frame 2's own tile fails the job, with the scene's error.
    from services.farm import Farm
    from services.jobs import JobRecord, new_job_id
    from services.render_spec import GuidingSpec, RenderSpec
    from services.scene_store import inspect_upload, scene_ref

    data = DOOR_GAP.read_bytes()
    spec = RenderSpec(spp=16, tile_size=16, resolution=(32, 18),
                      guiding=GuidingSpec(world_cells=8, world_min_records=4, world_auto=False))
    record = JobRecord(id=new_job_id(), created_at=time.time(), frames=[1, 2], spec=spec,
                       sizes={1: (32, 18), 2: (32, 18)}, per_frame={2: {"max_depth": "banana"}},
                       seed="ahead-broken", scene=scene_ref("scene.xml", data, inspect_upload("scene.xml", data)))
    direct = Farm.from_settings(farm.settings)
    direct.scenes.put(record.scene, data)
    direct.jobs.create(record, direct.queue)
    direct.close()
    release = hold_a_learning_part(farm, record.id, 1)  # the workers wait for frame 1: they learn ahead
    start_two_workers(farm)
    wait_until(lambda: logged(farm, f"job {record.id} frame 1: learning the next frame's guide ahead failed"), 60,
               farm, "a worker learning ahead")
    release()
    job = finish(farm, {"id": record.id}, timeout_s=90)
    logs = "".join(log.read_text() for log in set(farm.logs) if log.exists())
    assert f"job {record.id} frame 1: learning the next frame's guide ahead failed" in logs, farm.log_tail()
    assert job["status"] == "failed" and "banana" in job["error"], (job, farm.log_tail())
    assert {e["frame"] for e in job["errors"]} == {2}, job["errors"]
    assert job["frames"][0]["status"] != "failed", job["frames"]


#: One frame whose learning pass has 3 parts an iteration (96 rows) and takes a few seconds.
LEARNT_TOGETHER = {"frames": [5], "spp": 512, "resolution": [48, 96], "tile_size": 16}


def one_process_frame(farm: E2EFarm, job: dict, frame: int):
    from worker.engine.tile_runner import FrameRenderer

    record = JobStore(redis.Redis.from_url(farm.redis_url, decode_responses=True)).record(job["id"])
    renderer = FrameRenderer(DOOR_GAP, record.frame_spec(frame), record.frame_params(frame))
    local = [renderer.render_tile(tile, seed_key=(record.seed, frame)) for tile in record.tiles(frame)]
    width, height = record.sizes[frame]
    rgb, _, _, _ = assemble_frame(width, height, local)
    return rgb.astype(np.float16)


def learners(farm: E2EFarm, job: dict) -> int:
    """How many worker processes traced parts of the job's learning passes."""
    line = f"job {job['id']} frame 5: traced part"
    return sum(line in log.read_text() for log in set(farm.logs) if log.exists() and "worker" in log.name)


def test_a_frame_learnt_by_one_two_or_three_workers_has_the_pixels_of_a_one_process_render(farm, tmp_path):
    # The frame's learning pass is shared: each of its iterations' parts is traced by whichever
    # worker takes it, and merged in one order. The same frame (same seed) on one, two, then
    # three fresh workers (a worker keeps the guides it learnt: fresh ones must learn again):
    # the same bits every time.
    pixels, sharing = [], []
    for workers in (1, 2, 3):
        for _ in range(workers):
            farm.start_worker()
        wait_until(lambda: len(farm.live_workers()) == workers, 30, farm, f"{workers} workers")
        job = finish(farm, farm.client.submit(DOOR_GAP, {**LEARNT_TOGETHER, "seed": "together"}), timeout_s=180)
        assert job["status"] == "done", (job, farm.log_tail())
        pixels.append(frame_pixels(farm, job, 5, tmp_path)[0]["RGB"])
        sharing.append(learners(farm, job))
        assert farm.stop_workers() == [0] * workers
    assert sharing[0] == 1 and max(sharing[1:]) >= 2, (sharing, farm.log_tail())
    for other in pixels[1:]:
        np.testing.assert_array_equal(other, pixels[0])
    np.testing.assert_array_equal(pixels[0], one_process_frame(farm, job, 5))


def test_a_worker_killed_while_it_learns_leaves_the_others_the_same_pixels(farm, tmp_path):
    # kill -9 a worker while it holds a part of the frame's learning pass: its part's lock
    # expires and another worker traces that part (the same bits), its tile is taken over.
    start_two_workers(farm)
    job = farm.client.submit(DOOR_GAP, {**LEARNT_TOGETHER, "seed": "killed-learner"})
    r = redis.Redis.from_url(farm.redis_url, decode_responses=True)
    pattern = keys.frame_learning_part_lock(job["id"], 5, 0, 0).replace(":0:0:lock", ":*:lock")

    def learner():
        if not r.hlen(keys.frame_learning(job["id"], 5)):
            return None  # not into the pass yet: a part stored before the kill
        names = [r.get(lock) for lock in r.scan_iter(pattern)]
        pids = {w["name"]: w["pid"] for w in farm.live_workers()}
        return next((pids[n] for n in names if n in pids), None)

    victim = wait_until(learner, 60, farm, "a worker tracing a learning part")
    os.kill(victim, signal.SIGKILL)
    job = finish(farm, job, timeout_s=180)
    assert job["status"] == "done", (job, farm.log_tail())
    assert any("went silent" in e["error"] for e in job["errors"]), job["errors"]
    np.testing.assert_array_equal(frame_pixels(farm, job, 5, tmp_path)[0]["RGB"], one_process_frame(farm, job, 5))


@pytest.mark.serial  # asserts on wall-clock time: run alone (Makefile)
def test_a_time_limited_frame_is_planned_once_and_gives_the_pixels_of_its_plan(farm, tmp_path):
    # time_limit_s: one of the two workers pilots the frame and decides its spp (and its guide's
    # budget); every tile renders at it, and the frame is what one process renders with that plan.
    guiding = {"world_cells": 8, "world_min_records": 4, "world_auto": False}
    # (spp is only the cap: far above what fits in the limit on any machine that runs the tests;
    # a fast VM once planned all of 4096 in 12 s, which the test then rightly refused)
    spec = {"frames": [5], "spp": 65536, "resolution": [64, 36], "tile_size": 16, "seed": "budget",
            "time_limit_s": 6, "guiding": guiding}
    start_two_workers(farm)
    job = finish(farm, farm.client.submit(DOOR_GAP, spec), timeout_s=120)
    assert job["status"] == "done", (job, farm.log_tail())
    planned = f"job {job['id']} frame 5: "
    plan_lines = [line for log in set(farm.logs) if log.exists() for line in log.read_text().splitlines()
                  if planned in line and "spp fit in 6.0 s" in line]
    assert len(plan_lines) == 1, farm.log_tail()
    assert "parallelism 2.00" in plan_lines[0]  # two workers of one thread each on this machine
    assert redis.Redis.from_url(farm.redis_url).exists(keys.frame_plan(job["id"], 5)) == 0  # purged with the frame
    stats = farm.client.http.get(f"/jobs/{job['id']}/frames/5/stats").json()
    plans = {(tile["planned_spp"], tile["plan_learn_budget"]) for tile in stats["tiles"]}
    assert len(plans) == 1, plans
    spp, learn_budget = plans.pop()
    assert 16 < spp < 65536 and learn_budget > 0
    channels, header = frame_pixels(farm, job, 5, tmp_path)
    assert header["pssfarm_spp"] == spp and header["pssfarm_time_limit_s"] == 6
    assert (channels["spp"] >= spp).all()  # (the learning pass's samples are in the image too)

    from worker.engine.tile_runner import FrameRenderer

    record = JobStore(redis.Redis.from_url(farm.redis_url, decode_responses=True)).record(job["id"])
    renderer = FrameRenderer(DOOR_GAP, record.frame_spec(5), record.frame_params(5))
    guide = renderer.frame_guide((record.seed, 5), learn_budget)
    local = [renderer.render_tile(tile, seed_key=(record.seed, 5), spp=spp, frame_guide=guide)
             for tile in record.tiles(5)]
    rgb, _, _, _ = assemble_frame(64, 36, local)
    np.testing.assert_array_equal(channels["RGB"], rgb.astype(np.float16))


def test_frames_that_reuse_a_key_frames_guide_give_the_pixels_of_a_one_process_render(farm, tmp_path):
    # reuse previous_frame with groups of 2: frame 1 learns the guide frame 2 reuses (refreshed
    # over frame 2), frame 3 learns its own. Two workers; each guide is made once in the farm and
    # every guide is gone from Redis when the job is done.
    guiding = {"world_cells": 8, "world_min_records": 4, "world_auto": False, "reuse": "previous_frame",
               "reuse_frames": 2}
    job, _ = three_frames_each_guide_learnt_once(farm, guiding, "reuse")
    r = redis.Redis.from_url(farm.redis_url)
    assert not any(r.exists(keys.frame_guide(job["id"], f)) for f in (1, 2, 3))
    reused = {f: farm.client.http.get(f"/jobs/{job['id']}/frames/{f}/stats").json()["summary"]["world_guide_reused"]
              for f in (1, 2, 3)}
    assert reused == {1: False, 2: True, 3: False}

    from worker.engine.tile_runner import FrameRenderer

    record = JobStore(redis.Redis.from_url(farm.redis_url, decode_responses=True)).record(job["id"])
    key_guide = None
    for frame in (1, 2, 3):
        renderer = FrameRenderer(DOOR_GAP, record.frame_spec(frame), record.frame_params(frame))
        seed_key = (record.seed, frame)
        if frame in (1, 3):
            guide = key_guide = renderer.frame_guide(seed_key, key_frame=True)
        else:
            guide = renderer.reused_frame_guide(seed_key, key_guide)
        local = [renderer.render_tile(tile, seed_key=seed_key, frame_guide=guide) for tile in record.tiles(frame)]
        rgb, _, _, _ = assemble_frame(32, 18, local)
        np.testing.assert_array_equal(frame_pixels(farm, job, frame, tmp_path)[0]["RGB"], rgb.astype(np.float16))


def test_an_adaptively_sampled_job_serves_its_spp_heat_map(farm, tmp_path):
    # noise_threshold: the frame's pixels get their own sample counts (the EXR's spp channel),
    # its summary says how many, and a heat map of them is served beside the preview.
    farm.start_worker()
    spec = {"frames": [5], "spp": 128, "min_spp": 16, "noise_threshold": 0.2, "resolution": [64, 36],
            "tile_size": 32, "seed": "adaptive"}
    job = finish(farm, farm.client.submit(DOOR_GAP, spec))
    assert job["status"] == "done", (job, farm.log_tail())
    frame = farm.client.job(job["id"])["frames"][0]
    heat = farm.client.http.get(frame["spp_map"])
    assert heat.status_code == 200 and heat.headers["content-type"] == "image/png"
    channels, _ = frame_pixels(farm, job, 5, tmp_path)
    summary = farm.client.http.get(f"/jobs/{job['id']}/frames/5/stats").json()["summary"]
    assert summary["spp_min"] == channels["spp"].min() < channels["spp"].max() == summary["spp_max"]
    # A job without it has no heat map: 404 with the reason.
    plain = finish(farm, farm.client.submit(DOOR_GAP, {**spec, "noise_threshold": None, "min_spp": None, "spp": 8}))
    missing = farm.client.http.get(f"/jobs/{plain['id']}/frames/5/spp.png")
    assert missing.status_code == 404 and "no noise_threshold" in missing.json()["detail"]


def test_cancel_mid_job(farm):
    farm.start_worker()
    job = farm.client.submit(DOOR_GAP, {"frames": "1-6", "spp": 64, "resolution": [64, 36], "tile_size": 16})
    wait_until(lambda: farm.client.job(job["id"])["tiles_done"] >= 2, 60, farm, "the first tiles")
    cancelled = farm.client.cancel(job["id"])
    assert cancelled["status"] == "cancelled"
    time.sleep(1.0)  # a tile in flight when the job was cancelled is dropped, not counted
    after = farm.client.job(job["id"])
    assert after["status"] == "cancelled" and after["tiles_done"] == cancelled["tiles_done"]
    r = redis.Redis.from_url(farm.redis_url)
    wait_until(lambda: r.xlen(keys.task_stream("normal")) == 0, 30, farm, "the cancelled tasks to be dropped")


def test_cancel_stops_the_tile_being_rendered_before_its_next_wavefront(farm):
    """A cancelled job's tile does not run to its end: the worker checks the job before each
    wavefront (FrameRenderer.interruptible), drops the tile and is free for the next job. (Two
    signals call it off, the job's status read before a launch and the heartbeat's 'inactive';
    with these tests' 0.5 s heartbeats either alone passes, neither fails.) The
    tile here has eight short collection passes (128 spp each) before a render pass of 1024 spp;
    the cancel comes during the first ones."""
    spec = {"frames": "1", "resolution": [64, 36], "tile_size": 64,
            "guiding": {"preset": "farm", "collect_iterations": 8, "collect_fraction": 0.5}}
    worker = farm.start_worker()
    warm = finish(farm, farm.client.submit(DOOR_GAP, {**spec, "spp": 64}), timeout_s=120)  # compiles
    assert warm["status"] == "done"
    log = farm.logs[-1]
    job = farm.client.submit(DOOR_GAP, {**spec, "spp": 2048})
    wait_until(lambda: any(w.get("job") == job["id"] for w in farm.live_workers()), 60, farm,
               "the worker to start the tile")
    cancelled_at = time.monotonic()
    farm.client.cancel(job["id"])
    wait_until(lambda: "stopped mid-render (the job ended)" in log.read_text(), 30, farm, "the tile to stop")
    stopped_s = time.monotonic() - cancelled_at
    # The whole tile takes 2048 / 128 = 16 times a collection pass; stopping at the next pass
    # boundary takes at most one (plus the 50 ms status check and this test's polling).
    assert stopped_s < 4.0, f"the tile stopped {stopped_s:.1f} s after the cancel\n{farm.log_tail()}"
    r = redis.Redis.from_url(farm.redis_url)
    assert r.xlen(keys.task_stream("normal")) == 0  # the tile's entry was acked and dropped
    after = farm.client.job(job["id"])
    assert after["status"] == "cancelled" and after["tiles_done"] == 0
    # The worker is free at once: the next job renders.
    assert finish(farm, farm.client.submit(DOOR_GAP, {**spec, "spp": 16}), timeout_s=60)["status"] == "done"
    assert worker.poll() is None


def test_a_broken_scene_is_refused_at_submit_and_fails_its_job_in_a_worker(farm):
    scene = farm.root / "broken.xml"
    scene.write_bytes(BROKEN_SCENE)
    # The API loads the scene at submit (services.scene_probe): a 400 with Mitsuba's message.
    with pytest.raises(FarmAPIError) as refused:
        farm.client.submit(scene, {"frames": "1", "spp": 4, "tile_size": 8})
    assert refused.value.status_code == 400 and "no_such_bsdf" in refused.value.detail

    # A job that reaches the queue anyway (queued past the API, or a scene only the worker's
    # variant refuses) fails at its first tile, with the same message, and is not retried.
    from services.farm import Farm
    from services.jobs import JobRecord, new_job_id
    from services.render_spec import RenderSpec
    from services.scene_store import inspect_upload, scene_ref

    farm.start_worker()
    direct = Farm.from_settings(farm.settings)
    record = JobRecord(id=new_job_id(), created_at=time.time(), frames=[1], spec=RenderSpec(spp=4, tile_size=8),
                       sizes={1: (16, 16)}, seed="broken",
                       scene=scene_ref("broken.xml", BROKEN_SCENE, inspect_upload("broken.xml", BROKEN_SCENE)))
    direct.scenes.put(record.scene, BROKEN_SCENE)
    direct.jobs.create(record, direct.queue)
    direct.close()
    job = finish(farm, {"id": record.id}, timeout_s=60)
    assert job["status"] == "failed"
    assert "cannot load scene" in job["error"] and "no_such_bsdf" in job["error"], job["error"]
    assert job["frames"][0]["status"] == "failed"


def test_a_killed_workers_tile_is_finished_by_another(farm, tmp_path):
    """kill -9 the worker that renders the only tile; the other one takes it over after the idle timeout."""
    farm.start_worker()
    farm.start_worker()
    wait_until(lambda: len(farm.live_workers()) == 2, 30, farm, "two workers")
    job = farm.client.submit(DOOR_GAP, {"frames": "1", "spp": 512, "resolution": [64, 36], "tile_size": 64,
                                        "half": True})
    rendering = wait_until(
        lambda: [w for w in farm.live_workers() if w.get("job") == job["id"]], 30, farm,
        "a worker to start the tile")[0]
    os.kill(rendering["pid"], signal.SIGKILL)
    job = finish(farm, job, timeout_s=90)
    assert job["status"] == "done", (job, farm.log_tail())
    assert [e["worker"] for e in job["errors"]] == [rendering["name"]]
    assert "went silent" in job["errors"][0]["error"]
    channels, _ = frame_pixels(farm, job, 1, tmp_path)
    assert channels["RGB"].dtype == np.float16 and channels["RGB"].shape == (36, 64, 3)

    # The survivor stops cleanly on SIGTERM and leaves the worker list.
    survivor = next(w for w in farm.workers if w.poll() is None)
    survivor.send_signal(signal.SIGTERM)
    assert survivor.wait(20) == 0
    assert farm.client.http.get("/workers").json() == []


def test_a_stopping_worker_hands_its_tile_back(farm):
    """SIGTERM mid-tile with a short grace: the worker requeues the tile and exits; another one renders
    it at once (no idle timeout to wait for), and no attempt is counted as failed."""
    farm.start_worker(grace_s=0.3)
    farm.start_worker(grace_s=0.3)
    wait_until(lambda: len(farm.live_workers()) == 2, 30, farm, "two workers")
    job = farm.client.submit(DOOR_GAP, {"frames": "1", "spp": 512, "resolution": [64, 36], "tile_size": 64})
    rendering = wait_until(lambda: [w for w in farm.live_workers() if w.get("job") == job["id"]], 30, farm,
                           "a worker to start the tile")[0]
    stopping = next(w for w in farm.workers if w.pid == rendering["pid"])
    stopping.send_signal(signal.SIGTERM)
    assert stopping.wait(10) == 0
    # (120 s: the remaining worker traces the whole learning pass alone; under make test's load it
    # took 21.8 s of a 60-s limit once, and the tile after it the rest.)
    job = finish(farm, job, timeout_s=120)
    assert job["status"] == "done" and job["errors"] == [], (job, farm.log_tail())

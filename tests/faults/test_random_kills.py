"""Random kill trials against a real local farm (`make faults`; not part of `make test`).

`pssfarm up` runs Redis (AOF on), the API, a compositor and two workers, and starts again
whatever dies. Each trial submits the same two-frame job (same seed, so the same pixels),
waits until a random number of its 24 tiles (0.3-1 s each) are done, and `kill -9`s one random part of the
farm: a worker, the compositor, the API or Redis. The job must still end done, and its EXRs must hold exactly the pixels of an
undisturbed run. ``PSSFARM_FAULT_TRIALS`` (20) trials, drawn from ``PSSFARM_FAULT_SEED`` (0).
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import time
from pathlib import Path

import numpy as np

from services import keys
from services.client import FarmClient
from services.imageio import read_exr
from services.queue import LANES
from tests.conftest import start_up

DOOR_GAP = Path(__file__).resolve().parents[2] / "scenes" / "door-gap" / "scene.xml"
SPEC = {"frames": "1-2", "spp": 128, "resolution": [128, 72], "tile_size": 32, "seed": "fault-trials"}
VICTIMS = ["worker", "worker", "compositor", "api", "redis"]


def children(pid: int) -> dict[str, list[int]]:
    """The farm's processes under `pssfarm up` (its direct children), by role."""
    listed = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout.split()
    roles: dict[str, list[int]] = {}
    for child in map(int, listed):
        try:
            command = Path(f"/proc/{child}/cmdline").read_bytes().split(b"\0")
        except FileNotFoundError:
            continue
        words = [c.decode() for c in command if c]
        role = "redis" if "redis-server" in words[0] else next(
            (w for w in words if w in ("worker", "compositor", "api")), None)
        if role:
            roles.setdefault(role, []).append(child)
    return roles


def diagnose(redis_url: str, job_id: str) -> str:
    """What Redis holds about a stalled job: its status, and each task stream's entries and pending."""
    import redis

    r = redis.Redis.from_url(redis_url, decode_responses=True)
    try:
        lines = [f"job {job_id}: {r.hget(keys.job(job_id), 'status')}, tiles_done {r.hget(keys.job(job_id), 'tiles_done')}"]
        for lane in LANES:
            stream = keys.task_stream(lane)
            groups = r.xinfo_groups(stream) if r.exists(stream) else []
            lines.append(f"{stream}: {r.xlen(stream) if r.exists(stream) else 'missing'} entries, groups {groups}")
        return "\n".join(lines)
    except Exception as exc:  # noqa: BLE001 - a diagnosis, never the failure itself
        return f"(Redis could not be read: {exc})"
    finally:
        r.close()


LAST_ERROR: list[str] = [""]


def dump_stacks(pid: int, log: Path) -> str:
    """SIGUSR1 to each farm process (faulthandler): their threads' stacks land in the log."""
    for role, pids in children(pid).items():
        if role != "redis":
            for child in pids:
                os.kill(child, signal.SIGUSR1)
                time.sleep(0.5)  # one at a time: their dumps share the log
    return log.read_text()[-20000:]


def job_state(client: FarmClient, job_id: str) -> dict | None:
    """The job, or None while the API (or Redis behind it) is down or starting again."""
    try:
        return client.job(job_id)
    except Exception as exc:  # noqa: BLE001 - connection refused, 503 while Redis restarts
        LAST_ERROR[0] = f"{type(exc).__name__}: {exc}"
        return None


def submit(client: FarmClient, deadline_s: float = 60) -> dict:
    deadline = time.monotonic() + deadline_s
    while True:
        try:
            return client.submit(DOOR_GAP, SPEC)
        except Exception:  # noqa: BLE001 - a previous trial's victim may still be starting
            assert time.monotonic() < deadline, "the farm did not accept a job"
            time.sleep(0.5)


def frames_of(client: FarmClient, job_id: str, folder: Path) -> list[np.ndarray]:
    """The job's two frames, downloaded as a client would: a 503 (the API's Redis restarting,
    when the kill came after the job's end) is retried after its Retry-After."""
    pixels = []
    for frame in (1, 2):
        path = folder / f"{job_id}-{frame}.exr"
        deadline = time.monotonic() + 60
        while (response := client.http.get(f"/jobs/{job_id}/frames/{frame}.exr")).status_code == 503:
            assert time.monotonic() < deadline, response.text
            time.sleep(float(response.headers.get("Retry-After", 1)))
        assert response.status_code == 200, (response.status_code, response.text)
        path.write_bytes(response.content)
        channels, _header = read_exr(path)
        pixels.append(channels["RGB"])
    return pixels


def test_random_kills_leave_every_frame_done_with_identical_pixels(tmp_path):
    trials = int(os.environ.get("PSSFARM_FAULT_TRIALS", "20"))
    rng = random.Random(int(os.environ.get("PSSFARM_FAULT_SEED", "0")))
    farm = start_up(tmp_path, workers=2, PSSFARM_TASK_IDLE_TIMEOUT_S="2")
    up, log = farm.process, farm.log
    try:
        redis_url = farm.redis_url
        client = FarmClient(farm.url, farm.token, timeout=10.0)
        baseline_job = submit(client)
        deadline = time.monotonic() + 300
        while (state := job_state(client, baseline_job["id"])) is None or state["status"] in ("queued", "running"):
            assert time.monotonic() < deadline, log.read_text()[-3000:]
            time.sleep(0.2)
        assert state["status"] == "done", state
        baseline = frames_of(client, baseline_job["id"], tmp_path)
        tiles_total = state["tiles_total"]
        took = []
        mid_job = 0
        for trial in range(trials):
            victim = rng.choice(VICTIMS)
            kill_after = rng.randrange(0, tiles_total - 1)  # tiles done
            started = time.monotonic()
            job = submit(client)
            deadline = time.monotonic() + 60
            while (state := job_state(client, job["id"])) is None or (
                    state["tiles_done"] < kill_after and state["status"] in ("queued", "running")):
                assert time.monotonic() < deadline, f"trial {trial}: job {job['id']} stalled at {state} ({LAST_ERROR[0]})\n" \
                                                    f"{diagnose(redis_url, job['id'])}\n{dump_stacks(up.pid, log)}"
                time.sleep(0.02)
            running, tiles_at_kill = state["status"] in ("queued", "running"), state["tiles_done"]
            mid_job += running
            pids = children(up.pid).get(victim, [])
            assert pids, f"trial {trial}: no {victim} under pssfarm up: {children(up.pid)}"
            os.kill(rng.choice(pids), signal.SIGKILL)
            deadline = time.monotonic() + 300
            while (state := job_state(client, job["id"])) is None or state["status"] in ("queued", "running"):
                assert time.monotonic() < deadline, f"trial {trial} ({victim}): the job did not end ({LAST_ERROR[0]})\n" \
                                                    f"{diagnose(redis_url, job['id'])}\n{dump_stacks(up.pid, log)}"
                time.sleep(0.2)
            assert state["status"] == "done", (trial, victim, state)
            pixels = frames_of(client, job["id"], tmp_path)
            for frame, (got, want) in enumerate(zip(pixels, baseline), start=1):
                assert got.tobytes() == want.tobytes(), f"trial {trial} ({victim}): frame {frame} differs"
            took.append(time.monotonic() - started)
            print(f"trial {trial:2d}: kill -9 {victim:10s} at {tiles_at_kill:2d} tiles done"
                  f"{'' if running else ' (job already done)'}: done, identical pixels, {took[-1]:.1f} s",
                  flush=True)
        print(f"{trials} trials ({mid_job} killed mid-job): every job done with identical pixels; "
              f"{np.median(took):.1f} s median, {max(took):.1f} s longest", flush=True)
        assert mid_job >= 0.8 * trials, "most kills must land while the job runs"
        client.close()
    finally:
        farm.stop()
    assert "started again" in log.read_text()

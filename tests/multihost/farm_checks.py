"""What the multihost tests check a job by, read as a user would: over HTTP, and Redis's counters."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

from services import keys
from services.client import FarmClient, FarmError
from services.imageio import read_exr
from tests.multihost.lab_farm import LabFarm

def wait_for(predicate, timeout_s: float, what: str):
    """``predicate()``'s first true value; an exception (the API cut off) counts as not yet."""
    deadline, why = time.monotonic() + timeout_s, ""
    while time.monotonic() < deadline:
        try:
            if value := predicate():
                return value
        except FarmError as exc:
            why = f" (last: {exc})"
        time.sleep(0.1)
    raise AssertionError(f"{what}: not within {timeout_s:.0f} s{why}")


def ended(client: FarmClient, job_id: str, timeout_s: float = 180) -> dict:
    job = wait_for(lambda: (j := client.job(job_id))["status"] not in ("queued", "running") and j,
                   timeout_s, f"job {job_id} ending")
    assert job["status"] == "done", job
    assert job["tiles_done"] == job["tiles_total"], job  # a tile counted twice would show here
    return job


def download(client: FarmClient, path: str, timeout_s: float = 60.0):
    """GET ``path``, asked again while the API is away (restarting, cut off) or answers 503."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            response = client.http.get(path)
            if response.status_code != 503:
                assert response.status_code == 200, response.text
                return response
        except httpx.TransportError:
            pass
        assert time.monotonic() < deadline, f"{path}: no answer within {timeout_s:.0f} s"
        time.sleep(1.0)


def frames_of(client: FarmClient, job: dict) -> list[bytes]:
    """The job's frames, downloaded as a user would: each frame's channels' bytes (every channel
    of the EXR: beauty, variance, spp, AOVs, a denoised layer) in name order."""
    pixels = []
    with tempfile.TemporaryDirectory() as folder:
        for frame in job["frames"]:
            response = download(client, f"/jobs/{job['id']}/frames/{frame['frame']}.exr")
            path = Path(folder) / f"{frame['frame']}.exr"
            path.write_bytes(response.content)
            channels, _ = read_exr(path)
            pixels.append(b"".join(np.ascontiguousarray(channels[name]).tobytes() for name in sorted(channels)))
    return pixels


def rendering(client: FarmClient, worker: str) -> dict | None:
    """The worker's published state while it renders a tile, else None."""
    state = next((w for w in client.workers() if w["name"] == worker), None)
    return state if state is not None and state.get("tile") is not None else None


def counter(farm: LabFarm, name: str) -> int:
    return int(farm.redis().hget(keys.COUNTERS, name) or 0)

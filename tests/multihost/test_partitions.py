"""The farm across hosts (`make multihost-test`, as root): partitions of a worker, the compositor
and the API, and workers on slow, lossy links. Every job must end done, with exactly the pixels of
an undisturbed run, and no tile counted twice.

Each partition lasts ``PSSFARM_PARTITION_S`` seconds (12: within the 10-90 s the farm is meant to
ride out, short enough for CI); the random trials (``test_partition_trials.py``) draw 10-90 s.
"""

from __future__ import annotations

import os
import random
import threading
import time
import zipfile
from pathlib import Path

import pytest

from services.client import FarmClient
from tests.multihost.farm_checks import counter, ended, frames_of, rendering, wait_for
from tests.multihost.lab_farm import LabFarm
from tests.multihost.netlab import unavailable

WHY_NOT = unavailable()
pytestmark = pytest.mark.skipif(WHY_NOT is not None, reason=f"multihost tests skipped: {WHY_NOT}")

DOOR_GAP = Path(__file__).resolve().parents[2] / "scenes" / "door-gap" / "scene.xml"
SPEC = {"frames": "1-2", "spp": 128, "resolution": [128, 72], "tile_size": 32, "seed": "multihost"}
PARTITION_S = float(os.environ.get("PSSFARM_PARTITION_S", "12"))


# ----------------------------------------------------------------- fixtures ---
@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    farm = LabFarm(tmp_path_factory.mktemp("lab"), workers=2).start()
    yield farm
    farm.stop()


@pytest.fixture(scope="module")
def undisturbed(lab) -> list[bytes]:
    """The frames of the test job rendered with no fault: what every disturbed run must equal."""
    with lab.client() as client:
        return frames_of(client, ended(client, client.submit(DOOR_GAP, SPEC)["id"]))


# -------------------------------------------------------------------- tests ---
def test_a_worker_cut_off_mid_tile_is_taken_over_its_late_result_refused_and_it_works_on(lab, undisturbed):
    rng = random.Random(1)
    with lab.client() as client:
        reclaimed_before = counter(lab, "tiles_reclaimed")
        job = client.submit(DOOR_GAP, SPEC)
        tiles_before = wait_for(lambda: rendering(client, "w1"), 60, "w1 rendering a tile")["tiles_done"]
        time.sleep(rng.uniform(0, 0.3))  # somewhere in the tile
        lab.lab.cut("w1")
        time.sleep(PARTITION_S)
        lab.lab.heal("w1")
        healed_at = time.monotonic()
        # Back on the network, w1 takes tiles again (of this job, or of a second one queued now).
        second = client.submit(DOOR_GAP, {**SPEC, "seed": "multihost-after"})
        wait_for(lambda: next((w for w in client.workers() if w["name"] == "w1"), {}).get("tiles_done", 0)
                 > tiles_before, 90, "w1 rendering again after the partition")
        print(f"w1 back at work {time.monotonic() - healed_at:.1f} s after the heal")
        done = ended(client, job["id"])
        assert frames_of(client, done) == undisturbed
        assert counter(lab, "tiles_reclaimed") > reclaimed_before  # w2 took w1's tile over
        ended(client, second["id"])
    log = lab.log("w1")
    # What w1 did with the tile it held: its late submit refused, or the render stopped once it
    # could see the tile was taken over.
    # ("job X frame 1 tile 4: stale in ..." or "tile 1 of job X was taken over ...: stopping it")
    said = [line for line in log.splitlines() if job["id"] in line and ("stale" in line or "taken over" in line)]
    assert said, log[-3000:]


def test_the_compositor_cut_off_mid_frame_writes_the_frame_once_healed(lab, undisturbed):
    with lab.client() as client:
        job = client.submit(DOOR_GAP, SPEC)
        # Cut as the first frame's tiles are all in: the compositor is reading or about to read them.
        wait_for(lambda: client.job(job["id"])["frames"][0]["status"] in ("compositing", "done"), 120,
                 "frame 1 complete")
        lab.lab.cut("comp")
        time.sleep(PARTITION_S)
        lab.lab.heal("comp")
        done = ended(client, job["id"])
        assert frames_of(client, done) == undisturbed and not done["errors"], done["errors"]
    assert "Redis is unreachable" in lab.log("compositor")


def big_upload(folder: Path) -> Path:
    """door-gap zipped with 3 MB of incompressible padding: an upload of seconds on a slow link."""
    path = folder / "door-gap-padded.zip"
    with zipfile.ZipFile(path, "w") as archive:
        archive.write(DOOR_GAP, "scene.xml")
        archive.writestr("padding.bin", random.Random(0).randbytes(3 << 20))
    return path


def test_the_api_cut_off_mid_upload_loses_nothing_and_the_retried_submit_makes_one_job(lab, undisturbed, tmp_path):
    """The client's upload crosses a 1 MB/s link (the proxy on the API's host); the API's host is
    cut off a second into it. The client's submit times out and is sent again with its
    Idempotency-Key until the API answers: one job, rendered as the undisturbed one."""
    upload = big_upload(tmp_path)
    lab.start_proxy("api", "api-link", f"{lab.lab.addresses['api']}:8001", f"{lab.lab.addresses['api']}:8000",
                    "--delay-ms", "5", "--jitter-ms", "0", "--loss", "0", "--rate-kbps", "1000")
    jobs_before = len(lab.client().jobs(limit=1000))
    # A timeout above the upload's 3 s and the scene check's seconds, below the partition's length.
    slow = FarmClient(f"http://{lab.lab.addresses['api']}:8001", lab.token, timeout=8.0)

    def cut_soon():
        time.sleep(1.0)
        lab.lab.cut("api")
        time.sleep(PARTITION_S)
        lab.lab.heal("api")

    cutter = threading.Thread(target=cut_soon)
    cutter.start()
    started = time.monotonic()
    job = slow.submit(upload, SPEC, retry_s=PARTITION_S + 60)
    took = time.monotonic() - started
    cutter.join()
    assert took > PARTITION_S, f"the submit returned after {took:.1f} s, before the API was back"
    print(f"the submit cut off mid-upload returned its job {took - PARTITION_S - 1:.1f} s after the heal")
    with lab.client() as client:
        assert len(client.jobs(limit=1000)) == jobs_before + 1
        assert frames_of(client, ended(client, job["id"])) == undisturbed
    slow.close()
    # Scenes stored: the earlier tests' one and this upload's, once each.
    assert len(lab.redis().keys("pssfarm:scene:*")) <= 2


def test_workers_on_slow_lossy_links_render_every_job_identically(tmp_path_factory, undisturbed):
    """Each worker talks to Redis through the proxy on its own host: 20-30 ms each way, 2% of
    chunks stalled 300 ms (lost segments), each connection reset after 20 s on average."""
    farm = LabFarm(tmp_path_factory.mktemp("lossy"), workers=2, lab_index=1, worker_link=[
        "--delay-ms", "20", "--jitter-ms", "10", "--loss", "0.02", "--loss-stall-ms", "300",
        "--reset-mean-s", "20"]).start()
    try:
        with farm.client() as client:
            first = client.submit(DOOR_GAP, SPEC)
            second = client.submit(DOOR_GAP, SPEC)
            for job in (first, second):
                assert frames_of(client, ended(client, job["id"], timeout_s=300)) == undisturbed
    finally:
        farm.stop()

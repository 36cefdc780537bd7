"""The soak (`make soak`, ``PSSFARM_SOAK_S`` seconds: 3600 in the documented run).

The lab's farm (two workers) takes random jobs of four kinds (a still, a three-frame animation,
an adaptive frame, a denoised frame; each kind with its own seed, so its pixels are known) for
the whole time, two at a time, while the soak also cancels a running job and resubmits it, kills
a random process with ``kill -9`` (started again after 1-5 s, as a supervisor would) and cuts a
random host off for 5-30 s. At the end:

- every job that ended done has exactly the channels of its kind's undisturbed render (made at
  the start), and none failed;
- memory did not grow with the jobs done: each role's largest RSS in the last third of the soak is
  at most 1.25x its largest in the first third, plus 64 MB; Redis's ``used_memory`` likewise;
- jobs that ended more than ``PSSFARM_JOB_RETENTION_S`` (120 s here) ago are forgotten, and no
  key of a forgotten job is left in Redis.

The figures (jobs, faults, RSS by role) are printed and written to ``soak.json`` in the test's
folder.
"""

from __future__ import annotations

import json
import os
import random
import time
from pathlib import Path

import pytest

from services import keys
from services.client import FarmError
from tests.multihost.farm_checks import frames_of, wait_for
from tests.multihost.lab_farm import LabFarm
from tests.multihost.netlab import unavailable
from tests.multihost.test_partitions import DOOR_GAP

WHY_NOT = unavailable()
pytestmark = pytest.mark.skipif(WHY_NOT is not None, reason=f"soak skipped: {WHY_NOT}")

BASE = {"resolution": [96, 54], "tile_size": 32}
KINDS = {
    "still": {**BASE, "frames": "1", "spp": 64, "seed": "soak-still"},
    "animation": {**BASE, "frames": "1-3", "spp": 32, "seed": "soak-animation"},
    "adaptive": {**BASE, "frames": "2", "spp": 128, "noise_threshold": 0.05, "seed": "soak-adaptive"},
    "denoised": {**BASE, "frames": "3", "spp": 32, "denoise": True, "seed": "soak-denoised"},
}
RETENTION_S = 120
IN_FLIGHT = 2


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except FileNotFoundError:
        return None
    return None


class Soak:
    """The soak's state: the jobs it follows and what it measured."""

    def __init__(self, farm: LabFarm, rng: random.Random):
        self.farm, self.rng = farm, rng
        self.client = farm.client(timeout=10.0)
        self.undisturbed: dict[str, list[bytes]] = {}
        self.following: dict[str, str] = {}  # job id -> kind
        self.counts = {"done": 0, "cancelled": 0, "resubmitted": 0, "kills": 0, "cuts": 0}
        self.samples: list[dict] = []  # time, role -> RSS MB, redis used_memory MB

    def submit(self, kind: str) -> None:
        self.following[self.client.submit(DOOR_GAP, KINDS[kind])["id"]] = kind

    def check_ended(self) -> None:
        for job_id, kind in list(self.following.items()):
            try:
                job = self.client.job(job_id)
            except FarmError:
                return  # the API or Redis is down or cut off: look again later
            if job["status"] in ("queued", "running"):
                continue
            assert job["status"] in ("done", "cancelled"), job
            if job["status"] == "done":
                assert frames_of(self.client, job) == self.undisturbed[kind], f"{kind} job {job_id} differs"
                assert job["tiles_done"] == job["tiles_total"], job
            self.counts[job["status"]] += 1
            del self.following[job_id]

    def disturb(self) -> None:
        """One random fault: a cancel and resubmit, a kill -9, or a partition."""
        action = self.rng.choice(["cancel", "kill", "kill", "cut"])
        if action == "cancel" and self.following:
            job_id = self.rng.choice(sorted(self.following))
            try:
                self.client.cancel(job_id)
                again = self.client.resubmit(job_id)
            except FarmError:
                return  # it ended meanwhile, or the API is away
            self.following[again["id"]] = self.following[job_id]
            self.counts["resubmitted"] += 1
        elif action == "kill":
            victim = self.rng.choice(["w1", "w2", "compositor", "api", "redis"])
            self.farm.kill(victim)
            time.sleep(self.rng.uniform(1, 5))
            self.farm.restart(victim)
            self.counts["kills"] += 1
        elif action == "cut":
            host = self.rng.choice(["w1", "w2", "comp", "api", "redis"])
            self.farm.lab.cut(host)
            time.sleep(self.rng.uniform(5, 30))
            self.farm.lab.heal(host)
            self.counts["cuts"] += 1

    def sample(self, started: float) -> None:
        row = {"t": time.monotonic() - started}
        for name, process in self.farm.processes.items():
            if (mb := rss_mb(process.pid)) is not None:
                row[name] = mb
        client = self.farm.redis()
        try:
            row["redis_used"] = client.info("memory")["used_memory"] / 2**20
        except Exception:  # noqa: BLE001 - Redis killed or cut off this moment
            pass
        finally:
            client.close()
        self.samples.append(row)


def grew(samples: list[dict], role: str) -> tuple[float, float]:
    """(largest in the first third, largest in the last third) of a role's samples."""
    third = len(samples) // 3
    first = max((s[role] for s in samples[:third] if role in s), default=0.0)
    last = max((s[role] for s in samples[-third:] if role in s), default=0.0)
    return first, last


SOAK_S = float(os.environ.get("PSSFARM_SOAK_S", "3600"))


@pytest.mark.timeout(SOAK_S + 1800)  # (not pyproject's 600 s: the soak's length, then its jobs' ends and checks)
def test_the_farm_soaks_without_losing_a_frame_or_growing(tmp_path):
    length_s = SOAK_S
    rng = random.Random(int(os.environ.get("PSSFARM_SOAK_SEED", "0")))
    # Lab 1 (10.251.78.0/24): its own namespaces, so `make partitions` (lab 0) may run beside it.
    farm = LabFarm(tmp_path, workers=2, lab_index=1, env={"PSSFARM_JOB_RETENTION_S": str(RETENTION_S),
                                                          "PSSFARM_SCENE_GC_INTERVAL_S": "20"}).start()
    soak = Soak(farm, rng)
    try:
        for kind in KINDS:  # the undisturbed renders, one kind at a time
            job_id = soak.client.submit(DOOR_GAP, KINDS[kind])["id"]
            job = wait_for(lambda: (j := soak.client.job(job_id))["status"] == "done" and j, 300, f"undisturbed {kind}")
            soak.undisturbed[kind] = frames_of(soak.client, job)
        started = time.monotonic()
        next_sample = next_fault = started
        while time.monotonic() - started < length_s:
            soak.check_ended()
            while len(soak.following) < IN_FLIGHT:
                try:
                    soak.submit(rng.choice(sorted(KINDS)))
                except FarmError:
                    break  # away this moment: next round
            if time.monotonic() >= next_sample:
                soak.sample(started)
                next_sample += 15
            if time.monotonic() >= next_fault:
                soak.disturb()
                next_fault = time.monotonic() + rng.uniform(20, 60)
            time.sleep(1)
        wait_for(lambda: (soak.check_ended(), not soak.following)[1], 600, "the last jobs ending")
        soak.sample(started)
        # Retention: every job that ended is forgotten once RETENTION_S has passed, keys and all.
        ended_ids = [j["id"] for j in soak.client.jobs(limit=1000)]
        time.sleep(RETENTION_S)
        wait_for(lambda: not soak.client.jobs(limit=1000), 120, "the ended jobs forgotten")
        r = farm.redis()
        left = [k for job_id in ended_ids for k in r.scan_iter(match=f"{keys.job(job_id)}*")]
        assert not left, f"keys of forgotten jobs left in Redis: {left[:10]}"
        report = {"length_s": length_s, **soak.counts, "samples": soak.samples}
        (tmp_path / "soak.json").write_text(json.dumps(report, indent=1))
        print(f"soak of {length_s:.0f} s: {soak.counts}; {len(ended_ids)} jobs forgotten, no key left")
        for role in ["w1", "w2", "compositor", "api", "redis", "redis_used"]:
            first, last = grew(soak.samples, role)
            print(f"  {role:10s} largest RSS first third {first:7.1f} MB, last third {last:7.1f} MB")
            assert last <= 1.25 * first + 64, f"{role} grew from {first:.0f} to {last:.0f} MB"
        assert soak.counts["done"] >= 4 and soak.counts["kills"] + soak.counts["cuts"] >= 1, soak.counts
    finally:
        soak.client.close()
        farm.stop()

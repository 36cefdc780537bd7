"""Random partition trials across the lab's hosts (`make partitions`; tens of minutes).

Each trial submits the same two-frame job (same seed, so the same pixels), waits until a random
number of its tiles are done, cuts one random host off (a worker, the compositor, the API or
Redis itself) for a random 10-90 s, heals it, and requires the job to end done with exactly the
pixels of an undisturbed run and every tile counted once. ``PSSFARM_PARTITION_TRIALS`` (20)
trials drawn from ``PSSFARM_PARTITION_SEED`` (0); ``PSSFARM_PARTITION_MAX_S`` (90) bounds a cut.
"""

from __future__ import annotations

import os
import random
import time

import numpy as np
import pytest

from tests.multihost.farm_checks import counter, ended, frames_of, wait_for
from tests.multihost.lab_farm import LabFarm
from tests.multihost.netlab import unavailable
from tests.multihost.test_partitions import DOOR_GAP, SPEC

WHY_NOT = unavailable()
pytestmark = pytest.mark.skipif(WHY_NOT is not None, reason=f"partition trials skipped: {WHY_NOT}")

VICTIMS = ["w1", "w2", "comp", "api", "redis"]
TRIALS = int(os.environ.get("PSSFARM_PARTITION_TRIALS", "20"))
LONGEST_CUT_S = float(os.environ.get("PSSFARM_PARTITION_MAX_S", "90"))


# (pyproject's 600 s per test would end 20 trials of up to 90 s each halfway: a trial is its cut
# plus at most 300 s for its job to end, and the lab's start and the undisturbed run come first.)
@pytest.mark.timeout(TRIALS * (LONGEST_CUT_S + 300) + 600)
def test_random_partitions_leave_every_frame_done_with_identical_pixels(tmp_path):
    trials, longest_cut = TRIALS, LONGEST_CUT_S
    rng = random.Random(int(os.environ.get("PSSFARM_PARTITION_SEED", "0")))
    farm = LabFarm(tmp_path, workers=2).start()
    try:
        with farm.client(timeout=10.0) as client:
            undisturbed_job = ended(client, client.submit(DOOR_GAP, SPEC)["id"])
            undisturbed = frames_of(client, undisturbed_job)
            tiles_total = undisturbed_job["tiles_total"]
            took, cuts = [], []
            for trial in range(trials):
                victim, cut_s = rng.choice(VICTIMS), rng.uniform(10.0, longest_cut)
                cut_after = rng.randrange(0, tiles_total - 1)  # tiles done
                reclaimed_before = counter(farm, "tiles_reclaimed")
                started = time.monotonic()
                job = client.submit(DOOR_GAP, SPEC)
                at_cut = wait_for(lambda: (j := client.job(job["id"]))["tiles_done"] >= cut_after and j, 120,
                                  f"trial {trial}: {cut_after} tiles done")
                farm.lab.cut(victim)
                time.sleep(cut_s)
                farm.lab.heal(victim)
                done = ended(client, job["id"], timeout_s=300)
                for frame, (got, want) in enumerate(zip(frames_of(client, done), undisturbed), start=1):
                    assert got == want, f"trial {trial} ({victim} cut {cut_s:.0f} s): frame {frame} differs"
                took.append(time.monotonic() - started)
                cuts.append(cut_s)
                mid_job = at_cut["status"] in ("queued", "running")
                print(f"trial {trial:2d}: {victim:5s} cut {cut_s:4.1f} s at {at_cut['tiles_done']:2d} tiles done"
                      f"{'' if mid_job else ' (job already done)'}: done, identical pixels, "
                      f"{counter(farm, 'tiles_reclaimed') - reclaimed_before} tiles taken over, {took[-1]:.1f} s",
                      flush=True)
            print(f"{trials} trials, cuts of {min(cuts):.0f}-{max(cuts):.0f} s: every job done with identical "
                  f"pixels; {np.median(took):.1f} s median, {max(took):.1f} s longest", flush=True)
    finally:
        farm.stop()

"""What learning ahead buys a farm rendering an animation: frames per minute with and without it.

    .venv/bin/python benchmarks/experiments/learn_ahead.py [--scene scenes/door-gap/scene.xml] [--res 320x180] \\
        [--spp 32] [--frames 1-6] [--workers 2] [--rounds 2]

With the default preset every frame starts with its learning pass (the frame's world guide,
worker/engine/frame_guide.py), which one worker renders while the others wait for it. With
``PSSFARM_WORKER_LEARN_AHEAD`` on (the default) a waiting worker learns the next frame's guide
meanwhile (worker/farm/shared_frame_guide.py). Each round starts a fresh local farm per setting
(`pssfarm up --workers N --worker-threads 1`, its own redis-server: tests.conftest.start_up),
renders a one-frame warm-up job (kernels compiled, scene cached), then times the animation: the
job's ``finished_at - started_at`` (first claim to last EXR). Off and on alternate, so that a
machine whose speed drifts affects both alike. Prints each round's seconds and the ratio.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

from services.client import FarmClient  # noqa: E402
from tests.conftest import start_up  # noqa: E402


def animation_s(scene: Path, job_spec: dict, workers: int, learn_ahead: bool) -> tuple[float, int]:
    """(the job's own seconds, guides learnt ahead) of one animation on a fresh local farm."""
    with tempfile.TemporaryDirectory() as folder:
        farm = start_up(Path(folder), workers, PSSFARM_WORKER_LEARN_AHEAD="1" if learn_ahead else "0")
        try:
            with FarmClient(farm.url, farm.token, timeout=60) as client:
                while len(client.http.get("/workers").json()) < workers:
                    time.sleep(0.2)
                warm = client.submit(scene.parent, {**job_spec, "frames": "0", "seed": "warm-up"})
                assert client.wait(warm["id"])["status"] == "done"
                job = client.submit(scene.parent, {**job_spec, "seed": "timed"})
                final = client.wait(job["id"])
                assert final["status"] == "done", final
        finally:
            farm.stop()
        text = farm.log.read_text()
        ahead = text.count("guide ahead")
        if os.environ.get("LEARN_AHEAD_LOGS"):  # a folder: keep each farm's log there
            logs = Path(os.environ["LEARN_AHEAD_LOGS"])
            logs.mkdir(parents=True, exist_ok=True)
            (logs / f"{'on' if learn_ahead else 'off'}-{len(list(logs.iterdir()))}.log").write_text(text)
    return final["finished_at"] - final["started_at"], ahead


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default=str(REPO / "scenes/door-gap/scene.xml"))
    parser.add_argument("--res", default="320x180")
    parser.add_argument("--spp", type=int, default=32)
    parser.add_argument("--frames", default="1-6")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    scene = Path(args.scene).resolve()
    width, height = (int(v) for v in args.res.split("x"))
    # (A scene with a <default name="frame"> gets each frame's number: door-gap's door swings.)
    job_spec = {"frames": args.frames, "spp": args.spp, "resolution": [width, height]}
    seconds = {False: [], True: []}
    for round_index in range(args.rounds):
        for learn_ahead in (False, True):
            took, ahead = animation_s(scene, job_spec, args.workers, learn_ahead)
            seconds[learn_ahead].append(took)
            print(f"round {round_index}: learn ahead {'on ' if learn_ahead else 'off'} {took:7.2f} s "
                  f"({ahead} guides learnt ahead)", flush=True)
    off, on = statistics.median(seconds[False]), statistics.median(seconds[True])
    print(f"median: off {off:.2f} s, on {on:.2f} s: {off / on:.3f}x the frames per minute "
          f"(per round: {', '.join(f'{a / b:.3f}' for a, b in zip(seconds[False], seconds[True]))})")


if __name__ == "__main__":
    main()

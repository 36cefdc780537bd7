"""One frame on one and on two workers: how the frame's learning pass divides (issue #30).

    .venv/bin/python benchmarks/experiments/learning_scaling.py [--rounds 2] [--code DIR ...] [--out FILE]

For each code tree (``--code``: a checkout of pssfarm, default this one; several compare
versions in the same run), preset (the default, and ``farm``, which learns nothing per frame)
and number of one-thread workers (1, 2), a fresh ``pssfarm up`` renders a warm-up job, then
``--rounds`` times the same door-gap frame (320x180, 64 spp, frame 5, each round its own seed),
timed from the HTTP submit to the job's ``finished_at`` (same machine, same clock), a fresh farm each round; the best round is
reported. Every configuration runs once a round, so a slow spell of the machine lands on all. The
workers' logs give the learning pass's task times (``traced part ... in S s``, the guide merged,
the finish) and
the tiles' (``accepted in S s``), for the critical-path model in BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))  # noqa: E402 (the client of this tree, whichever code the farm runs)

from services.client import FarmClient  # noqa: E402
from benchmarks.experiments.farm_speed import start_farm  # noqa: E402

JOB = {"frames": "5", "spp": 64, "resolution": [320, 180]}
PRESETS = {"default": {}, "farm": {"preset": "farm"}}


def run_farm(code: Path, workers: int, guiding: dict, rounds: int, logs: Path) -> dict:
    """A fresh farm of ``code``: the warm-up, then ``rounds`` timed frames; times and log lines."""
    with tempfile.TemporaryDirectory() as data:
        log_path = logs / f"up-{code.name}-{workers}-{'-'.join(guiding.values()) or 'default'}.log"
        log_file = open(log_path, "w")
        up, url, token = start_farm(workers, 1, {"PSSFARM_DATA_DIR": data, "PYTHONPATH": str(code)}, cwd=code,
                                    stderr=log_file)
        try:
            scene = REPO / "scenes" / "door-gap"
            times, jobs = [], []
            with FarmClient(url, token, timeout=60) as client:
                spec = {**JOB, "guiding": guiding} if guiding else dict(JOB)
                warm = client.submit(scene, {**spec, "frames": str(spec["frames"]).split("-")[0], "seed": "warm-up"})
                assert client.wait(warm["id"])["status"] == "done"
                for index in range(rounds):
                    # (the job's end as the farm wrote it: the client polls every half second)
                    start = time.time()
                    job = client.submit(scene, {**spec, "seed": f"timed-{index}"})
                    final = client.wait(job["id"])
                    times.append(final["finished_at"] - start)
                    jobs.append(job["id"])
                    assert final["status"] == "done", final
        finally:
            up.send_signal(signal.SIGINT)
            up.wait(60)
            log_file.close()
        text = log_path.read_text()
        return {"seconds": times, "tasks": [task_times(text, job) for job in jobs]}


def task_times(log_text: str, job: str) -> dict:
    """One job's task times from the farm's log: learning parts, the learning pass's end, tiles."""
    part_times = [[int(it), int(index), float(v)] for index, it, v in re.findall(
        rf"job {job} frame \d+: traced part (\d+) of learning iteration (\d+) in ([\d.]+) s", log_text)]
    parts = [seconds for _, _, seconds in part_times]
    learnt = [float(v) for v in re.findall(rf"job {job} frame \d+: learnt the frame's world guide.*? in ([\d.]+) s",
                                           log_text)]
    # (Where the learning image is finished beside the tiles, the guide is ready when merged.)
    ready = [float(v) for v in re.findall(rf"job {job} frame \d+: merged the frame's world guide in ([\d.]+) s",
                                          log_text)]
    tiles = [float(v) for v in re.findall(rf"job {job} frame \d+ tile \d+: accepted in ([\d.]+) s", log_text)]
    return {"parts_s": sum(parts), "parts": len(parts), "part_times": part_times,
            "learning_s": learnt[0] if learnt else None,
            "guide_ready_s": min(ready) if ready else (learnt[0] if learnt else None),
            "tiles_s": sum(tiles), "tiles": len(tiles)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--code", action="append", default=None, help="a pssfarm checkout (repeatable)")
    parser.add_argument("--farm-preset-of", choices=("first", "all", "none"), default="first",
                        help="which code trees also run the farm preset")
    parser.add_argument("--frames", default=JOB["frames"], help="the job's frames, e.g. 1-12 for an animation")
    parser.add_argument("--spp", type=int, default=JOB["spp"])
    parser.add_argument("--workers", default="1,2", help="comma-separated numbers of one-thread workers")
    parser.add_argument("--presets", default="default,farm", help=f"comma-separated, of {', '.join(PRESETS)}")
    parser.add_argument("--out", default=str(REPO / "benchmarks/results/learning-scaling/learning_scaling.json"))
    args = parser.parse_args()
    JOB.update(frames=args.frames, spp=args.spp)
    worker_counts = [int(v) for v in args.workers.split(",")]
    presets = args.presets.split(",")
    codes = [Path(c).resolve() for c in (args.code or [str(REPO)])]
    configs = [(code, preset, workers) for index, code in enumerate(codes) for preset in presets
               if preset == "default" or args.farm_preset_of == "all" or (args.farm_preset_of == "first" and index == 0)
               for workers in worker_counts]
    results: dict = {}
    with tempfile.TemporaryDirectory() as logs_dir:
        for round_index in range(args.rounds):  # every configuration once a round: the machine's drift lands on all
            for code, preset, workers in configs:
                name = f"{code.name}/{preset}/{workers}"
                run = run_farm(code, workers, PRESETS[preset], 1, Path(logs_dir))
                entry = results.setdefault(name, {"seconds": [], "tasks": []})
                entry["seconds"] += run["seconds"]
                entry["tasks"] += run["tasks"]
                print(f"round {round_index}: {name:32s} {run['seconds'][0]:.2f} s {run['tasks'][0]}", flush=True)
    for name, entry in results.items():
        entry["best_s"] = min(entry["seconds"])
    for code, preset, workers in configs:
        if workers == 2 and f"{code.name}/{preset}/1" in results:
            one, two = results[f"{code.name}/{preset}/1"], results[f"{code.name}/{preset}/2"]
            print(f"{code.name}/{preset}: best {one['best_s']:.2f} s on one worker, {two['best_s']:.2f} s on two: "
                  f"{one['best_s'] / two['best_s']:.2f}x")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"job": JOB, "cpus": os.cpu_count(), "codes": [str(c) for c in codes],
                               "results": results}, indent=1))


if __name__ == "__main__":
    main()

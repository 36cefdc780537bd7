"""A model of one frame's critical path on N workers, from the task times a farm measured (issue #30).

    .venv/bin/python benchmarks/experiments/critical_path.py [benchmarks/results/learning-scaling/learning_scaling.json]

Reads ``learning_scaling.py``'s result (one door-gap frame, the default preset, best round on one
and on two one-thread workers, with the workers' task times from their logs) and models the
frame's time on N workers as its critical path::

    T(N) = F + S + sum over learning iterations i of ceil(P / N) p_i + ceil(K / N) r c(N)

- F: what no worker shares (the submit, the queue, the compositor): T(1) - L(1) - R(1), with L(1)
  the learning pass until its guide is merged (``guide_ready_s``: the learning image is finished
  in a thread beside the tiles, off the path; older logs: the pass's end) and R(1) the tiles'
  summed render time on one worker;
- S: the learning pass's serial share (each iteration's merge and build): L(1) - the parts' summed time;
- p_i: one part of iteration i, P parts an iteration (``learning_pass.part_rows``, counted in the
  log), an iteration waiting for its slowest worker: p_i = c0 + c1 s_i / P, with s_i the
  iteration's samples, c0 a part's fixed cost (its wavefronts' launches, its bytes, its trip
  through Redis) and c1 a sample's, fitted by least squares to every part's logged time (where
  the log has them; else the parts' summed time split by samples, c0 = 0);
- r: one tile (R(1) / K, K tiles), c(N) how much slower a tile renders when N workers share the
  machine (measured at 2 on this 2-core VM: the tiles' summed time on two workers over one's; 1
  on machines of their own).

T(1) is the measurement by construction; T(2) with the measured c(2) checks the model; T(16)
(c = 1: sixteen machines) is its prediction.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

from worker.engine.learning_pass import learn_spp, measured_schedule

REPO = Path(__file__).resolve().parents[2]


def best(entry: dict) -> tuple[float, dict]:
    index = min(range(len(entry["seconds"])), key=entry["seconds"].__getitem__)
    return entry["seconds"][index], entry["tasks"][index]


def model(one: dict, parts: int, schedule: list[int]):
    t1, tasks = best(one)
    learning = tasks.get("guide_ready_s") or tasks["learning_s"]
    parts_s, tiles_s, tiles = tasks["parts_s"], tasks["tiles_s"], tasks["tiles"]
    fixed, serial = t1 - learning - tiles_s, learning - parts_s
    c0, c1 = part_cost(tasks, parts, schedule)
    per_part = [c0 + c1 * spp / parts for spp in schedule]
    tile = tiles_s / tiles

    def predict(workers: int, slowdown: float = 1.0) -> float:
        return (fixed + serial + sum(math.ceil(parts / workers) * p for p in per_part)
                + math.ceil(tiles / workers) * tile * slowdown)

    return predict, {"F_s": fixed, "S_s": serial, "part_fixed_s": c0, "part_s_by_iteration": per_part, "tile_s": tile}


def part_cost(tasks: dict, parts: int, schedule: list[int]) -> tuple[float, float]:
    """(c0, c1): a part's fixed time, and its time per spp of its iteration over the P parts, by least
    squares over every logged part (module docstring); (0, summed time / spp) without them."""
    times = tasks.get("part_times")
    if not times:
        return 0.0, tasks["parts_s"] / sum(schedule)
    x = np.array([schedule[it] / parts for it, _, _ in times])
    y = np.array([seconds for _, _, seconds in times])
    c1, c0 = np.polyfit(x, y, 1)
    return max(float(c0), 0.0), float(c1)


def main() -> None:
    path = Path(sys.argv[1]) if len(sys.argv) > 1 else REPO / "benchmarks/results/learning-scaling/learning_scaling.json"
    doc = json.loads(path.read_text())
    schedule = measured_schedule(learn_spp(doc["job"]["spp"], 0.25))  # the default's world_learn_fraction
    out = {}
    for code in sorted({name.split("/")[0] for name in doc["results"]}):
        one, two = doc["results"].get(f"{code}/default/1"), doc["results"].get(f"{code}/default/2")
        if one is None or two is None or not best(one)[1]["parts"]:
            continue
        # (Each code's own parts an iteration, from its log: older code cut fewer.)
        parts = best(one)[1]["parts"] // len(schedule)
        predict, terms = model(one, parts, schedule)
        t1, t2 = best(one)[0], best(two)[0]
        slowdown = best(two)[1]["tiles_s"] / best(one)[1]["tiles_s"]
        rows = {"1": (t1, predict(1)), "2": (t2, predict(2, slowdown))}
        out[code] = {"terms": terms, "tile_slowdown_at_2": slowdown,
                     "measured_vs_model": {n: {"measured_s": m, "model_s": p} for n, (m, p) in rows.items()},
                     "predicted_s": {str(n): predict(n) for n in (4, 8, 16, 32)}}
        print(f"{code}: F {terms['F_s']:.2f} s, S {terms['S_s']:.2f} s, parts {parts} an iteration "
              f"(fixed {terms['part_fixed_s'] * 1000:.1f} ms a part) of "
              f"{', '.join(f'{p:.3f}' for p in terms['part_s_by_iteration'])} s, {best(one)[1]['tiles']} tiles of "
              f"{terms['tile_s']:.3f} s, tiles {slowdown:.2f}x slower on two workers here")
        for n, (m, p) in rows.items():
            print(f"  {n} worker(s): measured {m:.2f} s, model {p:.2f} s ({p / m - 1:+.0%})")
        for n in (4, 8, 16, 32):
            print(f"  {n} workers (machines of their own): {predict(n):.2f} s, {t1 / predict(n):.1f}x one worker")
    (path.parent / "critical_path.json").write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()

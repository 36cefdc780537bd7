"""Benchmark of the k-d forest (worker.engine.guiding.KDForest).

Measures sample + pdf + collect + update for 1M 4D records spread over 64
trees, on trees that already have structure (one warm-up iteration first).
Numba compile time (or the time to load the on-disk cache) is measured
separately on tiny inputs.

Run:  .venv/bin/python benchmarks/experiments/bench_kdforest.py [--records N] [--repeat R]
Target: total <= 0.12 s (15% of a 0.8 s iteration budget).
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

# Make the repository root importable when run as a script.


def target(u: np.ndarray) -> np.ndarray:
    """A peaked 4D integrand: two Gaussian bumps on a small constant."""
    c1 = np.array([0.3, 0.7, 0.5, 0.2])
    c2 = np.array([0.8, 0.2, 0.6, 0.9])
    d1 = ((u - c1) ** 2).sum(axis=1)
    d2 = ((u - c2) ** 2).sum(axis=1)
    return 0.05 + np.exp(-d1 / 0.02) + 0.5 * np.exp(-d2 / 0.005)


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--records", type=int, default=1_000_000)
    parser.add_argument("--trees", type=int, default=64)
    parser.add_argument("--dims", type=int, default=4)
    parser.add_argument("--repeat", type=int, default=5,
                        help="timed iterations; the best is reported")
    args = parser.parse_args()

    t0 = time.perf_counter()
    from worker.engine.guiding import KDForest  # noqa: E402  (timed import)
    t_import = time.perf_counter() - t0

    n, trees, dims = args.records, args.trees, args.dims
    rng = np.random.default_rng(12345)

    # Compile (or load from cache) every kernel on tiny inputs.
    t0 = time.perf_counter()
    tiny = KDForest(num_trees=2, dims=dims)
    uu = rng.random((8, dims))
    ii = np.array([0, 1] * 4)
    u2, _ = tiny.sample(ii, uu)
    tiny.pdf(ii, u2)
    tiny.collect(ii, u2, np.ones(8))
    tiny.update()
    t_compile = time.perf_counter() - t0

    forest = KDForest(num_trees=trees, dims=dims, max_depth=20,
                      split_threshold=64, max_nodes_per_tree=2**16)
    tree_ids = rng.integers(0, trees, n)

    def iteration():
        u = rng.random((n, dims))
        t = [time.perf_counter()]
        u2, pdf = forest.sample(tree_ids, u)
        t.append(time.perf_counter())
        p = forest.pdf(tree_ids, u2)
        t.append(time.perf_counter())
        values = target(u2.astype(np.float64)) / pdf  # not timed: the "render"
        t.append(time.perf_counter())
        forest.collect(tree_ids, u2, values)
        t.append(time.perf_counter())
        forest.update()
        t.append(time.perf_counter())
        assert np.array_equal(p, pdf)
        return {"sample": t[1] - t[0], "pdf": t[2] - t[1],
                "collect": t[4] - t[3], "update": t[5] - t[4]}

    iteration()  # warm-up: trees get real structure
    runs = [iteration() for _ in range(args.repeat)]
    best = {k: min(r[k] for r in runs) for k in runs[0]}
    median = {k: float(np.median([r[k] for r in runs])) for k in runs[0]}
    stats = [forest.stats(t) for t in range(trees)]

    print(f"machine: {os.cpu_count()} CPUs (nproc), {cpu_model()}")
    print(f"records={n} trees={trees} dims={dims} repeat={args.repeat}")
    print(f"import {t_import:.3f} s, numba compile/cache load {t_compile:.3f} s")
    print("sampling tree nodes per tree: "
          f"min {min(s['nodes'] for s in stats)}, "
          f"max {max(s['nodes'] for s in stats)}, "
          f"max depth {max(s['max_depth'] for s in stats)}")
    print(f"{'op':<8} {'best s':>8} {'median s':>9}")
    for k in best:
        print(f"{k:<8} {best[k]:8.4f} {median[k]:9.4f}")
    total_best = sum(best.values())
    total_median = sum(median.values())
    print(f"{'total':<8} {total_best:8.4f} {total_median:9.4f}   "
          f"(target <= 0.120 s: {'OK' if total_median <= 0.12 else 'MISSED'})")


if __name__ == "__main__":
    main()

"""The farm's speed: end-to-end overhead against a one-process render, and scaling with workers.

    .venv/bin/python benchmarks/experiments/farm_speed.py [--scene scenes/door-gap/scene.xml] [--res 320x180] [--spp 128]

For each configuration a real local farm (`pssfarm up`: its own redis-server, the API, a
compositor, N workers) is started, one warm-up job is rendered (kernels compiled, scene
cached), then the same frame is submitted with another seed and timed from the HTTP submit
to the job's end (frame assembled and written). The one-process time is the same frame
rendered by `FrameRenderer` over the same tiles, warm, with the same Dr.Jit thread count.
Writes benchmarks/results/farm-speed/farm_speed.json.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

from services.client import FarmClient  # noqa: E402
from services.render_spec import GuidingSpec, RenderSpec, split_tiles  # noqa: E402
from services.stack import free_port  # noqa: E402


def start_farm(workers: int, threads: int, env: dict, cwd: Path = REPO, stderr=subprocess.DEVNULL):
    """A fresh `pssfarm up` on a free loopback port (``env`` adds to this process's environment; no
    PSSFARM_REDIS_URL: it starts its own Redis): (the process, the API's URL, its token)."""
    port = free_port()
    env = {**os.environ, **env, "PSSFARM_API_PORT": str(port)}
    env.pop("PSSFARM_REDIS_URL", None)
    up = subprocess.Popen([str(REPO / ".venv/bin/pssfarm"), "up", "--workers", str(workers),
                           "--worker-threads", str(threads)], env=env, cwd=cwd,
                          stdout=subprocess.PIPE, stderr=stderr, text=True)
    while True:
        line = up.stdout.readline()
        if not line:
            raise RuntimeError("pssfarm up ended before printing its token")
        if line.strip().startswith("token:"):
            return up, f"http://127.0.0.1:{port}", line.split(":", 1)[1].strip()


def local_frame_s(scene: Path, spec: RenderSpec, threads: int) -> float:
    """Warm one-process frame time with ``threads`` Dr.Jit threads, in a fresh process."""
    code = f"""
import time
from services.render_spec import RenderSpec, split_tiles
from worker.engine.tile_runner import FrameRenderer
from compositor.assembly import assemble_frame
spec = RenderSpec.model_validate_json({spec.model_dump_json()!r})
r = FrameRenderer({str(scene)!r}, spec, threads={threads})
tiles = split_tiles(r.width, r.height, spec.tile_size)
[r.render_tile(t, ("warm", 1)) for t in tiles]
t0 = time.perf_counter()
assemble_frame(r.width, r.height, [r.render_tile(t, ("timed", 1)) for t in tiles])
print(time.perf_counter() - t0)
"""
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def farm_frame_s(scene: Path, job_spec: dict, workers: int, threads: int) -> float:
    """Submit-to-done time of one frame on a fresh local farm, after a warm-up job."""
    with tempfile.TemporaryDirectory() as data:
        up, url, token = start_farm(workers, threads, {"PSSFARM_DATA_DIR": data})
        try:
            with FarmClient(url, token) as client:
                warm = client.submit(scene.parent, {**job_spec, "seed": "warm-up"})
                assert client.wait(warm["id"])["status"] == "done"
                start = time.perf_counter()
                job = client.submit(scene.parent, {**job_spec, "seed": "timed"})
                final = client.wait(job["id"])
                elapsed = time.perf_counter() - start
                assert final["status"] == "done", final
                return elapsed
        finally:
            up.send_signal(signal.SIGINT)
            up.wait(60)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default=str(REPO / "scenes/door-gap/scene.xml"))
    parser.add_argument("--res", default="320x180")
    parser.add_argument("--spp", type=int, default=128)
    parser.add_argument("--out", default=str(REPO / "benchmarks/results/farm-speed"))
    args = parser.parse_args()
    scene = Path(args.scene).resolve()
    width, height = (int(v) for v in args.res.split("x"))
    spec = RenderSpec(spp=args.spp, resolution=(width, height), guiding=GuidingSpec.paper())  # as measured
    job_spec = {"frames": "12", "spp": args.spp, "resolution": [width, height]}
    tiles = len(split_tiles(width, height, spec.tile_size))

    rows = {}
    local_all = local_frame_s(scene, spec, 0)
    farm_all = farm_frame_s(scene, job_spec, workers=1, threads=0)
    rows["one worker, all cores"] = {"local_s": local_all, "farm_s": farm_all, "ratio": farm_all / local_all}
    local_one = local_frame_s(scene, spec, 1)
    farm_one = farm_frame_s(scene, job_spec, workers=1, threads=1)
    farm_two = farm_frame_s(scene, job_spec, workers=2, threads=1)
    rows["one worker, 1 thread"] = {"local_s": local_one, "farm_s": farm_one, "ratio": farm_one / local_one}
    rows["two workers, 1 thread each"] = {"farm_s": farm_two, "speedup_vs_one_worker": farm_one / farm_two}

    result = {"scene": str(scene), "resolution": [width, height], "spp": args.spp, "tiles": tiles,
              "cpus": os.cpu_count(), "rows": rows}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "farm_speed.json").write_text(json.dumps(result, indent=1))
    for name, row in rows.items():
        print(f"{name:28s} " + "  ".join(f"{k} {v:.3f}" for k, v in row.items()))


if __name__ == "__main__":
    main()

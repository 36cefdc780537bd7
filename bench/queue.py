"""``pssfarm bench queue``: how many tiles per second one Redis hands to N workers that render nothing.

Each simulated worker is a thread with its own Redis connection that runs the farm's real tile
protocol (``services.queue.TaskQueue``, the same Lua scripts a worker runs) with no render in
between::

    next_task -> claim -> heartbeat -> submit (a small result) ; and every heartbeat_s its state key

The workers are spread over ``processes`` processes (Python threads share one interpreter lock, so a
single process would measure Python, not Redis). A feeder in this process keeps the task stream
full by creating jobs of one large frame (16-px tiles), as submissions would.

Each N gets a fresh ``redis-server`` (append-only file on, as ``pssfarm up`` runs it). Measured
over a window after a warm-up, per N:

==================  ============================================================================
tiles_per_s         results accepted in the window / its length
claim_p50/p99_ms    time from asking for a task to owning it (next_task + claim)
cycle_p99_ms        a whole tile's protocol: next_task, claim, heartbeat, submit
redis_cpu_us        Redis's own CPU (user + system) per accepted tile: its ceiling on one core
                    is 1e6 / redis_cpu_us tiles per second, whatever the clients
client_cpu_us       the simulated workers' CPU per accepted tile (this machine's Python)
exactly_once        every accepted tile is in its frame's done set once, and the farm's counter
                    equals the clients' count of accepted submits
==================  ============================================================================
"""

from __future__ import annotations

import datetime as _dt
import multiprocessing as mp
import os
import queue as queue_module
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import redis

from services import keys
from services.jobs import JobRecord, JobStore, SceneRef, new_job_id
from services.queue import ClaimOutcome, SubmitOutcome, TaskQueue
from services.render_spec import RenderSpec
from services.stack import EmbeddedRedis

SCHEMA = "pssfarm.bench.queue/1"
#: One feeder job: a 2048x2048 frame in 16-px tiles (16384 tasks, one MULTI).
FRAME_SIZE, TILE_SIZE = (2048, 2048), 16
#: The feeder tops the stream up whenever fewer tasks than this wait.
LOW_WATER = 20_000


def feeder_record() -> JobRecord:
    job_id = new_job_id()
    return JobRecord(id=job_id, created_at=time.time(), frames=[1], spec=RenderSpec(spp=1, tile_size=TILE_SIZE),
                     sizes={1: FRAME_SIZE}, seed=job_id,
                     scene=SceneRef(sha256="0" * 64, kind="xml", entry="scene.xml", name="scene.xml"))


def _add_job(store: JobStore, queue: TaskQueue) -> str:
    record = feeder_record()
    store.create(record, queue)
    return record.id


def _simulated_worker(url: str, name: str, payload: bytes, window: tuple[float, float], stop_at: float,
                      heartbeat_s: float, out: list) -> None:
    """One worker's loop until ``stop_at`` (wall clock); appends (claim_s, cycle_s) for each
    tile accepted inside ``window`` and counts every accepted tile in out's first slot."""
    client = redis.Redis.from_url(url, decode_responses=True)
    queue = TaskQueue(client, idle_timeout_s=60.0)
    accepted, samples, published = 0, [], 0.0
    while time.time() < stop_at:
        now = time.time()
        if now - published >= heartbeat_s:  # what a worker's heartbeat loop writes besides the tile's beat
            client.set(keys.worker(name), '{"status": "rendering"}', ex=int(heartbeat_s * 4))
            published = now
        started = time.perf_counter()
        task = queue.next_task(name, block_ms=100)
        if task is None:
            continue
        outcome, token = queue.claim(task, name)
        claimed = time.perf_counter()
        if outcome != ClaimOutcome.ok:
            continue
        queue.heartbeat(task, token, name)
        if queue.submit(task, token, name, payload, 0.0) != SubmitOutcome.accepted:
            continue
        accepted += 1
        if window[0] <= time.time() <= window[1]:
            samples.append((claimed - started, time.perf_counter() - started))
    client.close()
    out.append((accepted, samples))


def _worker_process(url: str, names: list[str], payload: bytes, window: tuple[float, float], stop_at: float,
                    heartbeat_s: float, results) -> None:
    """Run ``names`` as threads; report (accepted, samples, cpu seconds in the window)."""
    out: list = []
    cpu: dict[str, float] = {}

    def clock(at: float, key: str) -> None:
        time.sleep(max(0.0, at - time.time()))
        times = os.times()
        cpu[key] = times.user + times.system

    clocks = [threading.Thread(target=clock, args=(at, key)) for at, key in zip(window, ("start", "end"))]
    threads = [threading.Thread(target=_simulated_worker, args=(url, n, payload, window, stop_at, heartbeat_s, out))
               for n in names]
    for t in clocks + threads:
        t.start()
    for t in clocks + threads:
        t.join()
    results.put((sum(a for a, _ in out), [s for _, samples in out for s in samples], cpu["end"] - cpu["start"]))


def _collect(results, children) -> list:
    """Every child's report; a child that died without one is an error, not a hang."""
    reports = []
    while len(reports) < len(children):
        try:
            reports.append(results.get(timeout=1.0))
        except queue_module.Empty:
            dead = [c for c in children if c.exitcode not in (None, 0)]
            if dead:
                raise RuntimeError(f"a simulated worker process exited with code {dead[0].exitcode}") from None
    return reports


def _by_command(commandstats: dict, tiles: int) -> dict[str, float]:
    """Redis's time per accepted tile in each command (``INFO commandstats``, reset at the window's start)."""
    spent = {name.removeprefix("cmdstat_"): float(stats["usec"]) / max(tiles, 1) for name, stats in commandstats.items()}
    return dict(sorted(spent.items(), key=lambda item: -item[1]))


def _redis_cpu(client: redis.Redis) -> float:
    info = client.info("cpu")
    return float(info["used_cpu_user"]) + float(info["used_cpu_sys"])


def _exactly_once(client: redis.Redis, jobs: list[str], accepted: int) -> dict:
    """Accepted submits against the farm's own books: done sets and the tiles_done counter."""
    in_done_sets = sum(client.scard(keys.frame_done(job, 1)) for job in jobs)
    counter = int(client.hget(keys.COUNTERS, "tiles_done") or 0)
    return {"accepted_by_clients": accepted, "in_done_sets": in_done_sets, "tiles_done_counter": counter,
            "ok": accepted == in_done_sets == counter}


def measure(workers: int, *, seconds: float, warmup_s: float, processes: int, result_bytes: int,
            heartbeat_s: float = 5.0, data_dir: Path | None = None) -> dict:
    """One N: a fresh Redis, ``workers`` simulated workers over ``processes`` processes."""
    processes = max(1, min(processes, workers))
    with tempfile.TemporaryDirectory(dir=data_dir) as folder:
        server = EmbeddedRedis(Path(folder))
        server.start()
        try:
            client = redis.Redis.from_url(server.url, decode_responses=True)
            queue, store = TaskQueue(client), JobStore(client)
            queue.ensure_groups()
            jobs = []
            stream = keys.task_stream("normal")
            while client.xlen(stream) < 2 * LOW_WATER:
                jobs.append(_add_job(store, queue))
            start = time.time() + 1.0 + 0.002 * workers  # time to start every thread
            window = (start + warmup_s, start + warmup_s + seconds)
            stop_at = window[1] + 0.5
            spawn = mp.get_context("spawn")  # (a fresh interpreter each: nothing of this process's state)
            results = spawn.Queue()
            names = [f"sim-{i}" for i in range(workers)]
            children = [spawn.Process(
                target=_worker_process, args=(server.url, names[p::processes], os.urandom(result_bytes), window,
                                              stop_at, heartbeat_s, results)) for p in range(processes)]
            for child in children:
                child.start()
            redis_cpu, lengths = {}, []
            while time.time() < stop_at:
                now = time.time()
                if "start" not in redis_cpu and now >= window[0]:
                    redis_cpu["start"] = _redis_cpu(client)
                    client.config_resetstat()
                if "end" not in redis_cpu and now >= window[1]:
                    redis_cpu["end"] = _redis_cpu(client)
                    commands = client.info("commandstats")
                length = client.xlen(stream)
                lengths.append(length)
                if length < LOW_WATER:
                    jobs.append(_add_job(store, queue))
                time.sleep(0.05)
            reports = _collect(results, children)
            for child in children:
                child.join(timeout=30)
            accepted = sum(r[0] for r in reports)
            samples = np.array([s for r in reports for s in r[1]]).reshape(-1, 2)
            in_window = len(samples)
            claim_ms, cycle_ms = samples[:, 0] * 1e3, samples[:, 1] * 1e3
            row = {
                "workers": workers, "processes": processes, "seconds": seconds,
                "tiles_in_window": in_window, "tiles_per_s": in_window / seconds,
                "claim_p50_ms": float(np.percentile(claim_ms, 50)) if in_window else None,
                "claim_p99_ms": float(np.percentile(claim_ms, 99)) if in_window else None,
                "cycle_p50_ms": float(np.percentile(cycle_ms, 50)) if in_window else None,
                "cycle_p99_ms": float(np.percentile(cycle_ms, 99)) if in_window else None,
                "redis_cpu_us": (redis_cpu["end"] - redis_cpu["start"]) / max(in_window, 1) * 1e6,
                "client_cpu_us": sum(r[2] for r in reports) / max(in_window, 1) * 1e6,
                "stream_min_waiting": int(min(lengths)) if lengths else None,
                "redis_memory_mb": float(client.info("memory")["used_memory"]) / 2**20,
                "redis_version": client.info("server")["redis_version"],
                "exactly_once": _exactly_once(client, jobs, accepted),
                "redis_us_per_tile_by_command": _by_command(commands, in_window),
            }
            row["redis_ceiling_tiles_per_s"] = 1e6 / row["redis_cpu_us"] if row["redis_cpu_us"] > 0 else None
            client.close()
            return row
        finally:
            server.stop()


def run_queue(workers: list[int], *, seconds: float = 15.0, warmup_s: float = 2.0, processes: int | None = None,
              result_bytes: int = 256, progress=None) -> dict:
    """The benchmark over each N of ``workers``: a dict of the schema ``pssfarm.bench.queue/1``."""
    if not workers or min(workers) < 1:
        raise ValueError("give at least one worker count of 1 or more, e.g. 10,100,1000")
    if seconds <= 0:
        raise ValueError(f"{seconds}: the measured window needs a positive number of seconds")
    task = progress.add_task("queue", total=len(workers)) if progress is not None else None
    rows = []
    for n in workers:
        # Python threads share a lock: more processes for more workers (at 1000 workers on the 2-core
        # VM, 2 / 4 / 8 processes gave 916 / 1181 / 1396 tiles per second).
        spread = processes or min(16, max(2, n // 125))
        rows.append(measure(n, seconds=seconds, warmup_s=warmup_s, processes=spread, result_bytes=result_bytes))
        if progress is not None:
            progress.advance(task)
    return {"schema": SCHEMA, "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "machine": {"host": os.uname().nodename, "cpus": os.cpu_count()},
            "protocol": {"tile_size": TILE_SIZE, "frame": list(FRAME_SIZE), "result_bytes": result_bytes,
                         "warmup_s": warmup_s, "seconds": seconds},
            "rows": rows}

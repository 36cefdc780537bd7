"""``/metrics``: Prometheus text format, read from Redis at scrape time (so any API replica tells the same)."""

from __future__ import annotations

from fastapi import APIRouter, Depends, Request, Response
from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, HistogramMetricFamily

from api.deps import FarmDep, require_token
from services import keys
from services.farm import Farm, live_workers
from services.jobs import LANES, JobStatus
from services.queue import TILE_SECONDS_LABELS

router = APIRouter(tags=["metrics"], dependencies=[Depends(require_token)])

#: Job statuses are counted over the newest jobs only, to keep a scrape cheap.
JOBS_COUNTED = 1000

# Farm-wide counters kept in the pssfarm:counters hash (incremented by the queue's Lua scripts).
COUNTERS = {
    "tiles_done": "Tiles whose result was accepted",
    "tile_errors": "Tile attempts that raised an error",
    "tiles_reclaimed": "Tiles taken over from a worker that went silent",
    "tiles_failed": "Tiles that ran out of attempts (and failed their job)",
    "frames_done": "Frames composited",
    "jobs_done": "Jobs finished",
    "tile_seconds": "Seconds spent rendering accepted tiles, summed over workers",
}


class FarmCollector:
    def __init__(self, farm: Farm):
        self.farm = farm

    def collect(self):
        r = self.farm.redis
        counters = r.hgetall(keys.COUNTERS)
        for name, doc in COUNTERS.items():
            yield CounterMetricFamily(f"pssfarm_{name}", doc, value=float(counters.get(name, 0)))
        # Accepted tiles' render seconds as a histogram (cumulative buckets, as Prometheus wants them).
        buckets, running = [], 0
        for bound in TILE_SECONDS_LABELS:
            running += int(counters.get(f"tile_seconds_le:{bound}", 0))
            buckets.append((bound, running))
        yield HistogramMetricFamily("pssfarm_tile_duration_seconds", "Render seconds of accepted tiles",
                                    buckets=buckets, sum_value=float(counters.get("tile_seconds", 0)))

        ids = r.zrevrange(keys.JOB_INDEX, 0, JOBS_COUNTED - 1)
        with r.pipeline(transaction=False) as pipe:
            for job_id in ids:
                pipe.hget(keys.job(job_id), "status")
            statuses = pipe.execute()
        jobs = GaugeMetricFamily("pssfarm_jobs", f"Jobs by status (the newest {JOBS_COUNTED})", labels=["status"])
        for status in JobStatus:
            jobs.add_metric([status.value], sum(1 for s in statuses if s == status.value))
        yield jobs

        waiting = GaugeMetricFamily("pssfarm_tasks_waiting", "Tile tasks not yet delivered", labels=["lane"])
        pending = GaugeMetricFamily("pssfarm_tasks_pending", "Tile tasks delivered, not yet acknowledged",
                                    labels=["lane"])
        pools = ["", *sorted(r.smembers(keys.POOLS))]  # a lane's own stream and its pools' (worker tags)
        for lane in LANES:
            lag = held = 0.0
            for pool in pools:
                stream = keys.task_stream(lane, pool)
                groups = {g["name"]: g for g in r.xinfo_groups(stream)} if r.exists(stream) else {}
                group = groups.get(keys.WORKER_GROUP, {})
                lag += float(group.get("lag") or 0)
                held += float(group.get("pending") or 0)
            waiting.add_metric([lane], lag)
            pending.add_metric([lane], held)
        yield waiting
        yield pending

        workers = GaugeMetricFamily("pssfarm_workers", "Live workers by status", labels=["status"])
        alive = live_workers(r)
        for status in ("idle", "rendering", "stopping"):
            workers.add_metric([status], sum(1 for w in alive if w.get("status") == status))
        yield workers
        # Each live worker's samples per second over the tiles it rendered (its heartbeat says).
        rate = GaugeMetricFamily("pssfarm_worker_samples_per_second",
                                 "Samples per second of each live worker, over its accepted tiles", labels=["worker"])
        for w in alive:
            if w.get("render_seconds"):
                rate.add_metric([w["name"]], float(w.get("samples_done", 0)) / float(w["render_seconds"]))
        yield rate


@router.get("/metrics", response_class=Response)
def metrics(farm: FarmDep, request: Request) -> Response:
    """The farm's metrics in Prometheus' text format (jobs by status, tasks waiting per lane, tiles
    done, failed and taken over, tile render times, workers): scrape it with the bearer token."""
    registry = getattr(request.app.state, "metrics_registry", None)
    if registry is None:
        registry = request.app.state.metrics_registry = CollectorRegistry(auto_describe=False)
        registry.register(FarmCollector(farm))
    return Response(generate_latest(registry), media_type=CONTENT_TYPE_LATEST)

"""Wiring: the Redis connections of one pssfarm process and the stores built on them.

Two clients share one URL: a text one (``decode_responses=True``) for jobs and
the queue, and a binary one for scene blobs and tile results.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import redis

from services import keys
from services.jobs import JobStore
from services.queue import TaskQueue
from services.scene_store import SceneStore
from services.settings import Settings
from services.users import UserStore


class NoRedisConfigured(RuntimeError):
    pass


def connect(url: str, binary: bool = False) -> redis.Redis:
    return redis.Redis.from_url(url, decode_responses=not binary, health_check_interval=30,
                                socket_keepalive=True)


def job_dir(data_dir: str | Path, job_id: str) -> Path:
    """Where a job's frames go: ``<data_dir>/jobs/<job id>/``."""
    return Path(data_dir) / "jobs" / job_id


def scene_cache_dir(data_dir: str | Path) -> Path:
    """Where a worker unpacks scenes it fetched: ``<data_dir>/cache/scenes/<sha256>/``."""
    return Path(data_dir) / "cache" / "scenes"


@dataclass
class Farm:
    settings: Settings
    redis: redis.Redis        # text
    redis_bin: redis.Redis    # bytes
    jobs: JobStore
    queue: TaskQueue
    scenes: SceneStore
    users: UserStore

    @classmethod
    def from_settings(cls, settings: Settings) -> "Farm":
        if not settings.redis_url:
            raise NoRedisConfigured(
                "PSSFARM_REDIS_URL is not set: point it at a Redis server (e.g. redis://127.0.0.1:6379/0), "
                "or run `pssfarm up`, which starts one")
        text, binary = connect(settings.redis_url), connect(settings.redis_url, binary=True)
        queue = TaskQueue(text, settings.task_idle_timeout_s, settings.max_attempts, tags=settings.tag_set())
        return cls(settings, text, binary, JobStore(text), queue,
                   SceneStore(binary, scene_cache_dir(settings.data_dir), cache_bytes=settings.scene_cache_bytes,
                              grace_s=settings.scene_grace_s), UserStore(text))

    def close(self) -> None:
        self.redis.close()
        self.redis_bin.close()


def live_workers(client: redis.Redis) -> list[dict]:
    """The published states of the workers whose heartbeat is recent (``FarmWorker._publish``);
    names whose state expired are dropped from the index. ``client``: a text client."""
    names = sorted(client.smembers(keys.WORKER_INDEX))
    if not names:
        return []
    states = client.mget([keys.worker(n) for n in names])
    dead = [n for n, s in zip(names, states) if s is None]
    if dead:
        client.srem(keys.WORKER_INDEX, *dead)
    return [json.loads(s) for s in states if s is not None]

"""One typed settings object, read from the environment (``PSSFARM_*``).

Nothing is read at import time: call :func:`get_settings` where a process starts
(the CLI commands, the API factory) and pass the object down.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

Variant = Literal["llvm_ad_rgb", "cuda_ad_rgb", "scalar_rgb"]


class Settings(BaseSettings):
    """Every knob of a pssfarm process. Environment variable = ``PSSFARM_`` + field name."""

    model_config = SettingsConfigDict(env_prefix="PSSFARM_", extra="ignore")

    # Where the queue lives. Unset: `pssfarm up` starts an embedded redis-server.
    redis_url: str | None = None
    # The API binds to loopback unless told otherwise.
    api_host: str = "127.0.0.1"
    api_port: int = Field(8000, ge=1, le=65535)
    # Bearer token for the API. Unset: `pssfarm up` generates one and prints it.
    api_token: str | None = None
    # Job outputs (EXR, previews, stats) and the scene blob store.
    data_dir: Path = Path("data")
    # Mitsuba variant the workers render with.
    variant: Variant = "llvm_ad_rgb"
    # Dr.Jit worker threads per worker process (0 = Dr.Jit's default: all cores).
    worker_threads: int = Field(0, ge=0)
    # Workers lower their CPU priority by this much (nice) when they start: rendering is batch
    # work, and on a machine it shares with the API, Redis and the compositor those must answer
    # promptly (RELIABILITY.md: the API's p99 under load). 0 leaves it as it is.
    worker_nice: int = Field(10, ge=0, le=19)
    # A worker that waits for the frame guide another worker is learning learns the next
    # frame's guide meanwhile (worker/shared_frame_guide.py). Off only to measure what it buys.
    worker_learn_ahead: bool = True
    # A queued task whose worker sent no heartbeat for this long is handed to another worker.
    task_idle_timeout_s: float = Field(60.0, gt=0)
    # A tile that fails this many times fails its frame and job.
    max_attempts: int = Field(3, ge=1)
    # Submissions (POST /jobs) the API reads at once (each upload may hold up to 256 MiB while
    # it is checked); more wait for a slot, unread, up to upload_wait_s, then are answered 503
    # with Retry-After.
    max_concurrent_uploads: int = Field(4, ge=1)
    upload_wait_s: float = Field(5.0, ge=0, le=60)
    # GET /jobs/{id} answers this old at most are shared by the polls of the same job and page
    # (api/status_cache.py: 200 concurrent polls of a job compute one answer); 0 computes each.
    api_status_cache_s: float = Field(0.25, ge=0, le=10)
    # A machine's cache of unpacked scenes (workers) is held under this many bytes.
    scene_cache_bytes: int = Field(8 << 30, ge=0)
    # Scenes no queued or running job uses are deleted from Redis this long after their last
    # submission (the compositor sweeps every scene_gc_interval_s).
    scene_grace_s: float = Field(3600.0, ge=0)
    scene_gc_interval_s: float = Field(300.0, gt=0)
    # The farm processes' log lines: text, or one JSON object per line (services/logs.py).
    log_format: Literal["text", "json"] = "text"

    @field_validator("redis_url")
    @classmethod
    def _redis_url_scheme(cls, value: str | None) -> str | None:
        if value is not None and not value.startswith(("redis://", "rediss://", "unix://")):
            raise ValueError(
                f"PSSFARM_REDIS_URL={value!r} is not a Redis URL; use e.g. redis://127.0.0.1:6379/0"
            )
        return value


def redact_url(url: str) -> str:
    """``url`` with its password (if any) replaced by ``***``, for banners and logs."""
    from urllib.parse import urlsplit, urlunsplit

    parts = urlsplit(url)
    if parts.password is None:
        return url
    user = parts.username or ""
    host = parts.hostname or ""
    netloc = f"{user}:***@{host}" + (f":{parts.port}" if parts.port else "")
    return urlunsplit(parts._replace(netloc=netloc))


def get_settings(**overrides) -> Settings:
    """Read the settings from the environment now; keyword arguments win over it."""
    return Settings(**overrides)

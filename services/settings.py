"""One typed settings object, read from the environment (``PSSFARM_*``).

Nothing is read at import time: call :func:`get_settings` where a process starts
(the CLI commands, the API factory) and pass the object down.
"""

from __future__ import annotations

import re

from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

Variant = Literal["llvm_ad_rgb", "cuda_ad_rgb", "scalar_rgb"]


#: What a worker tag (and a job's ``requires``) may be.
TAG = re.compile(r"[a-z0-9][a-z0-9_-]{0,31}")


class Settings(BaseSettings):
    """Every knob of a pssfarm process. Environment variable = ``PSSFARM_`` + field name."""

    model_config = SettingsConfigDict(env_prefix="PSSFARM_", extra="ignore")

    redis_url: str | None = Field(None, description=(
        "Redis URL; unset, `pssfarm up` starts an embedded redis-server. A password and TLS: "
        "`rediss://:PASSWORD@HOST:PORT/0?ssl_ca_certs=/path/ca.crt` (banners show the password as `***`)"))
    api_host: str = Field("127.0.0.1", description="where the API listens (loopback unless told otherwise)")
    api_port: int = Field(8000, ge=1, le=65535, description="the API's port")
    api_token: str | None = Field(None, description="bearer token for the API; unset, `pssfarm up` generates one "
                                                    "and prints it")
    data_dir: Path = Field(Path("data"), description="job outputs (EXR, previews, stats) and the scene store")
    variant: Variant = Field("llvm_ad_rgb", description="Mitsuba variant the workers render with (`cuda_ad_rgb` "
                                                        "on an NVIDIA GPU)")
    worker_threads: int = Field(0, ge=0, description="Dr.Jit and tree-kernel (numba) threads per worker (0: all "
                                                     "cores)")
    # (Rendering is batch work: on a machine it shares with the API, Redis and the compositor,
    # those must answer promptly; RELIABILITY.md, the API's p99 under load.)
    worker_tags: str = Field("", description=(
        "the worker's tags, comma-separated (e.g. `gpu,highmem`): it also takes the tiles of jobs that "
        "require them (a `cuda_ad_rgb` worker is `gpu` by itself)"))
    worker_blocklist_after: int = Field(3, ge=0, description=(
        "a worker whose tiles of one job fail this many times in a row stops taking that job's tiles "
        "(shown in the job's blocklist); 0 never"))
    worker_nice: int = Field(10, ge=0, le=19, description="how far a worker lowers its CPU priority (nice) when "
                                                          "it starts; 0 leaves it")
    worker_learn_ahead: bool = Field(True, description=(
        "a worker waiting for the frame guide another worker learns learns the job's next frame's "
        "guide meanwhile (worker/farm/shared_frame_guide.py); off only to measure what it buys"))
    task_idle_timeout_s: float = Field(60.0, gt=0, description="a task whose worker sent no heartbeat for this "
                                                               "long is handed to another worker")
    max_attempts: int = Field(3, ge=1, description="a tile that fails this many times fails its frame and job")
    max_concurrent_uploads: int = Field(4, ge=1, description=(
        "submissions (POST /jobs) read at once (each may hold up to 256 MiB while it is checked); "
        "one more waits for a slot, unread, up to upload_wait_s, then gets 503 with Retry-After"))
    upload_wait_s: float = Field(5.0, ge=0, le=60, description="how long a submission waits for an upload slot")
    min_free_disk_mb: float = Field(100.0, ge=0, description=(
        "the API refuses new jobs (507) while the data folder has less free space than this: their "
        "frames could not be written (a frame that meets a full disk waits, its tiles kept in Redis)"))
    api_status_cache_s: float = Field(0.25, ge=0, le=10, description=(
        "GET /jobs/{id} answers at most this old are shared by the polls of the same job and page "
        "(api/status_cache.py; a cancel shows at once); 0 computes every answer"))
    scene_cache_bytes: int = Field(8 << 30, ge=0, description="a worker machine's cache of unpacked scenes is "
                                                              "held under this many bytes")
    scene_grace_s: float = Field(3600.0, ge=0, description="scenes no queued or running job uses are deleted "
                                                           "from Redis this long after their last submission")
    scene_gc_interval_s: float = Field(300.0, gt=0, description="how often the compositor sweeps unused scenes "
                                                                  "and forgets ended jobs")
    notify_secret: str | None = Field(None, description=(
        "the key the compositors sign job notifications with (HMAC-SHA256, services/notify.py); a job may "
        "ask for notify only where it is set; `pssfarm up` makes one and prints it"))
    notify_retry_s: float = Field(300.0, gt=0, description="how long a notification that fails is tried again")
    job_retention_s: float = Field(7 * 86400.0, ge=0, description=(
        "a job that ended this long ago is forgotten: its Redis keys are deleted (its files stay in the data "
        "folder); 0 keeps every job"))
    log_format: Literal["text", "json"] = Field("text", description=(
        "the farm processes' log lines: text, or one JSON object per line (`time`, `level`, `logger`, "
        "`message`, and `job`, `frame`, `tile` on a tile's lines; services/logs.py)"))

    @field_validator("worker_tags")
    @classmethod
    def _tags(cls, value: str) -> str:
        tags = [t.strip() for t in value.split(",") if t.strip()]
        bad = [t for t in tags if not TAG.fullmatch(t)]
        if bad:
            raise ValueError(f"worker tags {bad} are not tags: use lower-case letters, digits, - and _, "
                             "comma-separated without spaces, e.g. gpu,highmem")
        return ",".join(tags)

    def tag_set(self) -> frozenset[str]:
        """The worker's tags: ``worker_tags``, and ``gpu`` on a CUDA variant."""
        tags = {t for t in self.worker_tags.split(",") if t}
        return frozenset(tags | ({"gpu"} if self.variant.startswith("cuda") else set()))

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


def settings_table() -> str:
    """The Markdown table of every setting (docs/settings.md is this, checked by the tests)."""
    rows = ["| variable | default | meaning |", "|---|---|---|"]
    for name, field in Settings.model_fields.items():
        default = field.default
        shown = "unset" if default is None else f"`{default}`"
        rows.append(f"| `PSSFARM_{name.upper()}` | {shown} | {field.description} |")
    return "\n".join(rows) + "\n"


def settings_page() -> str:
    """docs/settings.md: the settings table with its heading (``python -m services.settings``)."""
    return ("# Settings\n\nEvery setting comes from the environment (`PSSFARM_` + the name); nothing is "
            "read at import time. Generated from `services/settings.py` by `python -m services.settings "
            "> docs/settings.md` (the tests check it is current).\n\n" + settings_table()
            + "\n`DRJIT_LIBLLVM_PATH`: the libLLVM >= 19 Dr.Jit loads (the Makefile and the worker find "
              "Debian's).\n")


if __name__ == "__main__":
    print(settings_page(), end="")

"""Outages that pass: Redis unreachable or full, a full disk.

Work that meets one is kept and done again once it has passed, never failed: a worker waits and
submits its tile later, the compositor leaves the frame's entry pending (its tiles stay in Redis)
and writes it later, the API answers 503 (Redis) or 507 (its data folder) and stores nothing.
"""

from __future__ import annotations

import errno
import logging
import os
from typing import Callable

import redis

#: Redis unreachable (restarting, partitioned) or at its ``maxmemory`` (``noeviction``: writes refused).
REDIS_OUTAGES = (redis.ConnectionError, redis.TimeoutError, redis.exceptions.OutOfMemoryError)


def redis_outage(exc: BaseException) -> str:
    """What the outage is, for a log line or an HTTP answer."""
    if isinstance(exc, redis.exceptions.OutOfMemoryError):
        return "the farm's Redis is full (its maxmemory is reached: it refuses writes)"
    return f"the farm's Redis is unreachable ({exc})"


def unless_redis_full(make_streams: Callable[[], object], log: logging.Logger) -> None:
    """Make a process's streams as it starts (``make_streams``); with Redis full and them not
    made yet, say so and start all the same rather than not at all. They are made once there is
    room: by the first submit (JobStore.create makes its job's streams) or by a worker or
    compositor that meets NOGROUP."""
    try:
        make_streams()
    except redis.exceptions.OutOfMemoryError as exc:
        log.warning("%s; its streams are made once there is room", redis_outage(exc))


#: The errors of a write that found no space.
FULL = (errno.ENOSPC, errno.EDQUOT)


def disk_full(exc: BaseException) -> bool:
    """A write that failed for want of space (or of quota): an OSError with that errno, or
    OpenEXR's RuntimeError, which carries only the C library's text ("... No space left on device.")."""
    if isinstance(exc, OSError) and exc.errno is not None:
        return exc.errno in FULL
    return any(os.strerror(code) in str(exc) for code in FULL)

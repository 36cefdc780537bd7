"""``/healthz``: the one route without authentication, for load balancers and compose healthchecks."""

from __future__ import annotations

import redis
from fastapi import APIRouter, HTTPException, status
from fastapi.concurrency import run_in_threadpool

from api.deps import FarmDep

#: What a client is told to wait (Retry-After, seconds) while the farm's Redis is unreachable.
REDIS_RETRY_AFTER_S = 5

router = APIRouter(tags=["health"])


@router.get("/healthz")
async def healthz(farm: FarmDep) -> dict:
    """200 when the API can reach Redis, else 503."""
    try:
        await run_in_threadpool(farm.redis.ping)  # (synchronous Redis: off the event loop)
    except redis.RedisError as exc:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, f"Redis unreachable: {exc}",
                            headers={"Retry-After": str(REDIS_RETRY_AFTER_S)}) from None
    return {"status": "ok"}

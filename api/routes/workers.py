"""``/workers``: the workers whose heartbeat is recent."""

from __future__ import annotations

import json

from fastapi import APIRouter, Depends

from api.deps import FarmDep, require_token
from api.schemas import WorkerPublic
from services import keys

router = APIRouter(prefix="/workers", tags=["workers"], dependencies=[Depends(require_token)])


@router.get("", response_model=list[WorkerPublic])
def list_workers(farm: FarmDep) -> list[WorkerPublic]:
    """Live workers (a worker's entry expires a few heartbeats after it went silent)."""
    return [WorkerPublic(**state) for state in live_workers(farm.redis)]


def live_workers(client) -> list[dict]:
    names = sorted(client.smembers(keys.WORKER_INDEX))
    if not names:
        return []
    states = client.mget([keys.worker(n) for n in names])
    dead = [n for n, s in zip(names, states) if s is None]
    if dead:
        client.srem(keys.WORKER_INDEX, *dead)
    return [json.loads(s) for s in states if s is not None]

"""``/workers``: the workers whose heartbeat is recent."""

from __future__ import annotations

from fastapi import APIRouter, Depends

from api.deps import FarmDep, require_token
from api.schemas import WorkerPublic
from services.farm import live_workers

router = APIRouter(prefix="/workers", tags=["workers"], dependencies=[Depends(require_token)])


@router.get("", response_model=list[WorkerPublic])
def list_workers(farm: FarmDep) -> list[WorkerPublic]:
    """Live workers (a worker's entry expires a few heartbeats after it went silent)."""
    return [WorkerPublic(**state) for state in live_workers(farm.redis)]

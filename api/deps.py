"""Dependencies of the routes, as ``Annotated`` aliases (the FastAPI full-stack template's way)."""

from __future__ import annotations

import secrets
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.concurrency import run_in_threadpool
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from services.farm import Farm
from services.jobs import JobNotFound, JobState
from services.settings import Settings


# Dependencies that do no I/O are ``async def``: FastAPI runs a plain ``def`` dependency in its
# thread pool, a hop per dependency per request (under 200 concurrent polls the hops, not Redis,
# were most of a status request's time; RELIABILITY.md).
async def get_farm(request: Request) -> Farm:
    return request.app.state.farm


async def get_settings_dep(request: Request) -> Settings:
    return request.app.state.farm.settings


FarmDep = Annotated[Farm, Depends(get_farm)]
SettingsDep = Annotated[Settings, Depends(get_settings_dep)]

_bearer = HTTPBearer(auto_error=False, description="the farm's API token (PSSFARM_API_TOKEN)")


async def require_token(settings: SettingsDep,
                  credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]) -> None:
    """Every route but /healthz needs ``Authorization: Bearer <PSSFARM_API_TOKEN>``."""
    expected = (settings.api_token or "").encode()
    given = credentials.credentials.encode() if credentials is not None else b""
    if not expected or not secrets.compare_digest(given, expected):
        raise HTTPException(status.HTTP_401_UNAUTHORIZED,
                            "Missing or wrong bearer token: send the header 'Authorization: Bearer <token>' "
                            "with the farm's PSSFARM_API_TOKEN",
                            headers={"WWW-Authenticate": "Bearer"})


async def get_job(job_id: str, farm: FarmDep) -> JobState:
    try:
        # (Redis, synchronous: in the thread pool, the request's one hop there.)
        return await run_in_threadpool(farm.jobs.get, job_id)
    except JobNotFound:
        raise HTTPException(status.HTTP_404_NOT_FOUND,
                            f"no job {job_id!r} on this farm (GET /jobs, or `pssfarm jobs`, lists them)") from None


JobDep = Annotated[JobState, Depends(get_job)]

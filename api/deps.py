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
from services.users import ADMIN, Role, User


# Dependencies that do no I/O are ``async def``: FastAPI runs a plain ``def`` dependency in its
# thread pool, a hop per dependency per request (under 200 concurrent polls the hops, not Redis,
# were most of a status request's time; RELIABILITY.md).
async def get_farm(request: Request) -> Farm:
    return request.app.state.farm


async def get_settings_dep(request: Request) -> Settings:
    return request.app.state.farm.settings


FarmDep = Annotated[Farm, Depends(get_farm)]
SettingsDep = Annotated[Settings, Depends(get_settings_dep)]

_bearer = HTTPBearer(auto_error=False, description="the farm's API token (PSSFARM_API_TOKEN, the admin's) or a "
                                                  "user's (`pssfarm users add`)")
#: The methods a ``view`` token may use.
READING = ("GET", "HEAD")


async def current_user(request: Request, farm: FarmDep,
                       credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]) -> User:
    """Every route but /healthz needs ``Authorization: Bearer <token>``: PSSFARM_API_TOKEN (the
    admin) or a user's token (services/users.py). A ``view`` token may only read."""
    given = credentials.credentials if credentials is not None else ""
    expected = farm.settings.api_token or ""
    if expected and secrets.compare_digest(given.encode(), expected.encode()):
        user = ADMIN
    else:
        user = await run_in_threadpool(farm.users.by_token, given) if given else None
    if user is None:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED,
                            "Missing, wrong or revoked bearer token: send the header 'Authorization: Bearer "
                            "<token>' with the farm's PSSFARM_API_TOKEN or a user's token (`pssfarm users add`)",
                            headers={"WWW-Authenticate": "Bearer"})
    if user.role == Role.view and request.method not in READING:
        raise HTTPException(status.HTTP_403_FORBIDDEN, f"user {user.name} has the role view: it may read, not "
                                                       f"{request.method} {request.url.path}")
    request.state.user = user
    return user


UserDep = Annotated[User, Depends(current_user)]
require_token = current_user  # (the routers' dependency: every route needs a user)


async def require_admin(user: UserDep) -> User:
    if user.role != Role.admin:
        raise HTTPException(status.HTTP_403_FORBIDDEN, f"user {user.name} has the role {user.role.value}; "
                                                       "only an admin manages users")
    return user


async def get_job(job_id: str, farm: FarmDep, user: UserDep) -> JobState:
    """The job, if it exists and the user may see it (a ``submit`` user sees only its own: another's
    is "no job", as if it did not exist)."""
    try:
        # (Redis, synchronous: in the thread pool, the request's one hop there.)
        job = await run_in_threadpool(farm.jobs.get, job_id)
    except JobNotFound:
        job = None
    if job is None or not user.sees(job.record.owner):
        raise HTTPException(status.HTTP_404_NOT_FOUND,
                            f"no job {job_id!r} on this farm (GET /jobs, or `pssfarm jobs`, lists them)") from None
    return job


JobDep = Annotated[JobState, Depends(get_job)]

"""``/users``: the farm's users and their tokens (admin only; services/users.py)."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Depends, HTTPException, status
from pydantic import BaseModel, ConfigDict, Field

from api.deps import FarmDep, require_admin
from services.users import NAME, Role

router = APIRouter(prefix="/users", tags=["users"], dependencies=[Depends(require_admin)])


class UserCreate(BaseModel):
    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"name": "alice", "role": "submit", "max_running_jobs": 4}]})

    name: str = Field(pattern=f"^{NAME.pattern}$", description="lower-case letters, digits, . _ -",
                      examples=["alice"])
    role: Literal["admin", "submit", "view"] = Field(description="admin: everything; submit: its own jobs; "
                                                                 "view: reads everything, changes nothing",
                                                     examples=["submit"])
    max_running_jobs: Annotated[int | None, Field(ge=1, description="at most this many of its jobs rendering "
                                  "at once: one more is accepted and held (queued, none of its tiles queued) until one "
                                  "ends, so one user cannot fill a lane ahead of the others", examples=[4])] = None


class UserPublic(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [
        {"name": "alice", "role": "submit", "created_at": 1798110000.0, "max_running_jobs": 4}]})

    name: str = Field(description="the user's name", examples=["alice"])
    role: str = Field(description="admin, submit or view", examples=["submit"])
    created_at: float = Field(description="when it was made (Unix time)", examples=[1798110000.0])
    max_running_jobs: int | None = Field(None, description="its cap on jobs rendering at once (none: no cap)",
                                         examples=[4])


class UserCreated(UserPublic):
    model_config = ConfigDict(json_schema_extra={"examples": [
        {"name": "alice", "role": "submit", "created_at": 1798110000.0, "max_running_jobs": 4,
         "token": "Zk3v9QmR2xT8bLwN5cYpH1sJ7dFgA0eU4iOqKzXtW6E"}]})

    token: str = Field(description="its bearer token: shown this once (the farm keeps only its SHA-256)",
                       examples=["Zk3v9QmR2xT8bLwN5cYpH1sJ7dFgA0eU4iOqKzXtW6E"])


@router.post("", status_code=status.HTTP_201_CREATED, response_model=UserCreated)
def create_user(user: UserCreate, farm: FarmDep) -> UserCreated:
    """Make a user with a role; answers with its token, once."""
    try:
        token = farm.users.add(user.name, Role(user.role), user.max_running_jobs)
    except ValueError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None
    return UserCreated(**farm.users.get(user.name), token=token)


@router.get("", response_model=list[UserPublic])
def list_users(farm: FarmDep) -> list[UserPublic]:
    """Every user (never a token)."""
    return [UserPublic(**u) for u in farm.users.list()]


@router.delete("/{name}", response_model=UserPublic)
def revoke_user(name: str, farm: FarmDep) -> UserPublic:
    """Delete the user and its token: the token is refused from the next request on. Its jobs stay."""
    found = farm.users.get(name)
    if found is None or not farm.users.revoke(name):
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no user {name!r} (GET /users lists them)")
    return UserPublic(**found)

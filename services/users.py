"""The farm's users: per-user API tokens with a role, kept hashed in Redis.

Roles: ``admin`` (everything, and the users themselves), ``submit`` (submits jobs; lists, watches,
cancels and resubmits only its own), ``view`` (reads everything, changes nothing).
``PSSFARM_API_TOKEN`` stays the admin's token (the user ``admin``).

A token is 32 random bytes (URL-safe base64) shown once when it is made; Redis keeps only its
SHA-256 (``pssfarm:token:<sha256>`` -> the user's name), so a copy of Redis gives no token
away. Revoking a user deletes its token's key: the token is refused from the next request on.
"""

from __future__ import annotations

import hashlib
import json
import re
import secrets
import time
from dataclasses import dataclass
from enum import Enum

import redis

from services import keys

#: What a user's name may be.
NAME = re.compile(r"[a-z0-9][a-z0-9._-]{0,63}")


class Role(str, Enum):
    admin = "admin"
    submit = "submit"
    view = "view"


@dataclass(frozen=True)
class User:
    name: str
    role: Role
    max_running_jobs: int | None = None  # at most this many of its jobs rendering at once (more are held)

    def sees(self, owner: str) -> bool:
        """Whether the user may see (and, with the role for it, act on) a job of ``owner``."""
        return self.role != Role.submit or owner == self.name


#: Who holds PSSFARM_API_TOKEN.
ADMIN = User("admin", Role.admin)


def token_hash(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


class UserStore:
    """Users in Redis (a text client): ``pssfarm:users`` (name -> JSON) and the tokens' hashes."""

    def __init__(self, client: redis.Redis):
        self.r = client

    def add(self, name: str, role: Role, max_running_jobs: int | None = None) -> str:
        """Make a user; its token, shown this once. ValueError for a bad or taken name."""
        if not NAME.fullmatch(name) or name == ADMIN.name:
            raise ValueError(f"{name!r} is not a user name: lower-case letters, digits, '.', '_' and '-', "
                             "at most 64, not 'admin'")
        token = secrets.token_urlsafe(32)
        record = {"role": Role(role).value, "token_sha256": token_hash(token), "created_at": time.time(),
                  "max_running_jobs": max_running_jobs}
        if not self.r.hsetnx(keys.USERS, name, json.dumps(record)):
            raise ValueError(f"there is a user {name!r} already: revoke it first, or pick another name")
        self.r.set(keys.user_token(record["token_sha256"]), name)
        return token

    def list(self) -> list[dict]:
        """Every user (no token, no hash), by name."""
        return [_shown(name, raw) for name, raw in sorted(self.r.hgetall(keys.USERS).items())]

    def get(self, name: str) -> dict | None:
        """One user as :meth:`list` shows it, or None."""
        raw = self.r.hget(keys.USERS, name)
        return _shown(name, raw) if raw is not None else None

    def revoke(self, name: str) -> bool:
        """Delete the user and its token; False if there was no such user."""
        raw = self.r.hget(keys.USERS, name)
        if raw is None:
            return False
        with self.r.pipeline(transaction=True) as pipe:
            pipe.delete(keys.user_token(json.loads(raw)["token_sha256"]))
            pipe.hdel(keys.USERS, name)
            pipe.execute()
        return True

    def by_token(self, token: str) -> User | None:
        """The user whose token this is, or None (unknown, or revoked)."""
        name = self.r.get(keys.user_token(token_hash(token)))
        raw = self.r.hget(keys.USERS, name) if name is not None else None
        if raw is None:
            return None
        record = json.loads(raw)
        return User(name, Role(record["role"]), record.get("max_running_jobs"))


def _shown(name: str, raw: str) -> dict:
    """A user's stored JSON as it may be shown: no token, no hash."""
    record = json.loads(raw)
    return {"name": name, "role": record["role"], "created_at": record["created_at"],
            "max_running_jobs": record.get("max_running_jobs")}

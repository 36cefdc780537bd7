"""``GET /jobs/{id}``: one answer per job and page, shared by the polls that arrive together.

A status poll costs the API about a millisecond of CPU (the job's Redis hash, the response
model, its JSON), so 200 clients polling one job at once waited for each other: p99 620-1120 ms
on the 2-core VM with two workers rendering (RELIABILITY.md, "Load"). Here the first poll of a
job computes the answer (its encoded JSON); the polls that come while it is being computed, and
those within ``ttl_s`` after, get the same bytes.

What a poller sees: a status at most ``ttl_s`` old (0.25 s by default, against the one or two
seconds between a client's polls), and at once what this API process itself changed (a cancel
drops the job's answers). An error (a job that does not exist) is given to the polls waiting
for it and not kept. One event loop serves every request, so no lock is needed.
"""

from __future__ import annotations

import asyncio
import time
from typing import Awaitable, Callable, Hashable

#: Answers kept before the expired ones are swept (one per job and page polled in the last ttl).
SWEEP_ABOVE = 512


class StatusCache:
    """Encoded answers by key (``(job id, frames_offset, frames_limit)``), each ``ttl_s`` long."""

    def __init__(self, ttl_s: float):
        self.ttl_s = ttl_s
        self._answers: dict[Hashable, tuple[float, bytes]] = {}  # key -> (expires, body)
        self._pending: dict[Hashable, asyncio.Future] = {}       # key -> the answer being computed
        self.computed = 0  # answers computed (for tests and metrics)

    async def get(self, key: Hashable, compute: Callable[[], Awaitable[bytes]]) -> bytes:
        """The answer for ``key``: a fresh one kept, the one being computed, or ``compute()``'s."""
        if self.ttl_s <= 0:
            self.computed += 1
            return await compute()
        kept = self._answers.get(key)
        if kept is not None and kept[0] > time.monotonic():
            return kept[1]
        pending = self._pending.get(key)
        if pending is not None:
            # (shield: one poller that disconnects must not cancel the others' answer)
            return await asyncio.shield(pending)
        future = asyncio.get_running_loop().create_future()
        self._pending[key] = future
        try:
            body = await compute()
        except BaseException as exc:
            future.set_exception(exc)
            future.exception()  # retrieved: no "never retrieved" warning when nobody waited
            raise
        finally:
            current = self._pending.get(key) is future  # (False: invalidate dropped it meanwhile)
            if current:
                del self._pending[key]
        self.computed += 1
        future.set_result(body)
        if current:
            self._keep(key, body)
        return body

    def invalidate(self, job_id: str) -> None:
        """Forget the job's answers: this process changed it (a cancel), and its next poll must
        see the change. An answer being computed is given to its waiters but not kept."""
        for store in (self._answers, self._pending):
            for key in [k for k in store if k[0] == job_id]:
                del store[key]

    def _keep(self, key: Hashable, body: bytes) -> None:
        now = time.monotonic()
        if len(self._answers) >= SWEEP_ABOVE:
            for old in [k for k, (expires, _) in self._answers.items() if expires <= now]:
                del self._answers[old]
        self._answers[key] = (now + self.ttl_s, body)

"""Limits on submissions that hold while the request arrives, not after it was read.

Starlette reads a multipart body whole (into a spooled file) before the route sees it, so a
route can refuse a 10 GB upload only after 10 GB arrived. This ASGI middleware, in front of
``POST /jobs``:

* refuses a body whose ``Content-Length`` exceeds the limit with 413 before reading a byte;
* counts the bytes of a body without one (chunked) as they arrive and answers 413 as soon as
  they exceed it (the rest is never parsed or stored);
* bounds the submissions read at once (``Settings.max_concurrent_uploads``): one more waits
  for a slot, its body unread (the socket's buffers hold what its client sent), up to
  ``wait_s`` (``Settings.upload_wait_s``), then is answered 503 with ``Retry-After``. Twenty
  small submissions at once used to be four accepted and sixteen told to retry
  (RELIABILITY.md, "Load"); a burst now queues, and only a backlog that would not clear in
  ``wait_s`` is refused. Nothing of a refused submission is stored, and nothing already
  accepted is touched.
"""

from __future__ import annotations

import asyncio
import json

from services.scene_store import MAX_UPLOAD_BYTES

#: The multipart body may exceed the scene's own limit by the spec and the form's boundaries.
FORM_OVERHEAD_BYTES = 1 << 20
MAX_BODY_BYTES = MAX_UPLOAD_BYTES + FORM_OVERHEAD_BYTES
RETRY_AFTER_S = 2


class BodyTooLarge(Exception):
    pass


async def _respond(send, status: int, detail: str, headers: dict[str, str] | None = None) -> None:
    body = json.dumps({"detail": detail}).encode()
    raw = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]
    raw += [(k.lower().encode(), v.encode()) for k, v in (headers or {}).items()]
    await send({"type": "http.response.start", "status": status, "headers": raw})
    await send({"type": "http.response.body", "body": body})


class UploadLimits:
    """ASGI middleware: see the module docstring."""

    def __init__(self, app, max_concurrent: int, max_body_bytes: int = MAX_BODY_BYTES, path: str = "/jobs",
                 wait_s: float = 0.0):
        self.app, self.max_concurrent, self.max_body_bytes, self.path = app, max_concurrent, max_body_bytes, path
        self.wait_s = wait_s
        self.in_flight = 0  # one event loop: no lock needed
        self._freed: asyncio.Condition | None = None  # notified when a submission is through

    async def _slot(self) -> bool:
        """Whether a submission may be read now or within ``wait_s``."""
        if self.in_flight < self.max_concurrent:
            return True
        if self.wait_s <= 0:
            return False
        if self._freed is None:
            self._freed = asyncio.Condition()  # (made in the event loop that serves the requests)
        try:
            async with self._freed:
                await asyncio.wait_for(self._freed.wait_for(lambda: self.in_flight < self.max_concurrent),
                                       self.wait_s)
            return True
        except TimeoutError:
            return False

    async def _release(self) -> None:
        self.in_flight -= 1
        if self._freed is not None:
            async with self._freed:
                self._freed.notify_all()

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or scope["method"] != "POST" or scope["path"].rstrip("/") != self.path:
            return await self.app(scope, receive, send)
        limit_mib = self.max_body_bytes >> 20
        too_large = (f"the submission is larger than {limit_mib} MiB (scene uploads: at most "
                     f"{MAX_UPLOAD_BYTES >> 20} MiB); compress textures or decimate meshes")
        length = dict(scope["headers"]).get(b"content-length")
        if length is not None and length.isdigit() and int(length) > self.max_body_bytes:
            return await _respond(send, 413, too_large)
        if not await self._slot():
            return await _respond(send, 503, f"{self.in_flight} submissions are being read and more wait; "
                                             f"retry in {RETRY_AFTER_S} s", {"Retry-After": str(RETRY_AFTER_S)})
        received = 0
        over = answered = False

        async def counted_receive():
            nonlocal received, over
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_body_bytes:
                    over = True
                    raise BodyTooLarge()  # the app stops reading (FastAPI answers 400: replaced below)
            return message

        async def guarded_send(message):
            nonlocal answered
            if over:  # whatever the app answers to a body cut short, the client gets the 413
                if not answered:
                    answered = True
                    await _respond(send, 413, too_large)
                return
            await send(message)

        self.in_flight += 1
        try:
            await self.app(scope, counted_receive, guarded_send)
        except BodyTooLarge:
            pass
        finally:
            await self._release()
        if over and not answered:
            await _respond(send, 413, too_large)

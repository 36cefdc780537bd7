"""Job notifications: a signed POST to the job's ``notify.url`` when it ends (and per frame, if asked).

A job's spec may name ``notify: {"url": "https://...", "events": ["done", "failed", "cancelled"]}``
(``frame_done`` too, optionally). The compositors' :class:`Notifier` finds what happened (it reads
the jobs of ``pssfarm:jobs:notify`` every half second; nothing else of the farm has to call it)
and delivers each event once:

- the body is JSON: ``{"event", "job", "status", "frame" (frame_done), "error", "time", "delivery"}``;
- ``X-Pssfarm-Timestamp`` is the sending time (Unix seconds) and ``X-Pssfarm-Signature`` is
  ``sha256=`` + hex HMAC-SHA256 of the farm's secret (``PSSFARM_NOTIFY_SECRET``) over
  ``"<timestamp>.<body>"``: a receiver recomputes it (:func:`verify`) and refuses a stale
  timestamp, so a replayed or forged body is refused; ``X-Pssfarm-Delivery`` is the delivery's id
  (the same on every retry: a receiver may see one twice and can tell);
- a delivery is retried after 1, 2, 4 ... s (at most 60 s apart) for ``notify_retry_s`` (300 s),
  and its outcome (delivered, or failed with the last error) is kept in the job's status.

Each delivery is a field of ``pssfarm:job:<id>:notify`` (JSON); a compositor takes it with a lease
(``owner_until``), so with several compositors each event is sent by one, and one that dies
mid-delivery leaves it to another once the lease lapses.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import logging
import threading
import time
import uuid

import httpx
import redis

from services import keys

log = logging.getLogger("pssfarm.notify")

EVENTS = ("done", "failed", "cancelled", "frame_done")
DEFAULT_EVENTS = ("done", "failed", "cancelled")
#: How long a notifier holds a delivery it is sending (renewed at each attempt).
LEASE_S = 30.0
#: The longest wait between two attempts of one delivery.
MAX_BACKOFF_S = 60.0
#: A receiver refuses signatures older (or newer) than this (``verify``'s default).
TOLERANCE_S = 300.0


def sign(secret: str, timestamp: str, body: bytes) -> str:
    """``sha256=<hex>``: HMAC-SHA256 of ``secret`` over ``"<timestamp>.<body>"``."""
    digest = hmac.new(secret.encode(), timestamp.encode() + b"." + body, hashlib.sha256).hexdigest()
    return f"sha256={digest}"


def verify(secret: str, timestamp: str, signature: str, body: bytes, now: float | None = None,
           tolerance_s: float = TOLERANCE_S) -> bool:
    """What a receiver checks: the signature is the farm's over this timestamp and body, and the
    timestamp is recent (a replay of an old delivery is refused)."""
    try:
        age = abs((time.time() if now is None else now) - float(timestamp))
    except ValueError:
        return False
    return age <= tolerance_s and hmac.compare_digest(sign(secret, timestamp, body), signature)


def due_events(state: dict, notify: dict) -> list[tuple[str, int | None]]:
    """The (event, frame) pairs that have happened to a job (``JobStore.get``'s state as a dict)."""
    events = set(notify.get("events") or DEFAULT_EVENTS)
    due: list[tuple[str, int | None]] = []
    if "frame_done" in events:
        due += [("frame_done", f["frame"]) for f in state["frames"] if f["status"] == "done"]
    if state["status"] in events and state["status"] in ("done", "failed", "cancelled"):
        due.append((state["status"], None))
    return due


def field_name(event: str, frame: int | None) -> str:
    return event if frame is None else f"{event}:{frame}"


class Notifier:
    """Finds the events of the jobs that asked for notifications and delivers them (see the module)."""

    def __init__(self, jobs, secret: str | None, retry_s: float = 300.0, name: str = "notifier"):
        """``jobs``: the farm's ``services.jobs.JobStore`` (its text client is used too)."""
        self.jobs, self.r, self.secret, self.retry_s, self.name = jobs, jobs.r, secret, retry_s, name
        self.http = httpx.Client(timeout=10.0, follow_redirects=False)

    def run(self, stop: threading.Event, every_s: float = 0.5) -> None:
        while not stop.is_set():
            try:
                self.step()
            except redis.RedisError as exc:  # an outage: the deliveries wait in Redis
                log.warning("notifications wait: %s", exc)
                stop.wait(2.0)
            stop.wait(every_s)

    def step(self, now: float | None = None) -> int:
        """Record the events that happened, send the deliveries that are due; how many were sent."""
        sent = 0
        for job_id in self.r.smembers(keys.NOTIFY_JOBS):
            sent += self._job(job_id, time.time() if now is None else now)
        return sent

    def _job(self, job_id: str, now: float) -> int:
        try:
            state = self.jobs.get(job_id)
        except LookupError:  # (JobNotFound) forgotten meanwhile
            self.r.srem(keys.NOTIFY_JOBS, job_id)
            return 0
        notify = state.record.notify or {}
        for event, frame in due_events(state.model_dump(mode="json"), notify):
            delivery = {"event": event, "frame": frame, "url": notify["url"], "id": uuid.uuid4().hex,
                        "status": "pending", "attempts": 0, "next_at": now, "owner": "", "owner_until": 0,
                        "created_at": now, "error": state.error if event == "failed" else None}
            self.r.hsetnx(keys.job_notifications(job_id), field_name(event, frame), json.dumps(delivery))
        sent, pending = 0, 0
        for field, raw in self.r.hgetall(keys.job_notifications(job_id)).items():
            delivery = json.loads(raw)
            if delivery["status"] != "pending":
                continue
            pending += 1
            if delivery["next_at"] <= now and self._lease(job_id, field, delivery, now):
                sent += 1
                self._attempt(job_id, state.status.value, field, delivery)
        if pending == 0 and not state.status.active:
            self.r.srem(keys.NOTIFY_JOBS, job_id)  # every event of an ended job is settled
        return sent

    def _lease(self, job_id: str, field: str, delivery: dict, now: float) -> bool:
        """Take the delivery for LEASE_S, unless another notifier holds it (WATCH on the hash)."""
        with self.r.pipeline(transaction=True) as pipe:
            pipe.watch(keys.job_notifications(job_id))
            current = json.loads(pipe.hget(keys.job_notifications(job_id), field) or "null")
            if current != delivery or (delivery["owner"] not in ("", self.name) and delivery["owner_until"] > now):
                return False
            delivery.update(owner=self.name, owner_until=now + LEASE_S)
            pipe.multi()
            pipe.hset(keys.job_notifications(job_id), field, json.dumps(delivery))
            try:
                pipe.execute()
            except redis.WatchError:
                return False
        return True

    def _attempt(self, job_id: str, status: str, field: str, delivery: dict) -> None:
        """One POST; the delivery's outcome (delivered, retry later, failed for good) back into Redis."""
        body = json.dumps({"event": delivery["event"], "job": job_id, "status": status, "frame": delivery["frame"],
                           "error": delivery["error"], "time": delivery["created_at"],
                           "delivery": delivery["id"]}).encode()
        timestamp = f"{time.time():.3f}"
        headers = {"Content-Type": "application/json", "User-Agent": "pssfarm-notify",
                   "X-Pssfarm-Timestamp": timestamp, "X-Pssfarm-Delivery": delivery["id"],
                   "X-Pssfarm-Signature": sign(self.secret or "", timestamp, body)}
        delivery["attempts"] += 1
        try:
            response = self.http.post(delivery["url"], content=body, headers=headers)
            error = None if 200 <= response.status_code < 300 else f"HTTP {response.status_code}"
        except httpx.HTTPError as exc:
            error = f"{type(exc).__name__}: {exc or 'no answer'}"
        now = time.time()
        if error is None:
            delivery.update(status="delivered", delivered_at=now, last_error=None)
            log.info("job %s: %s delivered to %s (attempt %d)", job_id, field, delivery["url"], delivery["attempts"])
        else:
            wait = min(2.0 ** (delivery["attempts"] - 1), MAX_BACKOFF_S)
            gave_up = now + wait > delivery["created_at"] + self.retry_s
            delivery.update(status="failed" if gave_up else "pending", last_error=error, next_at=now + wait)
            log.warning("job %s: %s to %s: %s (attempt %d%s)", job_id, field, delivery["url"], error,
                        delivery["attempts"], "; given up" if gave_up else f"; again in {wait:.0f} s")
        delivery.update(owner="", owner_until=0)
        self.r.hset(keys.job_notifications(job_id), field, json.dumps(delivery))

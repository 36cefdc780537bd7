"""Job notifications (services/notify.py): the signature, and deliveries to a real HTTP receiver on
loopback (one that fails twice first), with two notifiers racing for the same events."""

from __future__ import annotations

import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

from services import keys
from services.notify import Notifier, sign, verify
from tests.services.farm_helpers import make_record

SECRET = "s3cret"


def test_the_signature_is_hmac_sha256_over_timestamp_and_body_and_a_forged_or_stale_one_fails():
    body = b'{"a":1}'
    # Known answer: printf '%s' '1700000000.000.{"a":1}' | openssl dgst -sha256 -hmac s3cret
    expected = "sha256=70e9409201ad8598800cfde07c79c5e1ad720b1e7287199622d048933ec86cce"
    assert sign(SECRET, "1700000000.000", body) == expected
    assert verify(SECRET, "1700000000.000", expected, body, now=1700000100)
    assert not verify("another", "1700000000.000", expected, body, now=1700000100)  # the wrong secret
    assert not verify(SECRET, "1700000000.000", expected, b'{"a":2}', now=1700000100)  # a changed body
    assert not verify(SECRET, "1700000000.000", expected, body, now=1700000000 + 301)  # replayed later
    assert not verify(SECRET, "yesterday", expected, body)


class Receiver:
    """A real HTTP server on loopback recording each POST; answers 500 to the first ``fail_first``."""

    def __init__(self, fail_first: int = 0):
        self.requests: list[dict] = []
        self.fail_first = fail_first
        receiver = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self):  # noqa: N802 - http.server's name
                body = self.rfile.read(int(self.headers["Content-Length"]))
                receiver.requests.append({"headers": dict(self.headers), "body": body})
                self.send_response(500 if len(receiver.requests) <= receiver.fail_first else 204)
                self.end_headers()

            def log_message(self, *args):
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/hook"
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def verified(self, secret: str) -> list[dict]:
        """The bodies whose signature holds."""
        return [json.loads(r["body"]) for r in self.requests
                if verify(secret, r["headers"]["X-Pssfarm-Timestamp"], r["headers"]["X-Pssfarm-Signature"], r["body"])]

    def close(self):
        self.server.shutdown()


@pytest.fixture
def receiver():
    made = []

    def make(fail_first: int = 0) -> Receiver:
        made.append(Receiver(fail_first))
        return made[-1]

    yield make
    for r in made:
        r.close()


def test_a_failed_job_is_notified_once_by_two_racing_notifiers_after_the_receiver_failed_twice(farm, receiver):
    hook = receiver(fail_first=2)
    record = make_record().model_copy(update={"notify": {"url": hook.url, "events": ["done", "failed"]}})
    farm.jobs.create(record, farm.queue)
    assert farm.redis.sismember(keys.NOTIFY_JOBS, record.id)
    first, second = (Notifier(farm.jobs, SECRET, retry_s=60, name=n) for n in ("c1", "c2"))
    assert first.step() == 0 and second.step() == 0  # nothing happened yet
    farm.jobs.fail(record.id, "frame 1: the scene does not load")
    for _ in range(3):  # three rounds, each past the last attempt's backoff
        threads = [threading.Thread(target=n.step, kwargs={"now": time.time() + 100}) for n in (first, second)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        for field, raw in farm.redis.hgetall(keys.job_notifications(record.id)).items():
            delivery = json.loads(raw)
            delivery["next_at"] = 0  # (as if the backoff had passed)
            farm.redis.hset(keys.job_notifications(record.id), field, json.dumps(delivery))
    assert len(hook.requests) == 3  # two refused, one accepted: never two at once
    bodies = hook.verified(SECRET)
    assert len(bodies) == 3 and {b["delivery"] for b in bodies} == {bodies[0]["delivery"]}  # one id, retried
    assert bodies[0]["event"] == "failed" and bodies[0]["error"] == "frame 1: the scene does not load"
    [shown] = farm.jobs.get(record.id).notifications
    assert shown["status"] == "delivered" and shown["attempts"] == 3 and shown["event"] == "failed"
    first.step()
    assert not farm.redis.sismember(keys.NOTIFY_JOBS, record.id)  # settled: no longer watched
    assert len(hook.requests) == 3


def test_a_receiver_that_never_answers_is_given_up_on_with_its_last_error(farm, receiver):
    hook = receiver(fail_first=99)
    record = make_record().model_copy(update={"notify": {"url": hook.url, "events": ["cancelled"]}})
    farm.jobs.create(record, farm.queue)
    farm.jobs.cancel(record.id)
    notifier = Notifier(farm.jobs, SECRET, retry_s=0.5, name="c1")
    notifier.step()
    [shown] = farm.jobs.get(record.id).notifications
    assert shown["status"] == "failed" and shown["last_error"] == "HTTP 500" and shown["attempts"] == 1

"""Submissions refused while they arrive (api/upload_limits.py): an announced body over the limit
before a byte of it is read, a chunked one as soon as it passes the limit, and submissions
beyond the concurrent bound with 503 + Retry-After. Real HTTP against uvicorn servers."""

from __future__ import annotations

import asyncio
import socket
import threading
import time

import httpx
import pytest
import uvicorn
from fastapi import FastAPI, Request

from api.upload_limits import UploadLimits
from tests.api.test_jobs_api import SPEC, TOKEN, api, submit  # noqa: F401 (api: the fixture)
from tests.conftest import free_port


def http_reply(sock) -> str:
    """A whole HTTP/1.1 response read off ``sock`` (headers, then content-length bytes)."""
    data = b""
    while b"\r\n\r\n" not in data:
        data += sock.recv(4096)
    head, _, body = data.partition(b"\r\n\r\n")
    length = next(int(line.split(b":")[1]) for line in head.split(b"\r\n") if line.lower().startswith(b"content-length"))
    while len(body) < length:
        body += sock.recv(4096)
    return (head + b"\r\n\r\n" + body).decode()


class Server:
    """uvicorn serving ``app`` on a free loopback port, in a thread."""

    def __init__(self, app):
        self.port = free_port()
        self.server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=self.port, log_level="warning"))
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def __enter__(self):
        self.thread.start()
        deadline = time.monotonic() + 10
        while not self.server.started and time.monotonic() < deadline:
            time.sleep(0.02)
        return f"http://127.0.0.1:{self.port}"

    def __exit__(self, *exc):
        self.server.should_exit = True
        self.thread.join(10)


def limited_app(max_body: int, max_concurrent: int = 4, gate: threading.Event | None = None, wait_s: float = 0.0):
    app = FastAPI()
    app.state.read = 0

    @app.post("/jobs")
    async def jobs(request: Request):
        form = await request.form()           # reads the whole multipart body, as the real route does
        app.state.read += 1
        while gate is not None and not gate.is_set():
            await asyncio.sleep(0.01)
        return {"fields": sorted(form.keys())}

    app.add_middleware(UploadLimits, max_concurrent=max_concurrent, max_body_bytes=max_body, wait_s=wait_s)
    return app


def test_a_body_over_the_limit_is_refused_as_it_arrives():
    app = limited_app(max_body=64 << 10)
    with Server(app) as url:
        small = httpx.post(f"{url}/jobs", files={"scene": ("s.xml", b"<scene/>")})
        assert small.status_code == 200 and small.json() == {"fields": ["scene"]}

        # Chunked (no Content-Length): cut off once 64 KiB passed, long before the 8 MiB it offers
        # (what the client still sends is dropped, never parsed or stored).
        sent = 0

        def chunks():  # one file part of 8 MiB, streamed
            nonlocal sent
            yield b'--b\r\nContent-Disposition: form-data; name="scene"; filename="s.xml"\r\n\r\n'
            for _ in range(128):
                sent += 64 << 10
                yield b"x" * (64 << 10)
            yield b"\r\n--b--\r\n"

        big = httpx.post(f"{url}/jobs", content=chunks(),
                         headers={"content-type": "multipart/form-data; boundary=b"}, timeout=30)
        assert big.status_code == 413 and "larger than" in big.json()["detail"], big.text
        assert app.state.read == 1  # the route never finished reading a refused body


@pytest.mark.serial  # asserts on wall-clock time: run alone (Makefile)
def test_an_announced_body_over_the_limit_is_refused_before_it_is_sent():
    """A client that announces 10 GB and sends nothing more gets its 413 at once."""
    app = limited_app(max_body=1 << 20)
    with Server(app) as url:
        port = int(url.rsplit(":", 1)[1])
        with socket.create_connection(("127.0.0.1", port), timeout=5) as sock:
            sock.sendall(b"POST /jobs HTTP/1.1\r\nHost: x\r\nContent-Type: multipart/form-data; boundary=b\r\n"
                         b"Content-Length: 10000000000\r\n\r\n")
            start = time.monotonic()
            reply = http_reply(sock)
        assert reply.startswith("HTTP/1.1 413") and "larger than" in reply, reply
        assert time.monotonic() - start < 2.0


def test_without_a_wait_a_submission_beyond_the_bound_gets_503_and_retry_after_unread():
    gate = threading.Event()
    app = limited_app(max_body=1 << 20, max_concurrent=1, gate=gate)
    with Server(app) as url:
        results = {}

        def first():
            results["first"] = httpx.post(f"{url}/jobs", files={"scene": ("s.xml", b"<scene/>")}, timeout=30)

        holder = threading.Thread(target=first)
        holder.start()
        deadline = time.monotonic() + 10
        while app.state.read == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        second = httpx.post(f"{url}/jobs", files={"scene": ("s.xml", b"<scene/>")})
        assert second.status_code == 503 and int(second.headers["Retry-After"]) > 0, second.text
        assert app.state.read == 1  # the second body was never read
        gate.set()
        holder.join(30)
        assert results["first"].status_code == 200
        # Once the first is through, the next one is read.
        assert httpx.post(f"{url}/jobs", files={"scene": ("s.xml", b"<scene/>")}).status_code == 200


@pytest.mark.serial  # asserts on wall-clock time: run alone (Makefile)
def test_a_submission_beyond_the_bound_waits_for_a_slot_unread_up_to_its_wait():
    gate = threading.Event()
    app = limited_app(max_body=1 << 20, max_concurrent=1, gate=gate, wait_s=1.0)
    with Server(app) as url:
        results = {}

        def post(name):
            results[name] = httpx.post(f"{url}/jobs", files={"scene": ("s.xml", b"<scene/>")}, timeout=30)

        holder = threading.Thread(target=post, args=("first",))
        holder.start()
        deadline = time.monotonic() + 10
        while app.state.read == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        # The slot stays taken longer than the wait: 503, after waiting about wait_s, body unread.
        start = time.monotonic()
        refused = httpx.post(f"{url}/jobs", files={"scene": ("s.xml", b"<scene/>")}, timeout=30)
        waited = time.monotonic() - start
        assert refused.status_code == 503 and int(refused.headers["Retry-After"]) > 0, refused.text
        assert 0.9 <= waited < 5.0 and app.state.read == 1
        # The slot frees within the wait: the waiting submission is read then, and accepted.
        waiting = threading.Thread(target=post, args=("second",))
        waiting.start()
        time.sleep(0.3)
        assert app.state.read == 1  # still waiting, its body unread
        gate.set()
        holder.join(30)
        waiting.join(30)
        assert results["first"].status_code == 200 and results["second"].status_code == 200
        assert app.state.read == 2


def test_the_farm_api_refuses_an_announced_oversized_submission_and_keeps_what_it_accepted(api):
    job = submit(api, SPEC).json()
    host, port = api.base_url.host, api.base_url.port
    with socket.create_connection((host, port), timeout=5) as sock:
        sock.sendall(b"POST /jobs HTTP/1.1\r\nHost: x\r\nAuthorization: " + TOKEN["Authorization"].encode()
                     + b"\r\nContent-Type: multipart/form-data; boundary=b\r\nContent-Length: 300000000\r\n\r\n")
        reply = http_reply(sock)
    assert reply.startswith("HTTP/1.1 413") and "257 MiB" in reply, reply
    assert [j["id"] for j in api.get("/jobs").json()] == [job["id"]]

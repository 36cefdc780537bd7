"""Shared fixtures: a private redis-server for the whole session, flushed between tests.

The tests never touch a Redis that was already running (e.g. on 6379): the
session starts its own ``redis-server`` on a free loopback port in a temporary
folder, without persistence, and stops it at the end.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
import redis

REPO = Path(__file__).resolve().parents[1]

# The random kill trials take minutes: `make faults` runs them (PSSFARM_FAULTS=1), `make test` not.
collect_ignore = [] if os.environ.get("PSSFARM_FAULTS") else ["faults"]
# The compose stack builds images and starts containers (many minutes): `make compose-test`.
if not os.environ.get("PSSFARM_COMPOSE_TEST"):
    collect_ignore.append("compose")
# The farm across network namespaces, with partitions (minutes, root): `make multihost-test`.
if not os.environ.get("PSSFARM_MULTIHOST"):
    collect_ignore.append("multihost")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="session")
def redis_server(tmp_path_factory) -> str:
    """URL of a redis-server started for this test session."""
    url, process = start_redis(tmp_path_factory.mktemp("redis"))
    yield url
    process.terminate()
    process.wait(10)


def start_redis(folder) -> tuple[str, subprocess.Popen]:
    """A redis-server of its own on a free loopback port, answering: (URL, process)."""
    exe = shutil.which("redis-server")
    if exe is None:
        pytest.fail("redis-server is not on PATH: apt-get install redis-server (make setup does it)")
    os.makedirs(folder, exist_ok=True)
    port = free_port()
    process = subprocess.Popen([exe, "--port", str(port), "--bind", "127.0.0.1", "--save", "",
                                "--appendonly", "no", "--dir", str(folder), "--daemonize", "no"],
                               stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    url = f"redis://127.0.0.1:{port}/0"
    client = redis.Redis.from_url(url)
    for _ in range(200):
        try:
            client.ping()
            break
        except redis.ConnectionError:
            if process.poll() is not None:
                pytest.fail(f"redis-server exited with {process.returncode}")
            time.sleep(0.05)
    else:
        pytest.fail("redis-server did not answer within 10 s")
    client.close()
    return url, process


@pytest.fixture
def redis_url(redis_server) -> str:
    """The session's Redis, emptied before each test."""
    client = redis.Redis.from_url(redis_server)
    client.flushall()
    client.close()
    return redis_server


@pytest.fixture
def make_settings(tmp_path):
    """Settings for a test: the test's Redis and data folder, nothing from the environment."""
    from services.settings import Settings

    def make(redis_url: str, **overrides) -> Settings:
        values = dict(redis_url=redis_url, data_dir=tmp_path / "data", api_token="test-token",
                      task_idle_timeout_s=60.0, max_attempts=3)
        values.update(overrides)
        return Settings(_env_file=None, **values)

    return make


@pytest.fixture
def farm(redis_url, make_settings):
    from services.farm import Farm

    farm = Farm.from_settings(make_settings(redis_url))
    farm.queue.ensure_groups()
    yield farm
    farm.close()


def child_env(**extra: str) -> dict[str, str]:
    """The environment for pssfarm child processes: no PSSFARM_* of the caller, plus ``extra``."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("PSSFARM_")}
    env.setdefault("DRJIT_LIBLLVM_PATH", "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1")
    env["PYTHONPATH"] = str(REPO)
    env.update(extra)
    return env


def pssfarm(*args: str) -> list[str]:
    """The command line of `pssfarm ARGS` with this interpreter."""
    return [sys.executable, "-m", "cli", *args]


@dataclass
class UpProcess:
    """`pssfarm up` running as a child process (:func:`start_up`)."""

    process: subprocess.Popen
    url: str
    token: str
    redis_url: str
    log: Path  # its stderr: every farm process's log and up's own supervision lines
    notify_secret: str = ""  # what its compositor signs job notifications with

    def stop(self, timeout_s: float = 90) -> int | None:
        """Ctrl-C, as a user stops it; its exit code (None: it did not stop in time and was killed)."""
        self.process.send_signal(signal.SIGINT)
        try:
            return self.process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
            return None


def start_up(folder: Path, workers: int, **env: str) -> UpProcess:
    """`pssfarm up --workers N --worker-threads 1` on a free loopback port with its own Redis and
    data in ``folder``; returns once it printed its addresses. Its output goes to files: a pipe
    nobody drains fills up with the API's access log and blocks the API."""
    port = free_port()
    log, out = folder / "up.log", folder / "up.out"
    with open(log, "w") as err, open(out, "w") as stdout:
        process = subprocess.Popen(pssfarm("up", "--workers", str(workers), "--worker-threads", "1"),
                                   env=child_env(PSSFARM_DATA_DIR=str(folder / "data"), PSSFARM_API_PORT=str(port),
                                                 **env),
                                   stdout=stdout, stderr=err, text=True)
    deadline = time.monotonic() + 60
    while "redis:" not in out.read_text():
        if process.poll() is not None or time.monotonic() > deadline:
            process.kill()
            pytest.fail(f"pssfarm up did not start: {out.read_text()}\n{log.read_text()[-3000:]}")
        time.sleep(0.1)
    time.sleep(0.2)  # (the rest of the banner)
    banner = {key.strip(): value.strip() for key, _, value in
              (line.partition(":") for line in out.read_text().splitlines()) if value}
    return UpProcess(process, f"http://127.0.0.1:{port}", banner["token"], banner["redis"], log,
                     banner.get("notify secret", "").split()[0] if banner.get("notify secret") else "")


class ApiServer:
    """The real API under uvicorn on a free loopback port, in a thread of the test process."""

    def __init__(self, settings):
        import uvicorn

        from api.main import create_app

        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        config = uvicorn.Config(create_app(settings), host="127.0.0.1", port=self.port, log_level="warning")
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def __enter__(self) -> "ApiServer":
        self.thread.start()
        deadline = time.monotonic() + 10
        while not self.server.started:
            if time.monotonic() > deadline or not self.thread.is_alive():
                raise RuntimeError("uvicorn did not start")
            time.sleep(0.02)
        return self

    def __exit__(self, *exc) -> None:
        self.server.should_exit = True
        self.thread.join(10)

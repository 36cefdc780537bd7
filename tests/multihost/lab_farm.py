"""The real farm's processes on the lab's hosts (:class:`tests.multihost.netlab.NetLab`).

Hosts: ``redis`` (redis-server), ``api`` (``pssfarm api``), ``comp`` (``pssfarm compositor``) and
``w1``, ``w2``, ... (``pssfarm worker --threads 1``), each a network namespace of its own so that
each can be cut off alone. (The issue's layout put Redis, the API and the compositor in one
namespace; a partition of the compositor or of the API alone needs a link of its own.) The API
and the compositor share one data folder, as they share a volume in the compose stack; every
worker has its own, as on a machine of its own (a worker needs only Redis: scenes and results
travel through it).
"""

from __future__ import annotations

import secrets
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import redis

from services.client import FarmClient
from tests.conftest import child_env
from tests.multihost.netlab import NetLab

REDIS_PORT, API_PORT = 6379, 8000


class LabFarm:
    """Redis, the API, a compositor and ``workers`` workers, each on a host of the lab."""

    def __init__(self, folder: Path, workers: int = 2, idle_timeout_s: float = 3.0,
                 worker_link: list[str] | None = None, lab_index: int = 0, env: dict[str, str] | None = None):
        self.folder = Path(folder)
        self.workers = [f"w{i + 1}" for i in range(workers)]
        self.lab = NetLab(["redis", "api", "comp", *self.workers], lab_index)
        self.token = secrets.token_hex(16)
        self.idle_timeout_s = idle_timeout_s
        self.processes: dict[str, subprocess.Popen] = {}
        self._started: dict[str, tuple[str, list[str], dict[str, str]]] = {}
        self.env = dict(env or {})  # PSSFARM_* settings for every process of the farm
        #: Options of the lossy proxy (tests.multihost.lossy_proxy) between each worker and Redis,
        #: run on the worker's host; None: the workers talk to Redis directly.
        self.worker_link = worker_link

    # ------------------------------------------------------------ addresses ---
    @property
    def redis_url(self) -> str:
        return f"redis://{self.lab.addresses['redis']}:{REDIS_PORT}/0"

    @property
    def url(self) -> str:
        return f"http://{self.lab.addresses['api']}:{API_PORT}"

    def client(self, timeout: float = 30.0) -> FarmClient:
        return FarmClient(self.url, self.token, timeout=timeout)

    def redis(self) -> redis.Redis:
        """A client of the lab's Redis from the test (through this machine's link to the switch)."""
        return redis.Redis.from_url(self.redis_url, decode_responses=True)

    def log(self, name: str) -> str:
        return (self.folder / f"{name}.log").read_text(errors="replace")

    # ---------------------------------------------------------------- start ---
    def start(self) -> "LabFarm":
        self.lab.up()
        (self.folder / "redis").mkdir(exist_ok=True)
        # AOF on, as `pssfarm up` and the compose stack run it: a Redis killed and started again
        # comes back with what it had answered.
        self._spawn("redis", "redis", ["redis-server", "--bind", self.lab.addresses["redis"], "--port",
                                       str(REDIS_PORT), "--save", "", "--appendonly", "yes",
                                       "--dir", str(self.folder / "redis"), "--protected-mode", "no"])
        self._wait(lambda: self.redis().ping(), "redis-server")
        self._spawn("api", "api", self._pssfarm("api"), PSSFARM_API_HOST=self.lab.addresses["api"],
                    PSSFARM_API_PORT=str(API_PORT), PSSFARM_API_TOKEN=self.token)
        self._wait(lambda: httpx.get(f"{self.url}/healthz", timeout=2).raise_for_status(), "the API")
        self._spawn("comp", "compositor", self._pssfarm("compositor"))
        for seed, worker in enumerate(self.workers):
            if self.worker_link is None:
                self.start_worker(worker)
                continue
            self.start_proxy(worker, f"{worker}-link", "127.0.0.1:6380", f"{self.lab.addresses['redis']}:{REDIS_PORT}",
                             *self.worker_link, "--seed", str(seed))
            self.start_worker(worker, redis_url="redis://127.0.0.1:6380/0")
        self._wait(lambda: len(self.client().workers()) == len(self.workers), "the workers")
        return self

    def start_worker(self, name: str, redis_url: str | None = None) -> None:
        self._spawn(name, name, self._pssfarm("worker", "--threads", "1", "--name", name),
                    PSSFARM_DATA_DIR=str(self.folder / f"{name}-data"), PSSFARM_REDIS_URL=redis_url or self.redis_url)

    def start_proxy(self, host: str, name: str, listen: str, target: str, *options: str) -> None:
        """The lossy proxy (``tests.multihost.lossy_proxy``) on ``host``; returns once it listens."""
        self._spawn(host, name, [sys.executable, "-m", "tests.multihost.lossy_proxy", listen, target, *options])
        self._wait(lambda: "listening" in self.log(name), f"the proxy {name}")

    def _pssfarm(self, *args: str) -> list[str]:
        return [sys.executable, "-m", "cli", *args]

    def _spawn(self, host: str, name: str, argv: list[str], **env: str) -> None:
        values = {"PSSFARM_REDIS_URL": self.redis_url, "PSSFARM_DATA_DIR": str(self.folder / "data"),
                  "PSSFARM_TASK_IDLE_TIMEOUT_S": str(self.idle_timeout_s), **self.env, **env}
        self._started[name] = (host, argv, child_env(**values))
        self.processes[name] = self.lab.spawn(host, argv, self.folder / f"{name}.log", self._started[name][2])

    def kill(self, name: str) -> None:
        """``kill -9`` of one of the farm's processes (``redis``, ``api``, ``compositor``, ``w1`` ...)."""
        self.processes[name].kill()
        self.processes[name].wait()

    def restart(self, name: str) -> None:
        """Start a killed process again, as its supervisor would (the same host, command, settings)."""
        host, argv, env = self._started[name]
        self.processes[name] = self.lab.spawn(host, argv, self.folder / f"{name}.log", env)

    def _wait(self, ready, what: str, timeout_s: float = 60.0) -> None:
        """Until ``ready()`` returns something true (an exception counts as not yet)."""
        deadline, why = time.monotonic() + timeout_s, "not yet"
        while True:
            try:
                if ready():
                    return
            except Exception as exc:  # noqa: BLE001 - not up yet
                why = f"{type(exc).__name__}: {exc}"
            if time.monotonic() > deadline:
                raise RuntimeError(f"{what} did not come up in {timeout_s:.0f} s ({why}); logs in {self.folder}")
            time.sleep(0.2)

    # ----------------------------------------------------------------- stop ---
    def stop(self) -> None:
        """Heal every link (a cut-off worker could not hand back its tile), stop the processes
        (SIGTERM, then SIGKILL after 10 s), delete the lab."""
        for host in self.lab.hosts:
            self.lab.heal(host)
        for process in self.processes.values():
            if process.poll() is None:
                process.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 10
        for process in self.processes.values():
            try:
                process.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        self.lab.down()

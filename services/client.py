"""The farm's Python client (httpx): what the command line (``cli.farm``, ``cli.jobs``) and the demo use,
and what a pipeline imports::

    from services.client import FarmClient, JobFailed
    with FarmClient("http://127.0.0.1:8000", token) as farm:
        job = farm.submit("scenes/door-gap", {"frames": "1-3", "spp": 64})
        done = farm.wait(job["id"], check=True)   # JobFailed if it failed or was cancelled
        farm.download(done, "out/")

Answers are the API's JSON as typed dicts (:class:`Job`, :class:`Frame`, :class:`Worker`: the keys
and their types for an editor and a type checker). Every error is a :class:`FarmError` whose
``exit_code`` is the command line's for the same case
(``cli.connection``): 1 a job that failed or was cancelled (:class:`JobFailed`), 2 a request the
farm refused (:class:`BadRequest`, :class:`Unauthorized`, :class:`NotFound`: the API's message
says what), 3 a farm that cannot serve (:class:`FarmUnreachable`: nothing answers;
:class:`FarmUnavailable`: the API has lost its Redis).
"""

from __future__ import annotations

import io
import json
import time
import uuid
import zipfile
from pathlib import Path
from typing import Callable, Iterator, TypedDict

import httpx

#: How long a submit is sent again while the exchange breaks or the farm answers 503 (FarmClient.submit).
SUBMIT_RETRY_S = 60.0


class FarmError(RuntimeError):
    """Anything the client could not do; ``exit_code`` is the command line's for it."""

    exit_code = 2


class FarmAPIError(FarmError):
    """The API answered with an error; the message is the API's own."""

    def __init__(self, status_code: int, detail: str):
        super().__init__(f"HTTP {status_code}: {detail}")
        self.status_code = status_code
        self.detail = detail

    @staticmethod
    def of(status_code: int, detail: str) -> "FarmAPIError":
        """The error of the status's kind."""
        kind = {401: Unauthorized, 403: Unauthorized, 404: NotFound, 503: FarmUnavailable}.get(status_code)
        if kind is None:
            kind = BadRequest if 400 <= status_code < 500 else FarmAPIError
        return kind(status_code, detail)


class BadRequest(FarmAPIError):
    """A spec, upload or parameter the API refused (400, 413, 422, ...): its message names it."""


class Unauthorized(FarmAPIError):
    """A missing, wrong or revoked token (401, 403)."""


class NotFound(FarmAPIError):
    """No such job or frame (404)."""


class FarmUnavailable(FarmAPIError):
    """The API answers but cannot serve: it has lost its Redis (503)."""

    exit_code = 3


class FarmUnreachable(FarmError):
    """Nothing answers at the farm's address (refused, timed out, dropped). ``transient``: the
    exchange broke after it began or timed out (a cut link), so asking again may work; False where
    the connection was refused (nothing listens there)."""

    exit_code = 3

    def __init__(self, message: str, transient: bool = False):
        super().__init__(message)
        self.transient = transient


class JobFailed(FarmError):
    """A job that ended failed or cancelled (``FarmClient.wait(..., check=True)``); ``job`` is its final state."""

    exit_code = 1

    def __init__(self, job: dict):
        reason = f": {job['error']}" if job.get("error") else ""
        super().__init__(f"job {job['id']} {job['status']}{reason}")
        self.job = job


# ------------------------------------------------------------ what comes back ---
# The API's answers as typed dicts: the JSON as it arrives (``job["status"]``), with the keys
# and types spelled out for an editor and a type checker. They mirror api/schemas.py's JobPublic,
# FramePublic and WorkerPublic, which tests/services/test_client.py holds them to.


class Frame(TypedDict):
    frame: int
    status: str                 # queued, rendering, compositing, done, failed
    width: int
    height: int
    tiles_done: int
    tiles_total: int
    exr: str | None             # relative URLs of its files, once it is done
    preview: str | None
    stats: str | None
    regions: str | None
    denoised_preview: str | None
    spp_map: str | None


class Job(TypedDict):
    id: str
    name: str | None
    status: str                 # queued, running, done, failed, cancelled
    error: str | None
    warning: str | None         # what holds it up (a frame its full disk cannot take)
    owner: str
    after: list[str]
    waiting_on: list[str]
    held: str | None            # why it waits for its owner's cap (max_running_jobs)
    requires: list[str]
    waiting_for_worker: str | None
    blocklist: list[str]
    notify: dict | None
    notifications: list[dict]
    created_at: float
    started_at: float | None
    finished_at: float | None
    tiles_done: int
    tiles_total: int
    frames_done: int
    progress: float
    frames: list[Frame]         # one page of them: frames_next_offset says where the next starts
    frames_total: int
    frames_offset: int
    frames_next_offset: int | None
    frames_by_status: dict[str, int]
    errors: list[dict]
    spec: dict
    params: dict[str, str]
    per_frame: dict[str, dict[str, str]]
    half: bool | None
    compression: str
    priority: str
    seed: str
    scene: dict


class Worker(TypedDict):
    name: str
    host: str
    pid: int
    status: str                 # idle, rendering, stopping
    variant: str
    threads: int
    cores: int | None
    tags: list[str]
    tiles_done: int
    samples_done: int
    render_seconds: float
    started_at: float
    last_seen: float
    job: str | None
    frame: int | None
    tile: int | None
    tile_started_at: float | None


def scene_upload(path: str | Path) -> tuple[str, bytes]:
    """(file name, bytes) to upload: a .xml or .zip as is; a folder zipped (relative paths)."""
    path = Path(path)
    if path.is_dir():
        buffer = io.BytesIO()
        with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
            for file in sorted(p for p in path.rglob("*") if p.is_file()):
                archive.write(file, file.relative_to(path).as_posix())
        return path.name + ".zip", buffer.getvalue()
    return path.name, path.read_bytes()


class FarmClient:
    def __init__(self, url: str, token: str, timeout: float = 60.0):
        self.url = url.rstrip("/")
        self.http = httpx.Client(base_url=self.url, timeout=timeout,
                                 headers={"Authorization": f"Bearer {token}"})

    def close(self) -> None:
        self.http.close()

    def __enter__(self) -> "FarmClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _check(self, response: httpx.Response) -> httpx.Response:
        if response.is_error:
            try:
                detail = response.json().get("detail", response.text)
            except ValueError:
                detail = response.text
            raise FarmAPIError.of(response.status_code, detail if isinstance(detail, str) else json.dumps(detail))
        return response

    def _request(self, method: str, path: str, **kwargs) -> httpx.Response:
        """One API call, checked; a farm that does not answer is :class:`FarmUnreachable`."""
        try:
            return self._check(self.http.request(method, path, **kwargs))
        except httpx.TransportError as exc:
            raise self._unreachable(exc) from exc

    def _unreachable(self, exc: httpx.TransportError) -> "FarmUnreachable":
        return FarmUnreachable(f"cannot reach the farm at {self.url} ({type(exc).__name__}: {exc or 'no answer'})",
                               transient=not isinstance(exc, httpx.ConnectError))

    def submit(self, scene: str | Path, spec: dict, retry_s: float = SUBMIT_RETRY_S) -> Job:
        """Upload the scene and queue the job; the job as the API answers it.

        A submit whose exchange broke (a timeout, a cut link) or that the farm answered 503 is sent
        again, with the same ``Idempotency-Key``, for up to ``retry_s`` seconds: where the first try
        did create the job, the retry gets that job, never a second one. A farm that refuses the
        connection (nothing listens) fails at once."""
        name, data = scene_upload(scene)
        headers = {"Idempotency-Key": uuid.uuid4().hex}
        deadline, delay = time.monotonic() + retry_s, 1.0
        while True:
            try:
                return self._request("POST", "/jobs", files={"scene": (name, data)},
                                     data={"spec": json.dumps(spec)}, headers=headers).json()
            except (FarmUnreachable, FarmUnavailable) as exc:
                if getattr(exc, "transient", True) is False or time.monotonic() + delay > deadline:
                    raise
                time.sleep(delay)
                delay = min(2 * delay, 10.0)

    def jobs(self, limit: int = 100, status: str | None = None) -> list[Job]:
        """The newest jobs first (GET /jobs), each with its first frames."""
        params = {"limit": limit, **({"status": status} if status else {})}
        return self._request("GET", "/jobs", params=params).json()

    def add_user(self, name: str, role: str = "submit", max_running_jobs: int | None = None) -> dict:
        """Make a user (admin token only); the answer holds its token, shown this once."""
        return self._request("POST", "/users", json={"name": name, "role": role,
                                                      "max_running_jobs": max_running_jobs}).json()

    def users(self) -> list[dict]:
        """Every user (admin token only), never a token."""
        return self._request("GET", "/users").json()

    def revoke_user(self, name: str) -> dict:
        """Delete a user and its token (admin token only)."""
        return self._request("DELETE", f"/users/{name}").json()

    def workers(self) -> list[Worker]:
        """The live workers (GET /workers)."""
        return self._request("GET", "/workers").json()

    def job(self, job_id: str, frames_limit: int | None = None) -> Job:
        """The job with the first page of its frames (``frames_limit`` of them, else the API's
        page; ``frames_total`` counts them all)."""
        params = {} if frames_limit is None else {"frames_limit": frames_limit}
        return self._request("GET", f"/jobs/{job_id}", params=params).json()

    def frames(self, job_id: str) -> Iterator[Frame]:
        """Every frame of the job, page by page (GET /jobs/{id}?frames_offset=...)."""
        offset: int | None = 0
        while offset is not None:
            page = self._request("GET", f"/jobs/{job_id}", params={"frames_offset": offset}).json()
            yield from page["frames"]
            offset = page["frames_next_offset"]

    def cancel(self, job_id: str) -> Job:
        return self._request("POST", f"/jobs/{job_id}/cancel").json()

    def resubmit(self, job_id: str) -> Job:
        """A new job of the same stored scene, spec and seed (POST /jobs/{id}/resubmit)."""
        return self._request("POST", f"/jobs/{job_id}/resubmit").json()

    def events(self, job_id: str) -> Iterator[dict]:
        """Progress events of a job until it ends (reconnecting if the stream drops)."""
        while True:
            try:
                with self.http.stream("GET", f"/jobs/{job_id}/events", timeout=httpx.Timeout(60, read=60)) as r:
                    if r.is_error:
                        r.read()
                        self._check(r)
                    event = None
                    for line in r.iter_lines():
                        if line.startswith("event:"):
                            event = line.split(":", 1)[1].strip()
                        elif line.startswith("data:"):
                            payload = json.loads(line.split(":", 1)[1])
                            yield payload
                            if event == "end":
                                return
            except (httpx.ReadTimeout, httpx.RemoteProtocolError):
                time.sleep(0.5)
            except httpx.TransportError as exc:
                raise self._unreachable(exc) from exc

    def wait(self, job_id: str, on_progress: Callable[[dict], None] | None = None, check: bool = False) -> Job:
        """Follow a job until it ends; returns the final job (with ``check``, :class:`JobFailed`
        unless it is done)."""
        for payload in self.events(job_id):
            if on_progress:
                on_progress(payload)
        job = self.job(job_id)
        if check and job["status"] != "done":
            raise JobFailed(job)
        return job

    def download(self, job: Job, out_dir: str | Path) -> list[Path]:
        """Write every done frame's EXR, preview, stats, regions (and denoised preview) into ``out_dir``;
        returns the paths."""
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        written = []
        for frame in self.frames(job["id"]):
            if frame["status"] != "done":
                continue
            stem = f"frame_{frame['frame']:04d}"
            files = [(frame["exr"], f"{stem}.exr"), (frame["preview"], f"{stem}.preview.png"),
                     (frame["stats"], f"{stem}.stats.json"), (frame["regions"], f"{stem}.regions.npz")]
            if frame.get("denoised_preview"):
                files.append((frame["denoised_preview"], f"{stem}.denoised.png"))
            if frame.get("spp_map"):
                files.append((frame["spp_map"], f"{stem}.spp.png"))
            for url, name in files:
                try:
                    response = self.http.get(url)
                except httpx.TransportError as exc:
                    raise self._unreachable(exc) from exc
                if name.endswith(".regions.npz") and response.status_code == 404:
                    continue  # a frame written before the regions had a file of their own
                path = out_dir / name
                path.write_bytes(self._check(response).content)
                written.append(path)
        return written

"""A small HTTP client of the farm API (httpx), used by the command line (``cli.farm``, ``cli.jobs``) and the demo."""

from __future__ import annotations

import io
import json
import time
import zipfile
from pathlib import Path
from typing import Callable, Iterator

import httpx


class FarmAPIError(RuntimeError):
    """The API answered with an error; the message is the API's own."""

    def __init__(self, status_code: int, detail: str):
        super().__init__(f"HTTP {status_code}: {detail}")
        self.status_code = status_code
        self.detail = detail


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
        self.http = httpx.Client(base_url=url.rstrip("/"), timeout=timeout,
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
            raise FarmAPIError(response.status_code, detail if isinstance(detail, str) else json.dumps(detail))
        return response

    def submit(self, scene: str | Path, spec: dict) -> dict:
        name, data = scene_upload(scene)
        response = self.http.post("/jobs", files={"scene": (name, data)}, data={"spec": json.dumps(spec)})
        return self._check(response).json()

    def jobs(self, limit: int = 100, status: str | None = None) -> list[dict]:
        """The newest jobs first (GET /jobs), each with its first frames."""
        params = {"limit": limit, **({"status": status} if status else {})}
        return self._check(self.http.get("/jobs", params=params)).json()

    def workers(self) -> list[dict]:
        """The live workers (GET /workers)."""
        return self._check(self.http.get("/workers")).json()

    def job(self, job_id: str, frames_limit: int | None = None) -> dict:
        """The job with the first page of its frames (``frames_limit`` of them, else the API's
        page; ``frames_total`` counts them all)."""
        params = {} if frames_limit is None else {"frames_limit": frames_limit}
        return self._check(self.http.get(f"/jobs/{job_id}", params=params)).json()

    def frames(self, job_id: str) -> Iterator[dict]:
        """Every frame of the job, page by page (GET /jobs/{id}?frames_offset=...)."""
        offset: int | None = 0
        while offset is not None:
            page = self._check(self.http.get(f"/jobs/{job_id}", params={"frames_offset": offset})).json()
            yield from page["frames"]
            offset = page["frames_next_offset"]

    def cancel(self, job_id: str) -> dict:
        return self._check(self.http.post(f"/jobs/{job_id}/cancel")).json()

    def resubmit(self, job_id: str) -> dict:
        """A new job of the same stored scene, spec and seed (POST /jobs/{id}/resubmit)."""
        return self._check(self.http.post(f"/jobs/{job_id}/resubmit")).json()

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

    def wait(self, job_id: str, on_progress: Callable[[dict], None] | None = None) -> dict:
        """Follow a job until it ends; returns the final job."""
        for payload in self.events(job_id):
            if on_progress:
                on_progress(payload)
        return self.job(job_id)

    def download(self, job: dict, out_dir: str | Path) -> list[Path]:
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
                response = self.http.get(url)
                if name.endswith(".regions.npz") and response.status_code == 404:
                    continue  # a frame written before the regions had a file of their own
                path = out_dir / name
                path.write_bytes(self._check(response).content)
                written.append(path)
        return written

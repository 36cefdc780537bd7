"""``/jobs``: submit, list, inspect, cancel, follow and download render jobs."""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from collections import OrderedDict
from pathlib import Path
from typing import Annotated, AsyncIterator

import anyio
from fastapi import APIRouter, Depends, File, Form, Header, HTTPException, Query, Request, Response, UploadFile, status
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse, StreamingResponse
from pydantic import ValidationError

from api.deps import FarmDep, JobDep, UserDep, get_job, require_token
from api.schemas import (DEFAULT_FRAMES_PAGE, LIST_FRAMES_PAGE, MAX_FRAMES_PAGE, FrameTilesPublic, JobCreate,
                         JobPublic)
from compositor.assembly import frame_paths
from services.farm import Farm, job_dir, live_workers
from services.guiding_tree import PLACE
from compositor.frame_maps import frame_maps
from compositor.live_preview import live_preview
from services.jobs import FrameStatus, JobNotActive, JobRecord, JobStatus, new_job_id
from services.render_spec import cropped_film_message, tile_count
from services.scene_probe import ProbeError, param_set_key, probe_upload
from services.users import Role
from services.scene_store import MAX_UPLOAD_BYTES, SceneError, check_scene_files, inspect_upload, scene_ref

router = APIRouter(prefix="/jobs", tags=["jobs"], dependencies=[Depends(require_token)])

#: A job may hold at most this many tiles (frames x tiles per frame) in the queue.
MAX_TILES_PER_JOB = 200_000


def _validation_message(exc: ValidationError) -> str:
    """One line per problem: "spec.guiding.expert.trees.guide_prob: Input should be less than 1 (got 1.5)"."""
    lines = []
    for error in exc.errors():
        loc = list(error["loc"])
        if len(loc) >= 2 and loc[0] == "guiding" and loc[1] in PLACE and "." in PLACE[loc[1]]:
            loc[1:2] = ["expert", *PLACE[loc[1]].split(".")]  # the knob's name in the tree people write
        where = ".".join(str(p) for p in ("spec", *loc))
        got = f" (got {error['input']!r})" if "input" in error and not isinstance(error["input"], dict) else ""
        lines.append(f"{where}: {error['msg']}{got}")
    return "; ".join(lines)


def _check_resolution(resolution: tuple[int, int], report, frame: int) -> None:
    """Refuse, naming the field, a resolution the worker would refuse: any size renders (the
    film's width and height set to it), but not that of a film that renders a crop window."""
    if report is not None and report.film_crop is not None:
        crop, offset, size = report.film_crop
        raise HTTPException(422, f"spec.{cropped_film_message(resolution, crop, offset, size)} (frame {frame})")


def _read_upload(scene: UploadFile) -> bytes:
    data = scene.file.read(MAX_UPLOAD_BYTES + 1)
    if len(data) > MAX_UPLOAD_BYTES:
        raise HTTPException(413,
                            f"the scene upload is larger than {MAX_UPLOAD_BYTES >> 20} MiB")
    return data


def _check_free_disk(data_dir: Path, min_free_mb: float) -> None:
    """507 while the data folder (where the compositor writes frames) has less than ``min_free_mb``
    free: a job accepted now could not be written. (Its nearest existing parent, before the first job.)"""
    folder = Path(data_dir).resolve()
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    free_mb = shutil.disk_usage(folder).free / 2**20
    if free_mb < min_free_mb:
        raise HTTPException(507, f"the farm's data folder {data_dir} has {free_mb:.0f} MiB free, less than "
                                 f"PSSFARM_MIN_FREE_DISK_MB ({min_free_mb:g}): the frames of a new job could not be "
                                 "written; free space there, then submit again")


def _check_tile_count(tiles: int) -> None:
    """A job's tile count (from its spec: nothing built yet) within MAX_TILES_PER_JOB, else 422."""
    if tiles > MAX_TILES_PER_JOB:
        raise HTTPException(422, f"the job has {tiles} tiles; at most {MAX_TILES_PER_JOB} are allowed: "
                                 "use a larger tile_size or split the frames into several jobs")


def _parse_spec(spec: str) -> JobCreate:
    """The ``spec`` form field as a JobCreate, or a 422 saying what is wrong with it."""
    try:
        return JobCreate.model_validate_json(spec)
    except ValidationError as exc:
        if any(e["type"] == "json_invalid" for e in exc.errors()):
            raise HTTPException(422, f"spec is not valid JSON: {exc.errors()[0]['msg']}; send a JSON object "
                                     "such as {\"frames\": \"1-2\", \"spp\": 16}") from None
        raise HTTPException(422, _validation_message(exc)) from None


@router.post("", status_code=status.HTTP_201_CREATED, response_model=JobPublic)
def create_job(
    farm: FarmDep,
    user: UserDep,
    response: Response,
    scene: Annotated[UploadFile, File(description="the scene: a Mitsuba .xml, or a .zip of it with its files")],
    spec: Annotated[str, Form(
        description="JSON: a JobCreate (its schema: components/schemas/JobCreate), e.g. "
                    "{\"frames\": \"1-24\", \"spp\": 64}",
        json_schema_extra={"contentMediaType": "application/json",
                           "contentSchema": {"$ref": "#/components/schemas/JobCreate"}})] = "{}",
    idempotency_key: Annotated[str | None, Header(
        alias="Idempotency-Key", min_length=8, max_length=128, pattern=r"^[A-Za-z0-9_.:-]+$",
        description="a key of the client's (e.g. a UUID), the same for every retry of one submission: "
                    "a retry whose first try did create the job gets that job (200), not a second one",
        examples=["6f1c2a9e-3b7d-4c50-9a1e-0d2f6b8c4e71"])] = None,
) -> JobPublic:
    """Store the scene, split every frame into tiles and queue one task per tile.

    A job that runs ``after`` others, or one past its user's ``max_running_jobs``, is stored with
    its tiles not queued yet (``waiting_on``, ``held``): they are queued once it may render.
    A client that lost the answer (a timeout, a cut link) retries with the same
    ``Idempotency-Key``: the farm answers with the job the first try created, if it did (200)."""
    job_in = _parse_spec(spec)
    try:
        farm.jobs.check_after(job_in.after)
    except ValueError as exc:
        raise HTTPException(422, str(exc)) from None
    if job_in.notify is not None and not farm.settings.notify_secret:
        raise HTTPException(422, "notify: this farm signs no notifications: set PSSFARM_NOTIFY_SECRET on its API "
                                 "and compositors (`pssfarm up` makes one), or submit without notify")
    spec_in = job_in.render_spec()
    if spec_in.resolution is not None:  # refused before the upload is read or the scene loaded
        _check_tile_count(len(job_in.frames) * tile_count(*spec_in.resolution, spec_in.tile_size))

    _check_free_disk(farm.settings.data_dir, farm.settings.min_free_disk_mb)
    filename = scene.filename or "scene"
    data = _read_upload(scene)
    if idempotency_key is not None and (earlier := farm.jobs.submitted(idempotency_key)) is not None:
        if earlier.record.scene.sha256 != hashlib.sha256(data).hexdigest():
            raise HTTPException(409, f"Idempotency-Key {idempotency_key} was used for job {earlier.record.id} "
                                     "with another scene; use a new key for a new submission")
        response.status_code = status.HTTP_200_OK
        return JobPublic.from_state(earlier)
    try:
        info = inspect_upload(filename, data)
    except SceneError as exc:
        raise HTTPException(status.HTTP_400_BAD_REQUEST, str(exc)) from None

    # The scene must declare every parameter the job sets (Mitsuba rejects unused ones).
    asked = set(job_in.params) | {k for v in job_in.per_frame.values() for k in v}
    unknown = sorted(asked - info.param_names)
    if unknown:
        declared = ", ".join(sorted(info.param_names)) or "none"
        raise HTTPException(422, f"params {unknown} are not parameters of {info.entry} (it declares: {declared}); "
                                 "add <default name=\"...\" value=\"...\"/> to the scene or remove them")

    job_id = new_job_id()
    record = JobRecord(
        id=job_id, name=job_in.name, created_at=time.time(), frames=job_in.frames,
        spec=job_in.render_spec(), sizes={}, params=job_in.params, per_frame=job_in.per_frame,
        half=job_in.half, compression=job_in.compression, priority=job_in.priority, seed=job_in.seed or job_id,
        scene=scene_ref(filename, data, info), after=job_in.after, requires=sorted(set(job_in.requires)),
        owner=user.name,
        notify=job_in.notify.model_dump() if job_in.notify else None,
    )
    # Every file each frame's scene would read must be in the upload (services.scene_paths).
    param_sets = [record.frame_params(f) for f in record.frames]
    try:
        check_scene_files(filename, data, info, param_sets)
    except SceneError as exc:
        raise HTTPException(status.HTTP_400_BAD_REQUEST, str(exc)) from None
    # ... and Mitsuba must load it, in a child process (services.scene_probe): unknown plugins,
    # parameters of the wrong type, no sensor are refused here, not by a worker later.
    try:
        reports = probe_upload(record.scene.sha256, info.kind, info.entry, data, param_sets, filename)
    except ProbeError as exc:
        raise HTTPException(status.HTTP_400_BAD_REQUEST, str(exc)) from None
    for frame, params in zip(record.frames, param_sets):
        report = reports.get(param_set_key(params))
        film = report.film_size if report is not None else info.film_size(params)
        if film is None:
            raise HTTPException(422, f"the frame size cannot be read from {info.entry} (no <sensor> with a "
                                     "<film>, or its size comes from elsewhere); set resolution, e.g. [320, 180]")
        if job_in.resolution is not None:
            _check_resolution(job_in.resolution, report, frame)
        record.sizes[frame] = tuple(job_in.resolution or film)
    record.scene_report = next(iter(reports.values())).to_dict()
    _check_tile_count(record.tiles_total)

    farm.scenes.put(record.scene, data, record.id)  # content-addressed: stored once, however many jobs use it
    state = farm.jobs.create(record, farm.queue, idempotency_key, user.max_running_jobs)  # held past the cap
    if state.record.id != record.id:  # the same key's other try created the job meanwhile
        response.status_code = status.HTTP_200_OK
    return JobPublic.from_state(state)


#: Live previews made lately, by (job, frame, tiles done): the monitor's viewers of one frame share them.
LIVE_PREVIEWS_KEPT = 16
_LIVE_PREVIEWS: OrderedDict = OrderedDict()

FramesOffset = Annotated[int, Query(ge=0, description="index of the first frame to list")]
FramesLimit = Annotated[int, Query(ge=0, le=MAX_FRAMES_PAGE, description="frames to list at most")]


@router.get("", response_model=list[JobPublic])
def list_jobs(farm: FarmDep, user: UserDep, status_: Annotated[JobStatus | None, Query(alias="status")] = None,
              limit: Annotated[int, Query(ge=1, le=1000)] = 100,
              frames_limit: FramesLimit = LIST_FRAMES_PAGE) -> list[JobPublic]:
    """The newest jobs first, each with its first ``frames_limit`` frames (the counts of all in
    ``frames_total`` and ``frames_by_status``) and without its tile errors: see GET /jobs/{id}.
    A ``submit`` user's list holds its own jobs only."""
    owner = user.name if user.role == Role.submit else None
    return [JobPublic.from_state(s, 0, frames_limit) for s in farm.jobs.list(limit, status_, owner)]


@router.get("/{job_id}", response_model=JobPublic)
async def read_job(job_id: str, farm: FarmDep, user: UserDep, request: Request, frames_offset: FramesOffset = 0,
                   frames_limit: FramesLimit = DEFAULT_FRAMES_PAGE) -> Response:
    """The job, with one page of its frames: ``frames_next_offset`` is the next page's offset.
    (At most a quarter of a second old: polls that arrive together share one answer.)"""

    async def answer() -> bytes:
        job = await get_job(job_id, farm, user)
        if frames_offset > len(job.frames):
            raise HTTPException(422, f"frames_offset {frames_offset} is past the job's {len(job.frames)} frames")
        public = JobPublic.from_state(job, frames_offset, frames_limit)
        if job.record.requires and job.status.active:
            public.waiting_for_worker = await run_in_threadpool(_waiting_for_worker, farm, job.record.requires)
        return public.model_dump_json().encode()

    # (api/status_cache.py: 200 polls of one job at once were 200 Redis reads and encodings)
    # (A submit user's answers are its own: another's job is 404 for it, never a shared answer.)
    viewer = user.name if user.role == Role.submit else "*"
    body = await request.app.state.status_cache.get((job_id, frames_offset, frames_limit, viewer), answer)
    return Response(body, media_type="application/json")


def _waiting_for_worker(farm: Farm, requires: list[str]) -> str | None:
    """What a job that requires tags waits for while no live worker has them all, else None."""
    if any(set(requires) <= set(w.get("tags", [])) for w in live_workers(farm.redis)):
        return None
    return f"waiting for a worker tagged {', '.join(requires)}"


@router.post("/{job_id}/cancel", response_model=JobPublic)
def cancel_job(job: JobDep, farm: FarmDep, request: Request) -> JobPublic:
    """Stop a queued or running job: tiles not yet rendered are dropped; finished frames stay."""
    try:
        cancelled = farm.jobs.cancel(job.record.id)
    except JobNotActive as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None
    request.app.state.status_cache.invalidate(job.record.id)  # the next poll sees the cancel
    return JobPublic.from_state(cancelled)


@router.post("/{job_id}/resubmit", status_code=status.HTTP_201_CREATED, response_model=JobPublic)
def resubmit_job(job: JobDep, farm: FarmDep) -> JobPublic:
    """A new job with the same scene, spec, frames and seed (so the same pixels), from the
    stored scene: for a job that failed or was cancelled, or to render one again."""
    _check_free_disk(farm.settings.data_dir, farm.settings.min_free_disk_mb)
    record = job.record.model_copy(update={"id": new_job_id(), "created_at": time.time()})
    if not farm.scenes.reuse(record.scene, record.id):
        raise HTTPException(status.HTTP_410_GONE,
                            f"the scene of job {job.record.id} is no longer stored (a scene is kept while a job "
                            f"uses it and for {farm.scenes.grace_s:.0f} s after); submit it again with POST /jobs")
    owner = farm.users.get(record.owner) or {}  # the job's owner's cap holds it, whoever resubmits it
    return JobPublic.from_state(farm.jobs.create(record, farm.queue, max_running_jobs=owner.get("max_running_jobs")))


def _frame_progress(job, frame: int):
    progress = next((f for f in job.frames if f.frame == frame), None)
    if progress is None:
        frames = job.record.frames
        raise HTTPException(404, f"job {job.record.id} has no frame {frame}; its frames are "
                                 f"{frames[0]}..{frames[-1]} ({len(frames)} frames)")
    return progress


def _frame_file(job, farm: Farm, frame: int, which: str):
    progress = _frame_progress(job, frame)
    path = getattr(frame_paths(job_dir(farm.settings.data_dir, job.record.id), frame), which)
    if progress.status != FrameStatus.done or not path.exists():
        raise HTTPException(404, f"frame {frame} is not rendered yet ({progress.status.value}, "
                                 f"{progress.tiles_done}/{progress.tiles_total} tiles)")
    return path


@router.get("/{job_id}/frames/{frame}.exr", response_class=FileResponse,
            responses={200: {"content": {"image/x-exr": {}}}})
def frame_exr(job: JobDep, farm: FarmDep, frame: int):
    """The frame as OpenEXR: the film's colour channels, variance and spp, the job's AOV layers and
    denoised layer, with the job's settings in the header."""
    path = _frame_file(job, farm, frame, "exr")
    return FileResponse(path, media_type="image/x-exr", filename=path.name)


@router.get("/{job_id}/frames/{frame}/preview", responses={200: {"content": {"image/png": {}}}})
def frame_live_preview(job: JobDep, farm: FarmDep, frame: int) -> Response:
    """The frame as it stands while it renders: the tiles done so far, the rest a grey checkerboard
    (``X-Pssfarm-Tiles-Shown`` counts them); once the frame is written, its preview. Answers are
    shared while no tile is added (at most one picture made per frame and tile count)."""
    progress = _frame_progress(job, frame)
    if progress.status == FrameStatus.done:
        return FileResponse(_frame_file(job, farm, frame, "preview"), media_type="image/png")
    key = (job.record.id, frame, progress.tiles_done)
    if (cached := _LIVE_PREVIEWS.get(key)) is None:
        cached = _LIVE_PREVIEWS[key] = live_preview(farm.redis_bin, job.record, frame)
        while len(_LIVE_PREVIEWS) > LIVE_PREVIEWS_KEPT:
            _LIVE_PREVIEWS.popitem(last=False)
    png, shown = cached
    return Response(png, media_type="image/png", headers={"X-Pssfarm-Tiles-Shown": str(shown),
                                                          "Cache-Control": "no-store"})


@router.get("/{job_id}/frames/{frame}/preview.png", response_class=FileResponse,
            responses={200: {"content": {"image/png": {}}}})
def frame_preview(job: JobDep, farm: FarmDep, frame: int):
    """A tonemapped 8-bit sRGB preview of the frame."""
    return FileResponse(_frame_file(job, farm, frame, "preview"), media_type="image/png")


@router.get("/{job_id}/frames/{frame}/denoised.png", response_class=FileResponse,
            responses={200: {"content": {"image/png": {}}}})
def frame_denoised_preview(job: JobDep, farm: FarmDep, frame: int):
    """The preview of the frame's denoised layer (a job with ``denoise``)."""
    if not job.record.spec.denoise:
        raise HTTPException(404, f"job {job.record.id} was not denoised (its spec has denoise false)")
    return FileResponse(_frame_file(job, farm, frame, "denoised_preview"), media_type="image/png")


@router.get("/{job_id}/frames/{frame}/spp.png", response_class=FileResponse,
            responses={200: {"content": {"image/png": {}}}})
def frame_spp_map(job: JobDep, farm: FarmDep, frame: int):
    """A heat map of the samples each pixel got (a job with ``noise_threshold``)."""
    if job.record.spec.noise_threshold is None:
        raise HTTPException(404, f"job {job.record.id} sampled every pixel alike (its spec has no noise_threshold)")
    return FileResponse(_frame_file(job, farm, frame, "spp_map"), media_type="image/png")


@router.get("/{job_id}/frames/{frame}/stats")
def frame_stats(job: JobDep, farm: FarmDep, frame: int) -> dict:
    """The frame's statistics: its summary, one object per tile, and where its regions' columns
    are (``regions``: GET .../regions.npz; compositor/frame_stats.py says how to read them)."""
    return json.loads(_frame_file(job, farm, frame, "stats").read_text())


@router.get("/{job_id}/frames/{frame}/regions.npz", response_class=FileResponse,
            responses={200: {"content": {"application/octet-stream": {}}}})
def frame_regions(job: JobDep, farm: FarmDep, frame: int):
    """The frame's guiding regions' statistics, one column per field (NumPy's .npz, no pickles)."""
    stats = _frame_file(job, farm, frame, "stats")
    path = frame_paths(stats.parent, frame).regions
    if not path.exists():  # a frame written before the regions had a file of their own
        raise HTTPException(404, f"frame {frame} was written before region columns existed: its regions "
                                 f"are the rows of GET /jobs/{job.record.id}/frames/{frame}/stats")
    return FileResponse(path, media_type="application/octet-stream", filename=path.name)


@router.get("/{job_id}/frames/{frame}/maps")
def frame_heat_maps(job: JobDep, farm: FarmDep, frame: int) -> dict:
    """The frame's statistics as heat maps (compositor/frame_maps.py): per tile its time and
    samples per pixel, per guiding region its zero-radiance ratio, samples and sampler."""
    return frame_maps(_frame_file(job, farm, frame, "stats"))


@router.get("/{job_id}/frames/{frame}/tiles", response_model=FrameTilesPublic)
def frame_tiles(job: JobDep, farm: FarmDep, frame: int) -> FrameTilesPublic:
    """Every tile of the frame with its status (queued, rendering, retried, done, failed,
    dropped), its failed attempts and the worker rendering it: the monitor's tile grid."""
    progress = _frame_progress(job, frame)
    width, height = job.record.sizes[frame]
    return FrameTilesPublic(frame=frame, status=progress.status, width=width, height=height,
                            tiles=farm.jobs.tile_states(job, frame))


@router.get("/{job_id}/events", response_class=StreamingResponse,
            responses={200: {"content": {"text/event-stream": {}}}})
def job_events(job: JobDep, farm: FarmDep) -> StreamingResponse:
    """Server-sent events: a ``progress`` event whenever the job changes, then one ``end`` event.
    Each carries the job's counts (``frames_by_status`` among them), in ``frames`` the status of
    every frame that changed since the previous event, and in ``tiles`` the [done, total] tiles of
    every frame whose count changed: all of them in the first."""
    return StreamingResponse(_progress_events(farm, job.record.id), media_type="text/event-stream",
                             headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})


async def _progress_events(farm: Farm, job_id: str, poll_s: float = 0.5,
                           keepalive_s: float = 15.0) -> AsyncIterator[str]:
    # Async, so a follower holds a thread only while it reads Redis, not while it waits.
    # Frame statuses go out as changes: a job of 10,000 frames sent all of them, 200 KB, with
    # every tile that finished.
    last, last_sent, sent_frames, sent_tiles = None, time.monotonic(), {}, {}
    while True:
        state = await anyio.to_thread.run_sync(farm.jobs.get, job_id)
        frames = {str(f.frame): f.status.value for f in state.frames}
        tiles = {str(f.frame): [f.tiles_done, f.tiles_total] for f in state.frames}
        counts = {"id": job_id, "status": state.status.value, "tiles_done": state.tiles_done,
                  "tiles_total": state.tiles_total, "frames_done": state.frames_done,
                  "frames_total": len(frames), "frames_by_status": state.frames_by_status(),
                  "error": state.error}
        changed = {k: v for k, v in frames.items() if sent_frames.get(k) != v}
        changed_tiles = {k: v for k, v in tiles.items() if sent_tiles.get(k) != v}
        payload = {**counts, "frames": changed, "tiles": changed_tiles}
        if counts != last or changed or changed_tiles:
            yield f"event: progress\ndata: {json.dumps(payload)}\n\n"
            last, last_sent, sent_frames, sent_tiles = counts, time.monotonic(), frames, tiles
        if not state.status.active:
            yield f"event: end\ndata: {json.dumps({**counts, 'frames': {}, 'tiles': {}})}\n\n"
            return
        if time.monotonic() - last_sent > keepalive_s:
            yield ": keep-alive\n\n"
            last_sent = time.monotonic()
        await anyio.sleep(poll_s)

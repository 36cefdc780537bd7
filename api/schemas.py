"""What the HTTP API accepts and returns: one schema per purpose."""

from __future__ import annotations

from typing import Annotated, Literal
from urllib.parse import urlsplit

from pydantic import BaseModel, ConfigDict, Field, StringConstraints, field_validator, model_validator

from services.imageio import COMPRESSIONS
from services.jobs import FrameStatus, JobState, JobStatus, Priority, TileError, TileProgress, parse_frames
from services.render_spec import RenderSpec
from services.settings import TAG

#: Frames per page of a job's frames (GET /jobs/{id}?frames_offset=&frames_limit=) unless asked
#: otherwise, and the most one page may hold.
DEFAULT_FRAMES_PAGE = 1000
MAX_FRAMES_PAGE = 10_000
#: Frames listed per job in GET /jobs (a list of 100 jobs of 10,000 frames each would be 130 MB).
LIST_FRAMES_PAGE = 100

ParamValue = str | int | float | bool


def _stringify(values: dict[str, ParamValue]) -> dict[str, str]:
    # Mitsuba's <default> values are strings; JSON numbers are accepted for convenience.
    return {k: (str(v).lower() if isinstance(v, bool) else str(v)) for k, v in values.items()}


class NotifySpec(BaseModel):
    """Where and when the farm POSTs a signed JSON body about the job (services/notify.py)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"url": "https://pipeline.example.com/hooks/render", "events": ["done", "failed"]}]})

    url: str = Field(max_length=2000, description="an http:// or https:// URL",
                     examples=["https://pipeline.example.com/hooks/render"])
    events: list[Literal["done", "failed", "cancelled", "frame_done"]] = Field(
        default_factory=lambda: ["done", "failed", "cancelled"], min_length=1,
        description="which to send: the job done, failed or cancelled, and (optionally) each frame done",
        examples=[["done", "failed", "frame_done"]])

    @field_validator("url")
    @classmethod
    def _http_url(cls, value: str) -> str:
        parts = urlsplit(value)
        if parts.scheme not in ("http", "https") or not parts.hostname:
            raise ValueError(f"{value!r} is not an http(s) URL; give e.g. https://pipeline.example.com/hooks/render")
        return value


class JobCreate(RenderSpec):
    """The ``spec`` form field of ``POST /jobs`` (JSON): the RenderSpec fields plus what makes a job.

    ``params`` are the scene's ``<default>`` values for every frame; ``per_frame``
    overrides some of them for single frames (``{"3": {"light": "2.5"}}``). The
    ``frame`` parameter is set from the frame number, when the scene declares it.
    """

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"frames": "1-24", "spp": 64, "resolution": [320, 180], "tile_size": 64,
         "guiding": {"preset": "relay"}, "params": {"max_depth": "8"}}]})

    # validate_default: the default "1" goes through the parser like a given value (it was left a
    # string, and a spec without frames failed with a 500 when the job was stored).
    frames: str | int | list[int] = Field("1", validate_default=True,
                                          description='"1-24", "1-24:2", "1,3,5", 7 or [1, 2, 5]; default: frame 1')
    params: dict[str, ParamValue] = Field(default_factory=dict, description="scene <default> values")
    per_frame: dict[int, dict[str, ParamValue]] = Field(default_factory=dict,
                                                        description="per-frame overrides of params")
    half: bool | None = Field(None, description="true: the colour channels as half floats, false: float32; "
                                                "default: the film's component_format (hdrfilm's float16)")
    compression: Literal[tuple(COMPRESSIONS)] = Field(  # type: ignore[valid-type]
        "zip", description="the EXR's compression (OpenEXR's names; pxr24, b44(a), dwaa/b are lossy)")
    priority: Priority = Priority.normal
    seed: str | None = Field(None, max_length=200,
                             description="pixels are a function of (scene, spec, seed, frame); default: the job id")
    name: str | None = Field(None, max_length=200)
    after: list[Annotated[str, StringConstraints(pattern=r"^[A-Za-z0-9_-]{1,64}$")]] = Field(
        default_factory=list, max_length=100,
        description="ids of jobs this one runs after: it waits, queued, until they are all done, and fails "
                    "(naming it) if one of them fails or is cancelled",
        examples=[["6f1c2a9e3b7d4c50"]])
    requires: list[Annotated[str, StringConstraints(pattern=f"^{TAG.pattern}$")]] = Field(
        default_factory=list, max_length=16,
        description="worker tags its tiles need: only workers with all of them take them (pssfarm worker "
                    "--tags; a cuda_ad_rgb worker is gpu by itself)", examples=[["gpu"]])
    notify: NotifySpec | None = Field(None, description="a signed POST to this URL when the job ends (and per "
                                      "frame if asked); needs the farm's PSSFARM_NOTIFY_SECRET")

    @field_validator("frames", mode="after")
    @classmethod
    def _frames(cls, value) -> list[int]:
        return parse_frames(value)

    @field_validator("params", mode="after")
    @classmethod
    def _params(cls, value: dict[str, ParamValue]) -> dict[str, str]:
        if "frame" in value:
            raise ValueError("'frame' is set from the frame number of each frame; remove it from params "
                             "(use per_frame for other per-frame values)")
        return _stringify(value)

    @field_validator("per_frame", mode="after")
    @classmethod
    def _per_frame(cls, value: dict[int, dict[str, ParamValue]]) -> dict[int, dict[str, str]]:
        if any("frame" in v for v in value.values()):
            raise ValueError("'frame' is set from the frame number; remove it from per_frame")
        return {k: _stringify(v) for k, v in value.items()}

    @model_validator(mode="after")
    def _per_frame_in_frames(self) -> "JobCreate":
        extra = sorted(set(self.per_frame) - set(self.frames))
        if extra:
            raise ValueError(f"per_frame has frames {extra} that are not among the job's frames")
        return self

    def render_spec(self) -> RenderSpec:
        return RenderSpec(**self.model_dump(include=set(RenderSpec.model_fields)))


class FramePublic(BaseModel):
    frame: int
    status: FrameStatus
    width: int
    height: int
    tiles_done: int
    tiles_total: int
    # Relative URLs of the frame's files, once it is done.
    exr: str | None = None
    preview: str | None = None
    stats: str | None = None
    regions: str | None = Field(None, description="the guiding regions' statistics as columns (NumPy .npz)")
    denoised_preview: str | None = Field(None, description="the denoised layer's preview (jobs with denoise)")
    spp_map: str | None = Field(None, description="a heat map of each pixel's samples (jobs with noise_threshold)")


class FrameTilesPublic(BaseModel):
    frame: int
    status: FrameStatus
    width: int
    height: int
    tiles: list[TileProgress]


class SceneInfoPublic(BaseModel):
    sha256: str
    name: str
    entry: str
    loaded: dict | None = Field(None, description="what Mitsuba reported loading the scene at submit (first "
                                                  "frame): film_size, sensor, sensors, emitters, shapes")


class JobPublic(BaseModel):
    id: str
    name: str | None
    status: JobStatus
    error: str | None = Field(None, description="why the job failed")
    after: list[str] = Field(default_factory=list, description="the jobs it runs after",
                             examples=[["6f1c2a9e3b7d4c50"]])
    owner: str = Field("admin", description="the user who submitted it (admin: the farm's own token)",
                       examples=["alice"])
    requires: list[str] = Field(default_factory=list, description="the worker tags its tiles need",
                                examples=[["gpu"]])
    waiting_for_worker: str | None = Field(None, description="set while the job is active and no live worker "
                                           "has the tags it requires", examples=["waiting for a worker tagged gpu"])
    blocklist: list[str] = Field(default_factory=list, description="workers that stopped taking its tiles "
                                 "after failing them worker_blocklist_after times in a row",
                                 examples=[["render-07"]])
    notify: NotifySpec | None = Field(None, description="where the farm POSTs the job's events (as submitted)",
                                      examples=[{"url": "https://pipeline.example.com/hooks/render",
                                                 "events": ["done", "failed"]}])
    notifications: list[dict] = Field(default_factory=list, description=(
        "each notification delivery: event, frame, url, status (pending, delivered, failed), attempts, "
        "last_error, delivered_at, id (the X-Pssfarm-Delivery header)"), examples=[[
            {"event": "done", "frame": None, "url": "https://pipeline.example.com/hooks/render",
             "status": "delivered", "attempts": 3, "last_error": None, "delivered_at": 1798110000.5,
             "id": "0c9d6b0e2f4a4e1b"}]])
    waiting_on: list[str] = Field(default_factory=list, description="those of them not done yet: while any "
                                  "is, the job stays queued and none of its tiles is rendered",
                                  examples=[["6f1c2a9e3b7d4c50"]])
    held: str | None = Field(None, description="set while the job is held for its owner's cap "
                             "(max_running_jobs): it stays queued, none of its tiles queued, and starts when one "
                             "of the owner's rendering jobs ends, the owner's oldest held job first", examples=[
                                 "held: user alice has 2 jobs rendering, its most at once (max_running_jobs); "
                                 "it starts when one of them ends"])
    warning: str | None = Field(None, description="what holds the running job up now, e.g. a frame the farm's "
                                "full disk cannot take (its tiles are kept; it is written once there is space)",
                                examples=["frame 3 cannot be written: No space left on device in /data/jobs/..."])
    created_at: float
    started_at: float | None
    finished_at: float | None
    tiles_done: int
    tiles_total: int
    frames_done: int
    progress: float = Field(description="tiles done / tiles total")
    frames: list[FramePublic] = Field(description="one page of the job's frames, in order: frames_offset .. "
                                                  "+ frames_limit (query parameters of GET /jobs/{id})")
    frames_total: int = Field(description="frames in the job (the page may hold fewer)")
    frames_offset: int = Field(0, description="index of the page's first frame among the job's")
    frames_next_offset: int | None = Field(None, description="frames_offset of the next page, or null "
                                                             "when this page reaches the last frame")
    frames_by_status: dict[str, int] = Field(default_factory=dict, description="how many of the job's frames "
                                                                               "are in each status")
    errors: list[TileError] = Field(default_factory=list, description="the newest failed tile attempts")
    spec: RenderSpec
    params: dict[str, str]
    per_frame: dict[int, dict[str, str]]
    half: bool | None
    compression: str
    priority: Priority
    seed: str
    scene: SceneInfoPublic

    @classmethod
    def from_state(cls, state: JobState, frames_offset: int = 0,
                   frames_limit: int | None = DEFAULT_FRAMES_PAGE) -> "JobPublic":
        """The job with one page of its frames (all of them with ``frames_limit`` None): a job of
        10,000 frames is 1.3 MB of JSON whole, and a client following it needs the counts."""
        record = state.record
        end = len(state.frames) if frames_limit is None else min(len(state.frames), frames_offset + frames_limit)
        frames = []
        for f in state.frames[frames_offset:end]:
            width, height = record.sizes[f.frame]
            urls = {}
            if f.status == FrameStatus.done:
                base = f"/jobs/{record.id}/frames/{f.frame}"
                urls = {"exr": f"{base}.exr", "preview": f"{base}/preview.png", "stats": f"{base}/stats",
                        "regions": f"{base}/regions.npz"}
                if record.spec.denoise:
                    urls["denoised_preview"] = f"{base}/denoised.png"
                if record.spec.noise_threshold is not None:
                    urls["spp_map"] = f"{base}/spp.png"
            frames.append(FramePublic(frame=f.frame, status=f.status, width=width, height=height,
                                      tiles_done=f.tiles_done, tiles_total=f.tiles_total, **urls))
        return cls(
            id=record.id, name=record.name, status=state.status, error=state.error, warning=state.warning,
            after=record.after, waiting_on=state.waiting_on, held=state.held, notify=record.notify,
            requires=record.requires, blocklist=state.blocklist, owner=record.owner,
            notifications=state.notifications,
            created_at=record.created_at, started_at=state.started_at, finished_at=state.finished_at,
            tiles_done=state.tiles_done, tiles_total=state.tiles_total, frames_done=state.frames_done,
            progress=state.tiles_done / state.tiles_total if state.tiles_total else 0.0,
            frames=frames, frames_total=len(state.frames), frames_offset=frames_offset,
            frames_next_offset=end if end < len(state.frames) else None,
            frames_by_status=state.frames_by_status(), errors=state.errors, spec=record.spec, params=record.params,
            per_frame=record.per_frame, half=record.half, compression=record.compression,
            priority=record.priority, seed=record.seed,
            scene=SceneInfoPublic(sha256=record.scene.sha256, name=record.scene.name, entry=record.scene.entry,
                                  loaded=record.scene_report),
        )


class WorkerPublic(BaseModel):
    name: str
    host: str
    pid: int
    status: str = Field(description="idle, rendering, stopping or stopped")
    variant: str
    threads: int
    cores: int | None = Field(None, description="the host's CPU count (a worker of threads 0 uses them all)")
    tiles_done: int
    started_at: float
    last_seen: float
    job: str | None = None
    frame: int | None = None
    tile: int | None = None
    tile_started_at: float | None = None
    tags: list[str] = Field(default_factory=list, description="its tags (pssfarm worker --tags)",
                            examples=[["gpu", "highmem"]])
    samples_done: int = Field(0, description="samples of the tiles it rendered that were accepted")
    render_seconds: float = Field(0.0, description="seconds those tiles took")

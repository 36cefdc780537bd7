"""The pssfarm HTTP API: ``create_app(settings)`` builds it; it only wires routers.

Run it with ``pssfarm api`` (uvicorn). OpenAPI docs are at ``/docs``, the web monitor at ``/``;
every route but ``/healthz``, the monitor's page and the docs themselves needs the bearer token.
"""

from __future__ import annotations

import logging
from contextlib import asynccontextmanager

import redis
from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse

from api.routes import health, jobs, metrics, monitor, users, workers
from api.routes.health import REDIS_RETRY_AFTER_S
from api.schemas import JobCreate
from api.status_cache import StatusCache
from api.upload_limits import UploadLimits
from services.farm import Farm
from services.outages import redis_outage, unless_redis_full
from services.settings import Settings, get_settings


log = logging.getLogger("pssfarm.api")


class MissingToken(RuntimeError):
    pass


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or get_settings()
    if not settings.api_token:
        raise MissingToken("PSSFARM_API_TOKEN is not set: the API refuses to run without a bearer token. "
                           "Set it (e.g. PSSFARM_API_TOKEN=$(openssl rand -hex 24)) or use `pssfarm up`, "
                           "which makes one")
    farm = Farm.from_settings(settings)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        # (app.state.farm, the one every route uses, not this function's: a test may replace it.)
        # Fails early, with Redis's error, when Redis is unreachable; starts when it is only full.
        unless_redis_full(app.state.farm.queue.ensure_groups, log)
        yield
        app.state.farm.close()

    app = FastAPI(title="pssfarm", version="0.1.0", lifespan=lifespan,
                  description="A render farm for Mitsuba 3 scenes with primary sample space path guiding.")
    app.state.farm = farm
    app.state.status_cache = StatusCache(settings.api_status_cache_s)

    @app.exception_handler(redis.ConnectionError)
    @app.exception_handler(redis.TimeoutError)
    @app.exception_handler(redis.exceptions.OutOfMemoryError)
    async def redis_unreachable(request: Request, exc: redis.RedisError) -> JSONResponse:
        # Every route needs Redis: while it is down (restarting, say) or full (at its maxmemory) a
        # client should retry, not read a 500. Nothing was accepted: a submit is all-or-nothing in
        # Redis (a scene stored without its job is swept as garbage).
        return JSONResponse(status_code=503, headers={"Retry-After": str(REDIS_RETRY_AFTER_S)},
                            content={"detail": f"{redis_outage(exc)}; retry in {REDIS_RETRY_AFTER_S} s"})
    app.add_middleware(UploadLimits, max_concurrent=settings.max_concurrent_uploads,
                       wait_s=settings.upload_wait_s)
    app.include_router(health.router)
    app.include_router(jobs.router)
    app.include_router(workers.router)
    app.include_router(users.router)
    app.include_router(metrics.router)
    app.include_router(monitor.router)
    app.mount("/monitor", monitor.static_files, name="monitor")
    _document_job_spec(app)
    return app


def _document_job_spec(app: FastAPI) -> None:
    """Put JobCreate (the JSON in ``POST /jobs``'s ``spec`` form field) among the OpenAPI page's
    schemas: FastAPI sees only a string there, so its fields, descriptions and examples would be
    missing from the docs otherwise."""
    make_openapi = app.openapi

    def openapi() -> dict:
        if app.openapi_schema is None:
            schema = make_openapi()
            job_create = JobCreate.model_json_schema(ref_template="#/components/schemas/{model}")
            for name, definition in job_create.pop("$defs", {}).items():
                schema["components"]["schemas"].setdefault(name, definition)
            schema["components"]["schemas"]["JobCreate"] = job_create
        return app.openapi_schema

    app.openapi = openapi

"""``/``: the web monitor (api/monitor/), a static page that talks to the API with the token
the user enters; the page and its script need no token (they hold no data)."""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles

MONITOR_DIR = Path(__file__).resolve().parents[1] / "monitor"

#: Everything the page loads comes from the farm itself; images are blob: URLs of fetched files.
CONTENT_SECURITY_POLICY = ("default-src 'self'; img-src 'self' blob:; script-src 'self'; style-src 'self'; "
                           "connect-src 'self'; object-src 'none'; frame-ancestors 'none'; base-uri 'none'")

router = APIRouter(tags=["monitor"], include_in_schema=False)


@router.get("/")
def monitor_page() -> FileResponse:
    return FileResponse(MONITOR_DIR / "index.html", media_type="text/html",
                        headers={"Content-Security-Policy": CONTENT_SECURITY_POLICY, "Cache-Control": "no-cache",
                                 "X-Content-Type-Options": "nosniff", "Referrer-Policy": "no-referrer"})


#: The page's script and style sheet, under /monitor/.
static_files = StaticFiles(directory=MONITOR_DIR)

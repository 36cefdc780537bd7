"""The web monitor in a real browser (Debian's chromium, driven by Playwright) against a real
`pssfarm up`: log in, submit a job from the page, watch its tiles turn done, see the preview and
the heat maps, cancel a second job and resubmit it.

Skips, saying why, where chromium or Playwright is missing (`make setup` installs both on
Debian). With PSSFARM_MONITOR_SCREENSHOT=PATH it saves the job page there (docs/monitor.png is
made so)."""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

import httpx
import pytest

from tests.conftest import start_up

DOOR_GAP = Path(__file__).resolve().parents[2] / "scenes" / "door-gap" / "scene.xml"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
SMALL_JOB = {"frames": "1", "spp": 16, "resolution": [96, 54], "tile_size": 16, "name": "from the monitor"}
SMALL_JOB_TILES = 6 * 4
# (The farm preset: no learning pass before its first tile, whose preview the test waits for.)
LONG_JOB = {"frames": "1-3", "spp": 4096, "resolution": [160, 90], "tile_size": 32, "name": "to cancel",
            "guiding": {"preset": "farm"}}

playwright_api = pytest.importorskip("playwright.sync_api", reason="Playwright for Python is not installed: "
                                     "pip install playwright (make setup does)")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="no chromium on PATH: apt-get install chromium "
                                                         "(make setup does it on Debian)")


@pytest.fixture
def farm(tmp_path):
    up = start_up(tmp_path, workers=1)
    yield up
    up.stop()


@pytest.fixture
def browser():
    with playwright_api.sync_playwright() as p:
        # (--no-sandbox: the tests may run as root, where chromium's sandbox refuses to start.)
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=["--no-sandbox"])
        yield browser
        browser.close()


def submit_from_page(page, spec: dict) -> str:
    """Fill the overview's submit form; returns the new job's id from the page it opens."""
    page.goto(page.url.split("#")[0] + "#/")
    page.set_input_files("#submit-scene", str(DOOR_GAP))
    page.fill("#submit-spec", json.dumps(spec))
    page.click("#submit-form button[type=submit]")
    page.wait_for_url(re.compile(r"#/jobs/[0-9a-f]+$"), timeout=30_000)
    return page.url.rsplit("/", 1)[1]


def test_the_monitor_follows_a_job_to_its_preview_and_cancels_another(farm, browser, tmp_path):
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    problems: list[str] = []  # console errors (a CSP violation is one) and uncaught exceptions
    page.on("console", lambda m: problems.append(m.text) if m.type == "error" and
            not m.text.startswith("Failed to load resource") else None)  # (those are in `refused`)
    page.on("pageerror", lambda e: problems.append(str(e)))
    refused: list[tuple[int, str, str]] = []  # every answer of 400 or more the page got
    page.on("response", lambda r: refused.append((r.status, r.request.method, r.url.removeprefix(farm.url)))
            if r.status >= 400 else None)

    # The token: a wrong one is refused with a message; the right one opens the overview.
    page.goto(farm.url + "/")
    page.fill("#token", "not-the-token")
    page.click("#login-form button")
    playwright_api.expect(page.locator("#login-error")).to_contain_text("refused the token")
    page.fill("#token", farm.token)
    page.click("#login-form button")
    playwright_api.expect(page.locator("#overview")).to_be_visible()
    assert page.evaluate("sessionStorage.getItem('pssfarm-token')") == farm.token
    playwright_api.expect(page.locator("#workers tbody tr")).to_have_count(1, timeout=60_000)

    # A bad spec: the API's own message on the page, nothing submitted.
    page.set_input_files("#submit-scene", str(DOOR_GAP))
    page.fill("#submit-spec", json.dumps({"spp": 0}))
    page.click("#submit-form button[type=submit]")
    playwright_api.expect(page.locator("#submit-error")).to_contain_text("spec.spp")

    # A job from the page: its 24 tiles turn done, then the preview and the heat maps appear.
    job_id = submit_from_page(page, SMALL_JOB)
    playwright_api.expect(page.locator("#job-title")).to_have_text("from the monitor")
    tiles = page.locator("#tile-grid .tile")
    playwright_api.expect(tiles).to_have_count(SMALL_JOB_TILES, timeout=30_000)
    # (The frame's guide is learnt before any tile renders: the grid is first seen not done, then
    # turns done from the job's events, with no reload.)
    not_done = page.locator('#tile-grid .tile[data-status="queued"], #tile-grid .tile[data-status="rendering"]')
    assert not_done.count() > 0
    playwright_api.expect(page.locator('#tile-grid .tile[data-status="done"]')).to_have_count(SMALL_JOB_TILES,
                                                                                          timeout=180_000)
    playwright_api.expect(page.locator("#job-status")).to_have_text("done", timeout=60_000)
    playwright_api.expect(page.locator("#preview-box")).to_be_visible()
    # (Not page.wait_for_function: its polling evaluates a string in the page, which the page's
    # CSP refuses, 'unsafe-eval' being off; the expectation reads the property from outside.)
    playwright_api.expect(page.locator("#preview")).to_have_js_property("naturalWidth", 96, timeout=30_000)
    playwright_api.expect(page.locator("#map-legend")).to_contain_text("regions")
    if os.environ.get("PSSFARM_MONITOR_SCREENSHOT"):
        page.screenshot(path=os.environ["PSSFARM_MONITOR_SCREENSHOT"], full_page=True)
    assert int(page.locator("#map").get_attribute("data-cells")) == SMALL_JOB_TILES  # a 16x16 region a tile
    page.select_option("#map-choice", "regions:sampler")
    playwright_api.expect(page.locator("#map-legend")).to_contain_text("regions")
    page.select_option("#map-choice", "tiles:render_s")
    playwright_api.expect(page.locator("#map-legend")).to_contain_text(f"{SMALL_JOB_TILES} tiles: from")
    # The EXR link downloads the frame with the token.
    with page.expect_download() as download:
        page.click("#exr-link")
    saved = tmp_path / "frame.exr"
    download.value.save_as(saved)
    assert saved.read_bytes()[:4] == b"\x76\x2f\x31\x01"  # OpenEXR's magic number

    # A long job: cancelled from its page, then resubmitted as a new job, cancelled too.
    long_id = submit_from_page(page, LONG_JOB)
    playwright_api.expect(page.locator("#frames button")).to_have_count(3)
    # Its preview fills in tile by tile while it renders (GET .../frames/1/preview).
    playwright_api.expect(page.locator("#preview")).to_have_attribute("data-live-tiles", re.compile(r"^[1-9]"),
                                                                      timeout=60_000)
    assert page.locator("#preview-box").is_visible()
    page.click("#job-cancel")
    playwright_api.expect(page.locator("#job-status")).to_have_text("cancelled", timeout=30_000)
    assert page.locator("#job-cancel").is_disabled()
    page.click("#job-resubmit")
    page.wait_for_url(re.compile(rf"#/jobs/(?!{long_id})[0-9a-f]+$"), timeout=30_000)
    again_id = page.url.rsplit("/", 1)[1]
    playwright_api.expect(page.locator("#job-title")).to_have_text("to cancel")
    # A job after it waits, and says so; cancelling what it waits for fails it, naming that job.
    waiting_id = submit_from_page(page, {**SMALL_JOB, "after": [again_id], "name": "waits"})
    playwright_api.expect(page.locator("#job-waiting")).to_have_text(f"waiting for job {again_id} to be done")
    page.goto(page.url.split("#")[0] + f"#/jobs/{again_id}")
    playwright_api.expect(page.locator("#job-title")).to_have_text("to cancel")
    page.click("#job-cancel")
    playwright_api.expect(page.locator("#job-status")).to_have_text("cancelled", timeout=30_000)
    page.goto(page.url.split("#")[0] + f"#/jobs/{waiting_id}")
    playwright_api.expect(page.locator("#job-status")).to_have_text("failed", timeout=30_000)
    playwright_api.expect(page.locator("#job-error")).to_contain_text(f"job {again_id}, which it runs after")

    # The overview lists the four jobs, newest first, with their statuses.
    page.click("a.brand")
    rows = page.locator("#jobs tbody tr")
    playwright_api.expect(rows).to_have_count(4)
    assert [rows.nth(i).get_attribute("data-job") for i in range(4)] == [waiting_id, again_id, long_id, job_id]
    playwright_api.expect(rows.nth(3).locator(".status")).to_have_text("done")
    with httpx.Client(base_url=farm.url, headers={"Authorization": f"Bearer {farm.token}"}) as api:
        assert api.get(f"/jobs/{again_id}").json()["seed"] == api.get(f"/jobs/{long_id}").json()["seed"]

    playwright_api.expect(rows.nth(0).locator(".owner")).to_have_text("admin")

    # Forgetting the token asks for it again.
    page.click("#sign-out")
    playwright_api.expect(page.locator("#login")).to_be_visible()
    assert page.evaluate("sessionStorage.getItem('pssfarm-token')") is None

    # A user of the submit role sees only its own jobs, with its name on them.
    with httpx.Client(base_url=farm.url, headers={"Authorization": f"Bearer {farm.token}"}) as api:
        alice = api.post("/users", json={"name": "alice", "role": "submit"}).json()["token"]
    page.fill("#token", alice)
    page.click("#login-form button")
    playwright_api.expect(page.locator("#overview")).to_be_visible()
    playwright_api.expect(page.locator("#jobs-empty")).to_be_visible()  # the admin's four are not hers
    hers = submit_from_page(page, {**SMALL_JOB, "name": "alice's"})
    page.click("a.brand")
    playwright_api.expect(rows).to_have_count(1)
    assert rows.nth(0).get_attribute("data-job") == hers
    playwright_api.expect(rows.nth(0).locator(".owner")).to_have_text("alice")
    page.click("#sign-out")
    assert problems == []
    # Only the two refusals the test asked for: the wrong token and the bad spec.
    assert refused == [(401, "GET", "/jobs?limit=1"), (422, "POST", "/jobs")]

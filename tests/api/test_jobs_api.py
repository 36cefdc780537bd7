"""The HTTP API under real uvicorn, without workers: auth, validation messages, job bookkeeping."""

from __future__ import annotations

import io
import time
import json
import zipfile
from pathlib import Path

import httpx
import numpy as np
import pytest

from tests.conftest import ApiServer, start_redis
from tests.services.test_scene_store import make_zip

DOOR_GAP = Path(__file__).resolve().parents[2] / "scenes" / "door-gap" / "scene.xml"
TOKEN = {"Authorization": "Bearer test-token"}
SPEC = {"frames": "1-2", "spp": 8, "resolution": [32, 18], "tile_size": 16}


@pytest.fixture
def api(redis_url, make_settings):
    with ApiServer(make_settings(redis_url)) as server:
        with httpx.Client(base_url=server.url, headers=TOKEN, timeout=10) as client:
            yield client


def submit(client, spec=SPEC, scene=None, timeout: float | None = None):
    scene = scene or ("scene.xml", DOOR_GAP.read_bytes())
    extra = {} if timeout is None else {"timeout": timeout}
    return client.post("/jobs", files={"scene": scene}, data={"spec": json.dumps(spec)}, **extra)


def test_everything_but_healthz_needs_the_token(api):
    assert api.get("/healthz", headers={"Authorization": ""}).json() == {"status": "ok"}
    for method, path in [("GET", "/jobs"), ("POST", "/jobs"), ("GET", "/jobs/x"), ("GET", "/workers"),
                         ("GET", "/metrics"), ("POST", "/jobs/x/cancel"), ("GET", "/jobs/x/events"),
                         ("POST", "/jobs/x/resubmit"), ("GET", "/jobs/x/frames/1/tiles"),
                         ("GET", "/jobs/x/frames/1/maps")]:
        for headers in ({"Authorization": ""}, {"Authorization": "Bearer wrong"}):
            response = api.request(method, path, headers=headers)
            assert response.status_code == 401, (method, path)
            assert "bearer token" in response.json()["detail"]
    assert api.get("/docs").status_code == 200


def test_submit_queues_the_tiles_of_every_frame(api):
    response = submit(api, {**SPEC, "params": {"max_depth": 6}, "per_frame": {"2": {"max_depth": "4"}},
                            "priority": "high", "guiding": {"guide_prob": 0.25}})
    assert response.status_code == 201, response.text
    job = response.json()
    assert job["status"] == "queued" and job["tiles_total"] == 8 and job["tiles_done"] == 0
    assert [(f["frame"], f["width"], f["height"], f["tiles_total"]) for f in job["frames"]] == \
        [(1, 32, 18, 4), (2, 32, 18, 4)]
    assert job["params"] == {"max_depth": "6"} and job["per_frame"] == {"2": {"max_depth": "4"}}
    assert job["spec"]["guiding"]["expert"]["trees"]["guide_prob"] == 0.25 and job["seed"] == job["id"]
    assert api.get(f"/jobs/{job['id']}").json()["id"] == job["id"]
    assert [j["id"] for j in api.get("/jobs").json()] == [job["id"]]
    assert api.get("/jobs", params={"status": "done"}).json() == []
    # Not rendered yet: the frame files say so.
    response = api.get(f"/jobs/{job['id']}/frames/1.exr")
    assert response.status_code == 404 and "not rendered yet (queued, 0/4 tiles)" in response.json()["detail"]
    assert "has no frame 9" in api.get(f"/jobs/{job['id']}/frames/9/stats").json()["detail"]
    metrics = api.get("/metrics").text
    assert 'pssfarm_jobs{status="queued"} 1.0' in metrics and 'pssfarm_tasks_waiting{lane="high"} 8.0' in metrics


def test_a_retried_submit_with_its_idempotency_key_gets_the_job_it_made_not_a_second(api, redis_url):
    import redis

    key = {"Idempotency-Key": "retry-7f3a9c21"}
    first = api.post("/jobs", files={"scene": ("scene.xml", DOOR_GAP.read_bytes())},
                     data={"spec": json.dumps(SPEC)}, headers=key)
    again = api.post("/jobs", files={"scene": ("scene.xml", DOOR_GAP.read_bytes())},
                     data={"spec": json.dumps(SPEC)}, headers=key)
    assert (first.status_code, again.status_code) == (201, 200), again.text
    assert again.json()["id"] == first.json()["id"] and len(api.get("/jobs").json()) == 1
    # The job's tiles were queued once.
    r = redis.Redis.from_url(redis_url)
    assert sum(r.xlen(k) for k in r.keys("pssfarm:tasks:*")) == first.json()["tiles_total"]
    other_scene = api.post("/jobs", files={"scene": ("scene.xml", DOOR_GAP.read_bytes() + b"\n")},
                           data={"spec": json.dumps(SPEC)}, headers=key)
    assert other_scene.status_code == 409 and "another scene" in other_scene.json()["detail"]
    bad = api.post("/jobs", files={"scene": ("scene.xml", DOOR_GAP.read_bytes())},
                   data={"spec": json.dumps(SPEC)}, headers={"Idempotency-Key": "has spaces in it"})
    assert bad.status_code == 422 and "Idempotency-Key" in bad.text
    new = submit(api)  # no key: a new job each time
    assert new.status_code == 201 and len(api.get("/jobs").json()) == 2


def test_two_creates_racing_with_one_key_make_one_job(redis_url, make_settings):
    """JobStore.create's WATCH: the loser of the race returns the winner's job."""
    import threading

    from services.farm import Farm
    from tests.services.farm_helpers import make_record

    farm = Farm.from_settings(make_settings(redis_url))
    records = [make_record().model_copy(update={"id": f"job-{i}"}) for i in range(8)]
    made: list[str] = []
    threads = [threading.Thread(target=lambda rec=rec: made.append(farm.jobs.create(rec, farm.queue, "race-key-1").record.id))
               for rec in records]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(set(made)) == 1 and len(made) == 8
    assert [s.record.id for s in farm.jobs.list()] == made[:1]
    farm.close()


def test_film_size_comes_from_the_scene_and_its_params(api):
    job = submit(api, {"frames": [3], "spp": 4, "params": {"resx": "48", "resy": "27"}}).json()
    assert (job["frames"][0]["width"], job["frames"][0]["height"]) == (48, 27)


def test_any_resolution_is_accepted_but_not_one_that_resizes_a_cropped_film(api):
    """``resolution`` sets the film's width and height (a square frame of a 16:9 film is fine);
    a film that renders a crop window cannot be resized: 422 naming spec.resolution."""
    response = submit(api, {**SPEC, "resolution": [32, 32]})
    assert response.status_code == 201, response.text
    assert api.get(f"/jobs/{response.json()['id']}").json()["frames_total"] == 2
    cropped = DOOR_GAP.read_text().replace('            <rfilter type="box"/>', """            <rfilter type="box"/>
            <integer name="crop_offset_x" value="8"/><integer name="crop_offset_y" value="4"/>
            <integer name="crop_width" value="16"/><integer name="crop_height" value="8"/>""")
    response = submit(api, {**SPEC, "resolution": [32, 32]}, scene=("scene.xml", cropped.encode()))
    assert response.status_code == 422
    assert "spec.resolution 32x32 cannot resize a film that renders a crop window (16x8 at 8,4" in response.json()["detail"]
    assert submit(api, {**SPEC, "resolution": None}, scene=("scene.xml", cropped.encode())).status_code == 201


@pytest.mark.parametrize("spec, status, message", [
    ("{not json", 422, "spec is not valid JSON"),
    ({**SPEC, "spp": 0}, 422, "spec.spp: Input should be greater than or equal to 1"),
    ({**SPEC, "colour": "red"}, 422, "spec.colour: Extra inputs are not permitted"),
    ({**SPEC, "frames": "5-1"}, 422, "the range must go up"),
    ({**SPEC, "guiding": {"guide_prob": 1.5}}, 422, "spec.guiding.expert.trees.guide_prob: Input should be less than 1"),
    ({**SPEC, "guiding": {"expert": {"trees": {"guide_prob": 1.5}}}}, 422,
     "spec.guiding.expert.trees.guide_prob: Input should be less than 1"),
    ({**SPEC, "guiding": {"expert": {"world": {"alfa": 0.4}}}}, 422, "expert.world.alfa is not a guiding knob"),
    ({**SPEC, "params": {"frame": "3"}}, 422, "'frame' is set from the frame number"),
    ({**SPEC, "params": {"exposure": "2"}}, 422, "params ['exposure'] are not parameters of scene.xml"),
    ({**SPEC, "per_frame": {"7": {"spp": "2"}}}, 422, "per_frame has frames [7]"),
    ({**SPEC, "resolution": [0, 10]}, 422, "resolution (0, 10) is out of range"),
    ({**SPEC, "priority": "urgent"}, 422, "spec.priority: Input should be 'high', 'normal' or 'low'"),
    ({**SPEC, "compression": "lzw"}, 422, "spec.compression: Input should be 'none', 'rle', 'zips', 'zip'"),
    ({**SPEC, "frames": [2 ** 31]}, 422, "frame numbers must be <= 2147483647"),
])
def test_bad_specs_say_what_is_wrong(api, spec, status, message):
    if isinstance(spec, dict):
        response = submit(api, spec)
    else:  # not JSON at all
        response = api.post("/jobs", files={"scene": ("scene.xml", DOOR_GAP.read_bytes())}, data={"spec": spec})
    assert response.status_code == status, response.text
    assert message in response.json()["detail"]
    assert api.get("/jobs").json() == []  # nothing half-created


def test_bad_scenes_are_refused_with_400(api):
    evil = io.BytesIO()
    with zipfile.ZipFile(evil, "w") as archive:
        archive.writestr("../../scene.xml", DOOR_GAP.read_bytes())
    for scene, message in [(("scene.zip", evil.getvalue()), "absolute path or '..'"),
                           (("notes.txt", b"hello"), "neither a Mitsuba scene"),
                           (("scene.xml", b"<scene><oops"), "not well-formed XML")]:
        response = submit(api, SPEC, scene)
        assert response.status_code == 400 and message in response.json()["detail"], response.text


def test_cancel_then_cancel_again(api):
    job = submit(api).json()
    response = api.post(f"/jobs/{job['id']}/cancel")
    assert response.status_code == 200 and response.json()["status"] == "cancelled"
    again = api.post(f"/jobs/{job['id']}/cancel")
    assert again.status_code == 409 and "cancelled already" in again.json()["detail"]
    assert api.post("/jobs/nope/cancel").status_code == 404
    # The event stream of an ended job: its state, then the end.
    with api.stream("GET", f"/jobs/{job['id']}/events") as events:
        lines = [line for line in events.iter_lines() if line]
    assert lines[0] == "event: progress" and lines[2] == "event: end"
    assert json.loads(lines[3].removeprefix("data: "))["status"] == "cancelled"


def test_workers_is_empty_without_workers(api):
    assert api.get("/workers").json() == []


def test_scenes_that_read_host_files_are_refused_at_submit(api):
    # Every form a job could use to make a worker read /etc/passwd: a literal, a <default>, the
    # job's own params, the spectrum attribute, an included file; the 400 names element and value.
    door = DOOR_GAP.read_text()
    texture = '<shape type="ply"><string name="filename" value="{}"/></shape></scene>'
    cases = [
        ({"scene.xml": door.replace("</scene>", texture.format("/etc/passwd"))}, {}, "/etc/passwd"),
        ({"scene.xml": door.replace("</scene>", '<default name="m" value="/etc/passwd"/>'
                                    + texture.format("$m"))}, {}, "/etc/passwd"),
        ({"scene.xml": door.replace("</scene>", '<default name="m" value="x.ply"/>' + texture.format("$m")),
          "x.ply": b"ply"}, {"m": "/etc/passwd"}, "/etc/passwd"),
        ({"scene.xml": door.replace("</scene>", '<bsdf type="diffuse"><spectrum name="reflectance" '
                                    'filename="/etc/passwd"/></bsdf></scene>')}, {}, "<spectrum"),
        ({"scene.xml": door.replace("</scene>", '<include filename="part.xml"/></scene>'),
          "part.xml": '<scene version="3.0.0"><shape type="ply"><string name="filename" '
                      'value="../../etc/passwd"/></shape></scene>'}, {}, "part.xml"),
    ]
    for files, params, words in cases:
        data = make_zip({k: v.encode() if isinstance(v, str) else v for k, v in files.items()})
        response = submit(api, {**SPEC, "params": params}, ("scene.zip", data))
        assert response.status_code == 400, response.text
        detail = response.json()["detail"]
        assert words in detail, detail
        assert "not in the upload" in detail or "absolute path" in detail, detail
        assert "root:" not in detail  # never a line of the file itself
    assert api.get("/jobs").json() == []  # nothing queued


def test_scenes_mitsuba_cannot_load_are_refused_at_submit_with_its_message(api):
    # Loaded at submit in a child process (services.scene_probe), with every frame's params:
    # what a worker would fail on is a 400 now, with Mitsuba's own words, and nothing is queued.
    import re

    door = DOOR_GAP.read_text()
    no_sensor = re.sub(r"<sensor.*?</sensor>", "", door, flags=re.S)
    cases = [
        (door.replace("</scene>", '<shape type="sphere"><bsdf type="no_such_bsdf"/></shape></scene>'), {},
         "no_such_bsdf"),
        (door, {"resx": "wide"}, "wide"),                  # an integer parameter given a word
        (no_sensor, {}, "no sensor"),
    ]
    for text, params, words in cases:
        response = submit(api, {**SPEC, "resolution": None, "params": params}, ("scene.xml", text.encode()))
        assert response.status_code == 400, response.text
        detail = response.json()["detail"]
        assert words in detail and "pssfarm-probe-" not in detail, detail
    assert api.get("/jobs").json() == []
    # A scene that loads: what Mitsuba reported is kept with the job.
    job = submit(api, {**SPEC, "resolution": None, "params": {"resx": "48", "resy": "27"}}).json()
    loaded = job["scene"]["loaded"]
    assert loaded["film_size"] == [48, 27] and loaded["emitters"] >= 1 and loaded["sensors"] == 1, loaded


def test_a_spec_without_frames_or_no_spec_at_all_renders_frame_1(api):
    # The documented default (frames "1"), whether the spec leaves frames out or is not sent.
    for response in (submit(api, {"spp": 4, "resolution": [32, 18], "tile_size": 16}),
                     api.post("/jobs", files={"scene": ("scene.xml", DOOR_GAP.read_bytes())})):
        assert response.status_code == 201, response.text
        job = response.json()
        assert [f["frame"] for f in job["frames"]] == [1]
    assert submit(api, {}).status_code == 201


def test_with_redis_unreachable_every_endpoint_answers_503_with_retry_after(make_settings, tmp_path):
    url, process = start_redis(tmp_path / "redis-to-kill")
    try:
        with ApiServer(make_settings(url)) as server, \
                httpx.Client(base_url=server.url, headers=TOKEN, timeout=30) as client:
            assert submit(client).status_code == 201  # up: accepted
            process.kill()
            process.wait(10)
            responses = [client.get("/healthz"), client.get("/jobs"), client.get("/jobs/some-id"),
                         client.get("/workers"), client.get("/metrics"), client.post("/jobs/some-id/cancel"),
                         submit(client)]
            for response in responses:
                assert response.status_code == 503, (response.request.url, response.text)
                assert int(response.headers["Retry-After"]) > 0
                assert "Redis" in response.json()["detail"]
    finally:
        if process.poll() is None:
            process.kill()


@pytest.mark.serial  # asserts on wall-clock time: run alone (Makefile)
def test_a_job_of_billions_of_tiles_is_refused_before_anything_is_built(api):
    # 10,000 frames of 16384x9216 in 8-pixel tiles: 23.6 billion tiles, counted, never built.
    start = time.monotonic()
    response = submit(api, {"frames": "1-10000", "resolution": [16384, 9216], "tile_size": 8})
    assert response.status_code == 422
    assert "23592960000 tiles; at most 200000" in response.json()["detail"]
    assert time.monotonic() - start < 2.0
    assert api.get("/jobs").json() == []  # nothing was accepted


@pytest.mark.serial  # asserts on wall-clock time: run alone (Makefile)
def test_a_job_of_ten_thousand_frames_lists_its_frames_a_page_at_a_time(api):
    """GET /jobs/{id} holds one page of frames (1000 unless asked), with the counts of all; the
    pages together are every frame once, in order. The job's whole JSON is 1.26 MB, a page
    126 KB (benchmarks/experiments/job_page_size.py)."""
    # (Each of the 10,000 frames sets another `frame` parameter, which reaches no file name: the
    # scene's files are checked once, not 10,000 times, 8 s before. The timeout is generous.)
    response = submit(api, {"frames": "1-10000", "spp": 1, "resolution": [32, 18], "tile_size": 32}, timeout=60)
    assert response.status_code == 201, response.text
    job = response.json()
    assert job["frames_total"] == 10_000 and len(job["frames"]) == 1000 and job["frames_next_offset"] == 1000
    assert job["frames_by_status"] == {"queued": 10_000} and job["tiles_total"] == 10_000
    start = time.monotonic()
    page = api.get(f"/jobs/{job['id']}")
    elapsed = time.monotonic() - start
    assert page.status_code == 200 and len(page.content) < 250_000, len(page.content)
    assert elapsed < 1.0, elapsed
    last = api.get(f"/jobs/{job['id']}", params={"frames_offset": 9500, "frames_limit": 1000}).json()
    assert [f["frame"] for f in last["frames"]] == list(range(9501, 10_001))
    assert last["frames_offset"] == 9500 and last["frames_next_offset"] is None
    # The client walks the pages: every frame once, in order.
    from services.client import FarmClient
    with FarmClient(str(api.base_url), TOKEN["Authorization"].split()[-1]) as client:
        assert [f["frame"] for f in client.frames(job["id"])] == list(range(1, 10_001))
    # Bad pages are refused with what to change; the list shows each job's first 100 frames.
    for params in ({"frames_offset": 10_001}, {"frames_limit": 10_001}, {"frames_offset": -1}):
        bad = api.get(f"/jobs/{job['id']}", params=params)
        assert bad.status_code == 422, (params, bad.text)
    assert api.get(f"/jobs/{job['id']}", params={"frames_offset": 10_000}).json()["frames"] == []
    listed = api.get("/jobs").json()
    assert len(listed[0]["frames"]) == 100 and listed[0]["frames_total"] == 10_000
    # Its event stream sends every frame's status once, then only the counts and the changes:
    # the event after a cancel (which changes no frame's status) is a few hundred bytes.
    with api.stream("GET", f"/jobs/{job['id']}/events") as events:
        lines = events.iter_lines()
        assert next(lines) == "event: progress"
        first = json.loads(next(lines).removeprefix("data: "))
        # (A generous timeout: under make test's coverage tracing the stream's 10,000-frame events
        # share the API's process with the cancel, which took over httpx's default 5 s once.)
        with httpx.Client(base_url=api.base_url, headers=TOKEN, timeout=30) as other:
            assert other.post(f"/jobs/{job['id']}/cancel").status_code == 200
        rest = [line for line in lines if line]
    assert len(first["frames"]) == 10_000 and first["frames_total"] == 10_000
    assert len(first["tiles"]) == 10_000 and first["tiles"]["1"][0] == 0  # [done, total] of every frame
    assert first["tiles"]["1"][1] == job["tiles_total"] // 10_000
    assert rest[0] == "event: progress" and rest[2] == "event: end"
    after, end = (json.loads(line.removeprefix("data: ")) for line in (rest[1], rest[3]))
    assert after["status"] == "cancelled" and after["frames"] == {} and after["tiles"] == {} and len(rest[1]) < 1000
    assert end["frames"] == {} and sum(end["frames_by_status"].values()) == 10_000


def test_an_archive_that_lies_about_its_sizes_is_a_400_not_a_500(api):
    from tests.services.test_scene_store import _declare_sizes

    xml = DOOR_GAP.read_bytes().replace(b"</scene>", b"<!--" + b" " * (8 << 20) + b"--></scene>")
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("scene.xml", xml)
    response = submit(api, SPEC, ("scene.zip", _declare_sizes(buffer.getvalue(), 1024)))
    assert response.status_code == 400 and "does not unpack" in response.json()["detail"], response.text
    assert api.get("/jobs").json() == []


def test_a_frames_tiles_say_where_each_stands(redis_url, make_settings):
    """GET .../tiles: queued, then rendering (with its worker), retried after a failure, done once
    accepted, dropped when the job is cancelled; from the tiles' own Redis keys."""
    from services.farm import Farm

    settings = make_settings(redis_url)
    with ApiServer(settings) as server, httpx.Client(base_url=server.url, headers=TOKEN, timeout=10) as api:
        job = submit(api).json()
        tiles = api.get(f"/jobs/{job['id']}/frames/1/tiles").json()
        assert (tiles["width"], tiles["height"], tiles["status"]) == (32, 18, "queued")
        assert [(t["index"], t["x0"], t["y0"], t["width"], t["height"], t["status"]) for t in tiles["tiles"]] == \
            [(0, 0, 0, 16, 16, "queued"), (1, 16, 0, 16, 16, "queued"), (2, 0, 16, 16, 2, "queued"),
             (3, 16, 16, 16, 2, "queued")]
        farm = Farm.from_settings(settings)
        try:
            farm.queue.ensure_groups()
            first = farm.queue.next_task("w1", block_ms=100)
            outcome, token = farm.queue.claim(first, "w1")
            assert outcome.value == "ok"
            by_index = {t["index"]: t for t in api.get(f"/jobs/{job['id']}/frames/{first.frame}/tiles").json()["tiles"]}
            assert by_index[first.tile.index]["status"] == "rendering" and by_index[first.tile.index]["worker"] == "w1"
            assert farm.queue.fail(first, token, "w1", "out of memory").value == "retry"
            by_index = {t["index"]: t for t in api.get(f"/jobs/{job['id']}/frames/{first.frame}/tiles").json()["tiles"]}
            retried = by_index[first.tile.index]
            assert (retried["status"], retried["failures"], retried["worker"]) == ("retried", 1, None)
            second = farm.queue.next_task("w1", block_ms=100)
            outcome, token = farm.queue.claim(second, "w1")
            from tests.services.farm_helpers import fake_result
            assert farm.queue.submit(second, token, "w1", fake_result(second.tile).to_bytes()).value == "accepted"
            statuses = {t["index"]: t["status"] for t in
                        api.get(f"/jobs/{job['id']}/frames/{second.frame}/tiles").json()["tiles"]}
            assert statuses[second.tile.index] == "done"
        finally:
            farm.close()
        assert api.post(f"/jobs/{job['id']}/cancel").status_code == 200
        assert {t["status"] for t in api.get(f"/jobs/{job['id']}/frames/2/tiles").json()["tiles"]} == {"dropped"}
        missing = api.get(f"/jobs/{job['id']}/frames/7/tiles")
        assert missing.status_code == 404 and "has no frame 7" in missing.json()["detail"]


def test_resubmit_makes_a_new_job_of_the_same_scene_spec_and_seed(redis_url, make_settings):
    settings = make_settings(redis_url)
    with ApiServer(settings) as server, httpx.Client(base_url=server.url, headers=TOKEN, timeout=10) as api:
        job = submit(api, {**SPEC, "name": "shot 12", "params": {"max_depth": 5}}).json()
        api.post(f"/jobs/{job['id']}/cancel")
        response = api.post(f"/jobs/{job['id']}/resubmit")
        assert response.status_code == 201, response.text
        again = response.json()
        assert again["id"] != job["id"] and again["status"] == "queued" and again["tiles_done"] == 0
        same = ("name", "spec", "params", "seed", "tiles_total", "frames_total", "scene")
        assert {k: again[k] for k in same} == {k: job[k] for k in same}
        assert [j["id"] for j in api.get("/jobs").json()] == [again["id"], job["id"]]
        # The scene is gone once collected: a 410 that says what to do.
        import redis as redis_lib
        from services import keys
        redis_lib.Redis.from_url(redis_url).delete(keys.scene(job["scene"]["sha256"]))
        gone = api.post(f"/jobs/{again['id']}/resubmit")
        assert gone.status_code == 410 and "submit it again" in gone.json()["detail"]
        assert api.post("/jobs/nope/resubmit").status_code == 404
        assert api.post(f"/jobs/{job['id']}/resubmit", headers={"Authorization": ""}).status_code == 401


def test_the_monitor_page_needs_no_token_and_allows_nothing_from_elsewhere(api):
    page = api.get("/", headers={"Authorization": ""})
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert "<title>pssfarm monitor</title>" in page.text
    policy = page.headers["content-security-policy"]
    assert "default-src 'self'" in policy and "script-src 'self'" in policy and "unsafe" not in policy
    script = api.get("/monitor/monitor.js", headers={"Authorization": ""})
    assert script.status_code == 200 and "sessionStorage" in script.text and ".innerHTML" not in script.text
    assert api.get("/monitor/monitor.css").status_code == 200
    assert api.get("/monitor/../main.py").status_code == 404


def test_a_frame_written_before_the_region_columns_still_has_its_maps(redis_url, make_settings, tmp_path):
    """A frame an earlier version composited kept its regions as rows of stats.json and has no
    regions.npz: its maps are served from the rows, the columns' URL says why it is missing, and a
    client's download fetches what there is."""
    import numpy as np
    import redis as redis_lib

    from services import keys
    from services.client import FarmClient
    from compositor.assembly import frame_paths
    from services.farm import job_dir
    from services.imageio import write_exr, write_preview_png

    settings = make_settings(redis_url)
    with ApiServer(settings) as server, httpx.Client(base_url=server.url, headers=TOKEN, timeout=10) as api:
        job = submit(api, {**SPEC, "frames": "1"}).json()
        paths = frame_paths(job_dir(settings.data_dir, job["id"]), 1)
        paths.exr.parent.mkdir(parents=True, exist_ok=True)
        rgb = np.ones((18, 32, 3), np.float32)
        write_exr(paths.exr, rgb, rgb[..., 0], np.ones((18, 32), np.uint32))
        write_preview_png(paths.preview, rgb)
        rows = [{"tile": t, "tile_x0": 16 * t, "tile_y0": 0, "tile_width": 16, "tile_height": 18, "tile_total_s": 1.0,
                 "tile_samples": 2304, "region": 0, "x0": 16 * t, "y0": 0, "width": 16, "height": 16,
                 "iterations": [{"samples": 2048, "sampler": "guided", "zero_radiance_ratio": 0.5}]} for t in (0, 1)]
        paths.stats.write_text(json.dumps({"frame": 1, "width": 32, "height": 18, "summary": {}, "rows": rows}))
        redis_lib.Redis.from_url(redis_url).hset(keys.job(job["id"]), "frame:1:status", "done")

        maps = api.get(f"/jobs/{job['id']}/frames/1/maps").json()
        assert maps["regions"]["zero_radiance_ratio"] == [0.5, 0.5] and maps["tiles"]["x0"] == [0, 16]
        missing = api.get(f"/jobs/{job['id']}/frames/1/regions.npz")
        assert missing.status_code == 404 and "written before region columns existed" in missing.json()["detail"]
        with FarmClient(server.url, "test-token") as client:
            written = client.download(client.job(job["id"]), tmp_path / "out")
        assert sorted(p.name for p in written) == ["frame_0001.exr", "frame_0001.preview.png", "frame_0001.stats.json"]


def test_a_job_after_others_waits_unqueued_until_they_are_done_and_fails_if_one_is_cancelled(
        api, redis_url, make_settings):
    import redis as redis_py

    from compositor.service import Compositor
    from services.farm import Farm
    from tests.services.farm_helpers import fake_result

    farm = Farm.from_settings(make_settings(redis_url))
    r = redis_py.Redis.from_url(redis_url)
    queued = lambda: sum(r.xlen(k) for k in r.keys("pssfarm:tasks:*"))  # noqa: E731
    first = submit(api).json()
    second = submit(api, {**SPEC, "after": [first["id"]]}).json()
    assert second["status"] == "queued" and second["after"] == second["waiting_on"] == [first["id"]]
    assert queued() == first["tiles_total"]  # none of the second's tiles yet
    while (task := farm.queue.next_task("w1", block_ms=10)) is not None:
        _, token = farm.queue.claim(task, "w1")
        farm.queue.submit(task, token, "w1", fake_result(task.tile, 1.0).to_bytes())
    compositor = Compositor(farm, "c1")
    while compositor.step(block_ms=10):
        pass
    assert api.get(f"/jobs/{first['id']}").json()["status"] == "done"
    second = api.get(f"/jobs/{second['id']}").json()
    assert second["waiting_on"] == [] and second["status"] == "queued" and queued() == second["tiles_total"]

    doomed = submit(api).json()
    third = submit(api, {**SPEC, "after": [second["id"], doomed["id"]]}).json()
    assert third["waiting_on"] == [second["id"], doomed["id"]]
    assert api.post(f"/jobs/{doomed['id']}/cancel").status_code == 200
    compositor.step(block_ms=10)
    third = api.get(f"/jobs/{third['id']}").json()
    assert third["status"] == "failed" and f"job {doomed['id']}, which it runs after, is cancelled" in third["error"]
    assert r.scard("pssfarm:jobs:waiting") == 0

    # What is refused, and why.
    unknown = submit(api, {**SPEC, "after": ["nosuchjob123"]})
    assert unknown.status_code == 422 and "no job 'nosuchjob123'" in unknown.json()["detail"]
    after_cancelled = submit(api, {**SPEC, "after": [doomed["id"]]})
    assert after_cancelled.status_code == 422 and "resubmit it" in after_cancelled.json()["detail"]
    spaces = submit(api, {**SPEC, "after": ["has space"]})
    assert spaces.status_code == 422 and "after" in spaces.text
    farm.close()


def test_the_live_preview_shows_the_tiles_done_so_far_and_then_the_frames_own_preview(api, redis_url, make_settings):
    from PIL import Image

    from compositor.service import Compositor
    from services.farm import Farm
    from tests.services.farm_helpers import fake_result, make_record

    farm = Farm.from_settings(make_settings(redis_url))
    record = make_record(size=(32, 32), tile_size=16)  # four tiles of 16 x 16
    farm.jobs.create(record, farm.queue)
    tasks = []
    while (task := farm.queue.next_task("w1", block_ms=10)) is not None:
        tasks.append((task, farm.queue.claim(task, "w1")[1]))
    values = {0: 3.0, 3: -2.25}  # (fake_result adds the tile's index: 3.0 and 0.75)
    for task, token in tasks:
        if task.tile.index in values:
            farm.queue.submit(task, token, "w1", fake_result(task.tile, values[task.tile.index]).to_bytes())
    response = api.get(f"/jobs/{record.id}/frames/1/preview")
    assert response.status_code == 200 and response.headers["X-Pssfarm-Tiles-Shown"] == "2"
    pixels = np.asarray(Image.open(io.BytesIO(response.content)))
    assert pixels.shape == (32, 32, 3)
    assert (pixels[:16, :16] == 255).all()  # tile 0, the brightest: white
    assert (pixels[16:, 16:] == 137).all()  # tile 3, a quarter of it: sRGB 137
    assert set(np.unique(pixels[:16, 16:])) == {40, 64} and set(np.unique(pixels[16:, :16])) == {40, 64}
    assert pixels[0, 16, 0] != pixels[0, 24, 0]  # a checkerboard of 8-px squares
    for task, token in tasks:
        if task.tile.index not in values:
            farm.queue.submit(task, token, "w1", fake_result(task.tile, 0.5).to_bytes())
    assert Compositor(farm, "c1").step(block_ms=10)
    final = api.get(f"/jobs/{record.id}/frames/1/preview")
    assert final.status_code == 200 and final.content == api.get(f"/jobs/{record.id}/frames/1/preview.png").content
    assert api.get(f"/jobs/{record.id}/frames/7/preview").status_code == 404
    farm.close()

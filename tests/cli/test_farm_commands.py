"""The user's HTTP commands against a real local farm (`pssfarm up`: API, Redis, a worker, the
compositor): jobs, status, watch, fetch, workers, cancel, and their exit codes (0 ok, 1 the job
failed or was cancelled, 2 usage, 3 farm unreachable), each a real child process."""

from __future__ import annotations

import json
import subprocess
import time

import numpy as np
import pytest

from services.imageio import read_exr
from tests.conftest import child_env, free_port, pssfarm, start_up
from tests.worker.render_helpers import SCENES

DOOR = str(SCENES / "door-gap" / "scene.xml")


@pytest.fixture(scope="module")
def farm_up(tmp_path_factory):
    up = start_up(tmp_path_factory.mktemp("farm"), workers=1, PSSFARM_LOG_FORMAT="json")
    yield up
    up.stop()


def run(up, *args, token: str | None = None, timeout: float = 180) -> subprocess.CompletedProcess:
    """`pssfarm ARGS --api URL --token TOKEN` as a user runs it; stdout and stderr kept apart."""
    return subprocess.run(pssfarm(*args, "--api", up.url, "--token", token or up.token), env=child_env(),
                          capture_output=True, text=True, timeout=timeout)


def test_a_job_is_listed_watched_inspected_and_fetched(farm_up, tmp_path):
    empty = run(farm_up, "jobs")
    assert empty.returncode == 0 and "no jobs" in empty.stdout, empty.stderr
    submitted = run(farm_up, "submit", DOOR, "--frames", "1-2", "--spp", "4", "--resolution", "32x18",
                    "--tile-size", "16", "--param", "max_depth=4", "--aov", "depth", "--denoise")
    assert submitted.returncode == 0, submitted.stderr
    job_id = submitted.stdout.split()[1].rstrip(":")

    watched = run(farm_up, "watch", job_id)
    assert watched.returncode == 0, watched.stderr
    assert f"job {job_id} done: 2 of 2 frames done" in watched.stdout

    listed = run(farm_up, "jobs")
    assert listed.returncode == 0
    row = next(line for line in listed.stdout.splitlines() if job_id in line)
    assert "done" in row and "2/2" in row and "8/8 (100%)" in row  # 2 frames x 4 tiles of 16 px
    assert job_id in run(farm_up, "jobs", "--status", "done").stdout
    assert "no jobs running" in run(farm_up, "jobs", "--status", "running").stdout

    status = run(farm_up, "status", job_id)
    assert status.returncode == 0, status.stderr
    assert "4 spp, 32x18, tiles 16px" in status.stdout and "8/8 tiles (100%)" in status.stdout
    frame_rows = [line.split() for line in status.stdout.splitlines() if line.split()[:1] in (["1"], ["2"])]
    assert [r[:3] for r in frame_rows] == [["1", "done", "4/4"], ["2", "done", "4/4"]]

    out = tmp_path / "frames"
    fetched = run(farm_up, "fetch", job_id, "--out", str(out))
    assert fetched.returncode == 0, fetched.stderr
    assert f"2 of 2 frames in {out}" in fetched.stdout
    for frame in (1, 2):
        channels, header = read_exr(out / f"frame_{frame:04d}.exr")
        assert channels["RGB"].shape == (18, 32, 3) and np.isfinite(channels["RGB"]).all()
        assert header["pssfarm_frame"] == frame
        # The AOV asked for, and the denoiser's albedo and normal, as layers; the denoised beauty.
        assert {"depth.Z", "albedo.R", "normal.Z", "denoised.R"} <= channels.keys()
        assert channels["depth.Z"].dtype == np.float32 and channels["depth.Z"].max() > 0
        assert (out / f"frame_{frame:04d}.denoised.png").stat().st_size > 0
        assert (out / f"frame_{frame:04d}.preview.png").stat().st_size > 0
        assert (out / f"frame_{frame:04d}.stats.json").stat().st_size > 0

    # Structured logs (PSSFARM_LOG_FORMAT=json): the worker's lines about a tile carry its ids.
    import json
    records = [json.loads(line) for line in farm_up.log.read_text().splitlines() if line.startswith("{")]
    accepted = [r for r in records if r.get("job") == job_id and "accepted" in r["message"]]
    assert sorted((r["frame"], r["tile"]) for r in accepted) == [(f, t) for f in (1, 2) for t in range(4)]
    assert all(r["level"] == "INFO" and r["logger"] == "pssfarm.worker" and r["time"].endswith("+00:00")
               for r in accepted)

    workers = run(farm_up, "workers")
    assert workers.returncode == 0
    assert any(line.split()[2:3] == ["idle"] for line in workers.stdout.splitlines()[1:]), workers.stdout

    # What an operator graphs: the tiles' render seconds as a histogram, samples/s per worker.
    import httpx
    deadline = time.monotonic() + 10
    while True:
        text = httpx.get(f"{farm_up.url}/metrics", headers={"Authorization": f"Bearer {farm_up.token}"}).text
        values = {line.rsplit(" ", 1)[0]: float(line.rsplit(" ", 1)[1]) for line in text.splitlines()
                  if line and not line.startswith("#")}
        rates = [v for k, v in values.items() if k.startswith("pssfarm_worker_samples_per_second{")]
        if rates or time.monotonic() > deadline:
            break
        time.sleep(0.5)  # (the worker's next heartbeat carries its counts)
    assert values["pssfarm_tile_duration_seconds_count"] == 8 == values['pssfarm_tile_duration_seconds_bucket{le="+Inf"}']
    assert 0 < values["pssfarm_tile_duration_seconds_sum"] == values["pssfarm_tile_seconds_total"]
    buckets = [v for k, v in values.items() if k.startswith("pssfarm_tile_duration_seconds_bucket")]
    assert buckets == sorted(buckets)  # cumulative
    assert values['pssfarm_tile_duration_seconds_bucket{le="600"}'] == 8  # (tiny tiles: none took 10 minutes)
    assert rates and rates[0] > 0, text


def test_a_cancelled_job_exits_1_and_mistakes_say_what_to_do(farm_up, tmp_path):
    # Big enough that it is still queued or running when cancelled.
    submitted = run(farm_up, "submit", DOOR, "--frames", "1-40", "--spp", "64", "--resolution", "64x36",
                    "--tile-size", "16")
    assert submitted.returncode == 0, submitted.stderr
    job_id = submitted.stdout.split()[1].rstrip(":")
    cancelled = run(farm_up, "cancel", job_id)
    assert cancelled.returncode == 0, cancelled.stderr
    assert cancelled.stdout.startswith(f"job {job_id} cancelled: ")
    for command in ("status", "watch"):
        after = run(farm_up, command, job_id)
        assert after.returncode == 1, (command, after.stdout, after.stderr)
        assert f"error: job {job_id} cancelled" in after.stderr
    # `status` lists the first 20 of the 40 frames unless asked for all.
    assert "... 20 more frames (--frames lists them all)" in run(farm_up, "status", job_id).stdout
    every = run(farm_up, "status", job_id, "--frames").stdout
    assert "more frames" not in every and sum(line.split()[:1] == ["40"] for line in every.splitlines()) == 1
    fetched = run(farm_up, "fetch", job_id, "--out", str(tmp_path))
    assert fetched.returncode == 1 and "cancelled" in fetched.stderr  # (after fetching what it finished)

    again = run(farm_up, "cancel", job_id)
    assert again.returncode == 2 and "HTTP 409" in again.stderr and len(again.stderr.strip().splitlines()) == 1
    # Resubmitted: a new job of the same frames, cancelled in its turn.
    resubmitted = run(farm_up, "resubmit", job_id)
    assert resubmitted.returncode == 0, resubmitted.stderr
    new_id = resubmitted.stdout.split()[1].rstrip(":")
    assert new_id != job_id and f"40 frames, 480 tiles (a resubmission of {job_id})" in resubmitted.stdout
    assert run(farm_up, "cancel", new_id).returncode == 0
    unknown = run(farm_up, "status", "no-such-job")
    assert unknown.returncode == 2 and "no job 'no-such-job' on this farm" in unknown.stderr
    refused = run(farm_up, "jobs", token="wrong-token")
    assert refused.returncode == 2 and "HTTP 401" in refused.stderr and "--token" in refused.stderr
    bad_status = run(farm_up, "jobs", "--status", "finished")
    assert bad_status.returncode == 2 and "use queued, running, done, failed or cancelled" in bad_status.stderr


def test_an_unreachable_farm_exits_3_with_what_to_do():
    nothing = f"http://127.0.0.1:{free_port()}"
    started = time.monotonic()
    for args in (["jobs"], ["status", "abc"], ["workers"], ["cancel", "abc"], ["submit", DOOR]):
        result = subprocess.run(pssfarm(*args, "--api", nothing, "--token", "t"), env=child_env(),
                                capture_output=True, text=True, timeout=60)
        assert result.returncode == 3, (args, result.stderr)
        assert result.stderr.startswith(f"error: cannot reach the farm at {nothing}")
        assert "pssfarm up" in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert time.monotonic() - started < 60
    no_token = subprocess.run(pssfarm("jobs", "--api", nothing), env=child_env(), capture_output=True, text=True,
                              timeout=60)
    assert no_token.returncode == 2 and "PSSFARM_API_TOKEN" in no_token.stderr


def test_every_command_says_how_it_is_used_in_its_help():
    from typer.testing import CliRunner

    from cli.main import app

    runner = CliRunner()
    commands = [[c.name or c.callback.__name__] for c in app.registered_commands]
    commands += [[group.name, c.name] for group in app.registered_groups for c in group.typer_instance.registered_commands]
    assert len(commands) >= 15
    for command in commands:
        result = runner.invoke(app, [*command, "--help"], env={"COLUMNS": "200"})
        assert result.exit_code == 0 and "Example: " in result.output and "pssfarm " in result.output, command


def test_a_users_job_past_its_cap_is_held_so_another_users_later_job_renders_first(farm_up):
    """Fair share in one lane: gil (at most 1 job rendering) submits two, then hana one. Gil's
    second is held (the CLI says so), hana's renders as soon as gil's first is done, and gil's
    second starts once his first has ended, then renders to the end."""
    from services.client import FarmClient

    small = {"spp": 4, "resolution": [32, 18], "tile_size": 16}
    with FarmClient(farm_up.url, farm_up.token) as admin:
        gil_token, hana_token = (admin.add_user(name, "submit", cap)["token"] for name, cap in (("gil", 1), ("hana", None)))
    with FarmClient(farm_up.url, gil_token) as gil, FarmClient(farm_up.url, hana_token) as hana:
        # (a first job of some seconds: the second is still held while the CLI looks)
        first = gil.submit(DOOR, {"spp": 128, "resolution": [96, 54], "tile_size": 16})
        second = gil.submit(DOOR, small)
        theirs = hana.submit(DOOR, small)
        assert second["held"].startswith("held: user gil has 1 job rendering") and theirs["held"] is None
        shown = run(farm_up, "status", second["id"], token=gil_token)
        assert "held       held: user gil has 1 job rendering" in shown.stdout, shown.stdout
        listed = run(farm_up, "jobs", token=gil_token).stdout.splitlines()
        assert "queued (held)" in next(line for line in listed if second["id"] in line), listed
        deadline = time.monotonic() + 180
        while (done := gil.job(second["id"]))["status"] != "done":
            assert time.monotonic() < deadline and done["status"] in ("queued", "running"), done
            time.sleep(0.3)
        first, theirs = gil.job(first["id"]), hana.job(theirs["id"])
    assert first["status"] == theirs["status"] == "done" and done["held"] is None
    assert theirs["started_at"] < done["started_at"] and done["started_at"] >= first["finished_at"]


def test_a_job_submitted_after_another_waits_for_it_and_renders_once_it_is_done(farm_up):
    """`--after`: the second job stays queued, none of its tiles rendered, until the first is done."""
    # (A first job of tens of seconds: the second is submitted while it still renders.)
    first = run(farm_up, "submit", DOOR, "--spp", "512", "--resolution", "96x54", "--tile-size", "16")
    first_id = first.stdout.split()[1].rstrip(":")
    second = run(farm_up, "submit", DOOR, "--spp", "4", "--resolution", "32x18", "--tile-size", "16",
                 "--after", first_id)
    assert second.returncode == 0 and f"waits for {first_id}" in second.stdout, second.stderr
    second_id = second.stdout.split()[1].rstrip(":")
    shown = run(farm_up, "status", second_id)
    assert f"after      {first_id}" in shown.stdout, shown.stdout
    assert run(farm_up, "watch", second_id).returncode == 0
    from services.client import FarmClient

    with FarmClient(farm_up.url, farm_up.token) as client:
        done_first, done_second = client.job(first_id), client.job(second_id)
    assert done_first["status"] == done_second["status"] == "done"
    assert done_second["started_at"] >= done_first["finished_at"] and done_second["waiting_on"] == []
    refused = run(farm_up, "submit", DOOR, "--after", "nosuchjob123")
    assert refused.returncode == 2 and "no job 'nosuchjob123'" in refused.stderr


def test_a_job_with_notify_posts_signed_events_to_a_receiver_that_fails_twice_first(farm_up):
    from services.client import FarmClient
    from tests.services.test_notify import Receiver

    hook = Receiver(fail_first=2)
    try:
        submitted = run(farm_up, "submit", DOOR, "--frames", "1-2", "--spp", "4", "--resolution", "32x18",
                        "--tile-size", "16", "--notify", hook.url, "--notify-events", "done,frame_done", "--wait")
        assert submitted.returncode == 0, submitted.stderr
        job_id = submitted.stdout.split()[1].rstrip(":")
        with FarmClient(farm_up.url, farm_up.token) as client:
            deadline = time.monotonic() + 60
            while not (shown := client.job(job_id)["notifications"]) or any(n["status"] == "pending" for n in shown):
                assert time.monotonic() < deadline, shown
                time.sleep(0.2)
        assert sorted((n["event"], n["frame"], n["status"]) for n in shown) == [
            ("done", None, "delivered"), ("frame_done", 1, "delivered"), ("frame_done", 2, "delivered")]
        assert sum(n["attempts"] for n in shown) == 5  # the receiver refused the first two POSTs
        bodies = hook.verified(farm_up.notify_secret)
        assert len(bodies) == len(hook.requests) == 5 and {b["job"] for b in bodies} == {job_id}
        assert not hook.verified("not-the-farms-secret")
        refused = run(farm_up, "submit", DOOR, "--notify", "ftp://example.com/hook")
        assert refused.returncode == 2 and "is not an http(s) URL" in refused.stderr, refused.stderr
    finally:
        hook.close()


def test_a_job_that_requires_gpu_waits_saying_so_until_a_gpu_worker_joins(farm_up, tmp_path):
    """The farm's one worker is untagged: the job waits ("waiting for a worker tagged gpu") with no
    tile taken; a `pssfarm worker --tags gpu` joining the farm's Redis renders it."""
    from services.client import FarmClient

    submitted = run(farm_up, "submit", DOOR, "--spp", "4", "--resolution", "32x18", "--tile-size", "16",
                    "--requires", "gpu")
    assert submitted.returncode == 0, submitted.stderr
    job_id = submitted.stdout.split()[1].rstrip(":")
    with FarmClient(farm_up.url, farm_up.token) as client:
        time.sleep(3)  # the untagged worker is idle meanwhile
        job = client.job(job_id)
        assert job["status"] == "queued" and job["tiles_done"] == 0 and job["requires"] == ["gpu"]
        assert job["waiting_for_worker"] == "waiting for a worker tagged gpu"
        assert "workers tagged gpu (waiting for a worker tagged gpu)" in run(farm_up, "status", job_id).stdout
        gpu_worker = subprocess.Popen(pssfarm("worker", "--threads", "1", "--tags", "gpu", "--name", "gpu-1"),
                                      env=child_env(PSSFARM_REDIS_URL=farm_up.redis_url,
                                                    PSSFARM_DATA_DIR=str(tmp_path / "gpu-data")),
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            deadline = time.monotonic() + 120
            while (job := client.job(job_id))["status"] != "done":
                assert time.monotonic() < deadline, job
                time.sleep(0.3)
            assert job["waiting_for_worker"] is None
            assert {w["name"]: w["tags"] for w in client.workers()}.get("gpu-1") == ["gpu"]
        finally:
            gpu_worker.terminate()
            gpu_worker.wait(30)
    bad = run(farm_up, "submit", DOOR, "--requires", "g pu")
    assert bad.returncode == 2 and "requires" in bad.stderr, bad.stderr
    bad_worker = subprocess.run(pssfarm("worker", "--tags", "GPU fast"), env=child_env(PSSFARM_REDIS_URL=farm_up.redis_url),
                                capture_output=True, text=True, timeout=60)
    assert bad_worker.returncode == 2 and "are not tags" in bad_worker.stderr, bad_worker.stderr


def test_users_are_added_listed_and_revoked_and_a_submit_user_sees_its_own_jobs_only(farm_up):
    added = run(farm_up, "users", "add", "dora", "--role", "submit", "--max-running-jobs", "2")
    assert added.returncode == 0 and "user dora (submit): token " in added.stdout, added.stderr
    token = added.stdout.split("token ")[1].split()[0]
    listed = run(farm_up, "users", "list")
    assert listed.returncode == 0 and "dora" in listed.stdout and "at most 2 jobs rendering at once" in listed.stdout
    assert token not in listed.stdout
    submitted = run(farm_up, "submit", DOOR, "--spp", "4", "--resolution", "32x18", "--tile-size", "16", token=token)
    assert submitted.returncode == 0, submitted.stderr
    mine = submitted.stdout.split()[1].rstrip(":")
    jobs_seen = run(farm_up, "jobs", "--json", token=token)
    assert [j["id"] for j in json.loads(jobs_seen.stdout)] == [mine]
    assert len(json.loads(run(farm_up, "jobs", "--json").stdout)) > 1  # the admin sees them all
    not_admin = run(farm_up, "users", "list", token=token)
    assert not_admin.returncode == 2 and "only an admin manages users" in not_admin.stderr
    assert run(farm_up, "users", "revoke", "dora").returncode == 0
    revoked = run(farm_up, "jobs", token=token)
    assert revoked.returncode == 2 and "revoked" in revoked.stderr
    bad = run(farm_up, "users", "add", "Dora Bad")
    assert bad.returncode == 2 and "name" in bad.stderr

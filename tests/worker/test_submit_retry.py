"""A tile rendered while Redis restarts is submitted once Redis is back, not lost (issue #11).

Redis runs with its AOF on (as `pssfarm up` runs it), is killed with SIGKILL just before the
worker submits its tile and started again on the same port and folder 1.5 s later: the
worker's submit keeps retrying meanwhile (FarmWorker._submit, up to SUBMIT_RETRY_S) and the
restarted server, whose AOF brought the claim back, accepts the result.
"""

from __future__ import annotations

import shutil
import signal
import subprocess
import threading
import time

import redis

from services import keys
from services.farm import Farm
from services.queue import SubmitOutcome
from tests.conftest import free_port
from tests.services.farm_helpers import fake_result, make_record
from tests.services.test_queue import take
from worker.farm.process import FarmWorker


def _redis_server(port: int, folder) -> subprocess.Popen:
    process = subprocess.Popen([shutil.which("redis-server"), "--port", str(port), "--bind", "127.0.0.1",
                                "--appendonly", "yes", "--appendfsync", "always", "--save", "",
                                "--dir", str(folder)], stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    client = redis.Redis(port=port)
    for _ in range(200):
        try:
            client.ping()
            return process
        except redis.ConnectionError:
            time.sleep(0.05)
    raise RuntimeError("redis-server did not answer within 10 s")


def test_a_tile_submitted_while_redis_restarts_is_kept(tmp_path, make_settings):
    port, folder = free_port(), tmp_path / "redis"
    folder.mkdir()
    server = _redis_server(port, folder)
    farm = Farm.from_settings(make_settings(f"redis://127.0.0.1:{port}/0"))
    try:
        farm.queue.ensure_groups()
        record = make_record(size=(16, 16))
        farm.jobs.create(record, farm.queue)
        task, token = take(farm.queue, "w1")
        worker = FarmWorker(farm, name="w1")
        data = fake_result(task.tile, value=3.0).to_bytes()

        server.send_signal(signal.SIGKILL)
        server.wait(10)
        outcome = {}
        submit = threading.Thread(target=lambda: outcome.update(result=worker._submit(task, token, data, 1.0)))
        submit.start()
        time.sleep(1.5)
        assert submit.is_alive() and not outcome  # retrying while Redis is down
        server = _redis_server(port, folder)
        submit.join(30)
        assert outcome["result"] == SubmitOutcome.accepted
        assert farm.redis_bin.hget(keys.tile_result(record.id, 1, 0), "data") == data
        assert farm.jobs.get(record.id).tiles_done == 1
    finally:
        farm.close()
        server.terminate()
        server.wait(10)

"""The farm against a Redis that wants a password over TLS (``rediss://``), end to end.

A redis-server of its own listens only on a TLS port (a certificate for 127.0.0.1 signed by a CA
made here with openssl) and asks for a password; `pssfarm up` is pointed at it with
``PSSFARM_REDIS_URL=rediss://:PASSWORD@127.0.0.1:PORT/0?ssl_ca_certs=CA`` (redis-py reads the CA
from the URL), renders a job, and never prints the password.
"""

from __future__ import annotations

import shutil
import subprocess
import time
from pathlib import Path

import pytest
import redis

from services.client import FarmClient
from services.settings import redact_url
from tests.conftest import free_port, start_up

DOOR_GAP = Path(__file__).resolve().parents[2] / "scenes" / "door-gap" / "scene.xml"
PASSWORD = "tls-test-s3cret"


def make_certificates(folder: Path) -> None:
    def openssl(*args: str) -> None:
        subprocess.run(["openssl", *args], check=True, capture_output=True, cwd=folder)

    openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out", "ca.crt", "-days", "2",
            "-subj", "/CN=pssfarm test CA")
    openssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", "server.key", "-out", "server.csr",
            "-subj", "/CN=127.0.0.1")
    (folder / "ext.cnf").write_text("subjectAltName=IP:127.0.0.1\n")
    openssl("x509", "-req", "-in", "server.csr", "-CA", "ca.crt", "-CAkey", "ca.key", "-CAcreateserial",
            "-out", "server.crt", "-days", "2", "-extfile", "ext.cnf")


@pytest.fixture
def tls_redis(tmp_path):
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed (apt-get install openssl): no certificates to test TLS with")
    folder = tmp_path / "tls"
    folder.mkdir()
    make_certificates(folder)
    port = free_port()
    process = subprocess.Popen(
        ["redis-server", "--port", "0", "--bind", "127.0.0.1", "--tls-port", str(port),
         "--tls-cert-file", "server.crt", "--tls-key-file", "server.key", "--tls-ca-cert-file", "ca.crt",
         "--tls-auth-clients", "no", "--requirepass", PASSWORD, "--save", "", "--appendonly", "no",
         "--dir", str(folder)], cwd=folder, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    url = f"rediss://:{PASSWORD}@127.0.0.1:{port}/0?ssl_ca_certs={folder / 'ca.crt'}"
    deadline = time.monotonic() + 10
    while True:
        try:
            redis.Redis.from_url(url).ping()
            break
        except redis.ConnectionError:
            assert process.poll() is None and time.monotonic() < deadline, "the TLS redis-server did not start"
            time.sleep(0.1)
    yield url
    process.terminate()
    process.wait(10)


def test_a_job_renders_through_a_password_and_tls_redis(tmp_path, tls_redis):
    # Without the CA, or with a wrong password, the connection is refused: TLS and the password are real.
    with pytest.raises(redis.ConnectionError, match="CERTIFICATE_VERIFY_FAILED"):
        redis.Redis.from_url(tls_redis.split("?")[0]).ping()
    with pytest.raises(redis.AuthenticationError):
        redis.Redis.from_url(tls_redis.replace(PASSWORD, "wrong")).ping()

    farm = start_up(tmp_path, workers=1, PSSFARM_REDIS_URL=tls_redis)
    try:
        banner = (tmp_path / "up.out").read_text()
        assert PASSWORD not in banner and redact_url(tls_redis) in banner
        with FarmClient(farm.url, farm.token) as client:
            job = client.submit(DOOR_GAP, {"frames": "1", "spp": 4, "resolution": [32, 18], "tile_size": 16})
            deadline = time.monotonic() + 120
            while (state := client.job(job["id"]))["status"] in ("queued", "running"):
                assert time.monotonic() < deadline, farm.log.read_text()[-3000:]
                time.sleep(0.2)
            assert state["status"] == "done", (state, farm.log.read_text()[-3000:])
            assert client.http.get(f"/jobs/{job['id']}/frames/1.exr").status_code == 200
        assert PASSWORD not in farm.log.read_text()
    finally:
        assert farm.stop(60) == 0
    # The job lives in the TLS Redis.
    assert redis.Redis.from_url(tls_redis).exists(f"pssfarm:job:{job['id']}") == 1


def test_a_password_is_not_shown_in_urls():
    assert redact_url("rediss://:s3cret@127.0.0.1:6380/0?ssl_ca_certs=/ca.crt") == \
        "rediss://:***@127.0.0.1:6380/0?ssl_ca_certs=/ca.crt"
    assert redact_url("redis://user:pw@host:6379/1") == "redis://user:***@host:6379/1"
    assert redact_url("redis://127.0.0.1:6379/0") == "redis://127.0.0.1:6379/0"

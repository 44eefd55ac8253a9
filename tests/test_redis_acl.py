"""Compose's Redis: its start script writes a users file from the secret (default user off, the
app's user limited by deploy/redis/interplay.acl), and the whole service works under that user.

Run on the embedded Valkey binary (Redis 7's ACLs), with compose's own script and rules file.
"""

from __future__ import annotations

import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import redis
import yaml

from cli.embedded import free_port, redis_server_binary
from clients import Client, JobCanceled
from tests.compose_check import COMPOSE_FILE, ROOT
from tests.stack import Stack

RULES = (ROOT / "deploy" / "redis" / "interplay.acl").read_text().strip()
PASSWORD = "0123456789abcdef0123456789abcdef"


def compose_redis_script(tmp_path: Path, port: int) -> str:
    """The redis service's `sh -c` script as compose runs it ($$ is $), its container paths moved
    under tmp_path and the image's entrypoint replaced by the server binary on this port."""
    service = yaml.safe_load(COMPOSE_FILE.read_text())["services"]["redis"]
    assert service["command"][:2] == ["sh", "-c"]
    script = service["command"][2].replace("$$", "$").replace("${INTERPLAY_REDIS_MAXMEMORY:-2gb}", "64mb")
    (tmp_path / "password").write_text(PASSWORD)  # no final newline: secret managers write none
    replacements = {
        "/run/secrets/redis_password": str(tmp_path / "password"),
        "/etc/interplay/interplay.acl": str(ROOT / "deploy" / "redis" / "interplay.acl"),
        "/tmp/users.acl": str(tmp_path / "users.acl"),
        "chown redis ": "true ",
        "exec docker-entrypoint.sh redis-server": (
            f"exec {redis_server_binary()} --port {port} --bind 127.0.0.1 --dir {tmp_path} --save ''"
        ),
    }
    for old, new in replacements.items():
        assert old in script, old
        script = script.replace(old, new)
    return script


def test_composes_redis_takes_only_the_apps_user_with_the_secrets_password(tmp_path: Path) -> None:
    port = free_port()
    server = subprocess.Popen(["sh", "-c", compose_redis_script(tmp_path, port)], stderr=subprocess.PIPE)
    try:
        user = redis.Redis(port=port, username="interplay", password=PASSWORD, socket_timeout=2)
        deadline = time.monotonic() + 10
        while True:
            try:
                assert user.ping()
                break
            except redis.ConnectionError:
                assert time.monotonic() < deadline and server.poll() is None, server.stderr
                time.sleep(0.05)
        assert (tmp_path / "users.acl").stat().st_mode & 0o077 == 0  # only its owner reads it
        # after its exec the script's process is the server: what `ps` shows of it has no password
        command_line = Path(f"/proc/{server.pid}/cmdline").read_bytes()
        assert b"-server" in command_line and PASSWORD.encode() not in command_line
        with pytest.raises(redis.AuthenticationError):
            redis.Redis(port=port, password=PASSWORD).ping()  # the default user is off
        with pytest.raises(redis.AuthenticationError):
            redis.Redis(port=port, username="interplay", password="wrong").ping()
        for command in (["FLUSHALL"], ["CONFIG", "SET", "maxmemory", "0"], ["KEYS", "*"], ["SHUTDOWN"]):
            with pytest.raises(redis.ResponseError, match="no permissions"):
                user.execute_command(*command)
    finally:
        server.terminate()
        server.wait(10)


@pytest.fixture(scope="module")
def acl_stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    service = Stack(
        tmp_path_factory.mktemp("acl"), env={"INTERPLAY_RETENTION_DAYS": str(2 / 86400)}, redis_acl=RULES
    )
    yield service.start()
    service.stop()


@pytest.mark.slow
def test_the_service_does_all_it_does_as_the_acl_user(acl_stack: Stack) -> None:
    """Jobs (run, cancel, delete, expire), forests, predictions and the usage page, all through a
    Redis whose only user is the app's, with no admin or dangerous command."""
    with Client(acl_stack.url, poll_interval=0.05) as client:
        assert client.solve("matrix.solve", {"payoff": [[0.0, 1.0], [1.0, 0.0]]}, timeout=60)["value"] == 0.5
        sleeper = client.jobs.create("debug.sleep", {"seconds": 30, "steps": 300})
        client.jobs.cancel(sleeper.id)
        with pytest.raises(JobCanceled):
            client.jobs.wait(sleeper.id, timeout=60)
        client.jobs.delete(sleeper.id)
        forest = client.forests.upload(preset="F1")
        client.forests.delete(forest.id)
    scene = {"agents": [{"id": "a", "positions": [[0.1 * t, 0.0] for t in range(8)]}]}
    prediction = httpx.post(
        f"{acl_stack.url}/v1/predictions", json={"model": "cvm", "scene": scene, "horizon": 2}, timeout=60
    )
    assert prediction.status_code == 200, prediction.text
    assert httpx.get(f"{acl_stack.url}/v1/usage").status_code == 200
    assert httpx.get(f"{acl_stack.url}/v1/ready").json()["status"] == "ready"
    deadline = time.monotonic() + 20  # the finished solve expires (2 s retention): the sweep runs
    while httpx.get(f"{acl_stack.url}/v1/jobs").json()["data"]:
        assert time.monotonic() < deadline, "the sweep did not delete the finished jobs"
        time.sleep(0.5)

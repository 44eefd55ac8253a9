"""The embedded Redis is closed to whoever lacks its password and capped in memory; its password
never reaches a log; `interplay serve` refuses to listen off loopback without API keys.
"""

from __future__ import annotations

import io
import logging
import os
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import redis

import cli.embedded
from cli.embedded import EmbeddedRedis, serve
from core.config import Settings
from core.exposure import OPEN_HINT, is_loopback, open_refusal
from core.logs import JsonFormatter, TextFormatter, mask_url
from tests.stack import run_python

ODD_PASSWORD = 'p@ss:w/rd "q" #?%+ é'


@pytest.fixture
def server(tmp_path: Path) -> Iterator[EmbeddedRedis]:
    embedded = EmbeddedRedis(tmp_path, password=ODD_PASSWORD, maxmemory="64mb").start()
    yield embedded
    embedded.stop()


def _is_auth_refusal(error: redis.RedisError) -> bool:
    return isinstance(error, redis.AuthenticationError) or "NOAUTH" in str(error)


@pytest.mark.slow
def test_the_embedded_redis_refuses_a_client_without_its_password(server: EmbeddedRedis) -> None:
    with pytest.raises(redis.RedisError) as refused:
        redis.Redis(host="127.0.0.1", port=server.port).ping()
    assert _is_auth_refusal(refused.value), refused.value
    with pytest.raises(redis.RedisError) as wrong:
        redis.Redis(host="127.0.0.1", port=server.port, password="guess").ping()
    assert _is_auth_refusal(wrong.value), wrong.value


def test_its_url_carries_the_password_and_it_is_capped(server: EmbeddedRedis) -> None:
    assert server.url.startswith("redis://:") and f"@127.0.0.1:{server.port}/0" in server.url
    client = redis.Redis.from_url(server.url)
    assert client.ping()
    assert client.config_get("maxmemory") == {"maxmemory": str(64 * 1024**2)}
    assert client.config_get("maxmemory-policy") == {"maxmemory-policy": "noeviction"}
    assert str(client.config_get("bind")["bind"]).split() == ["127.0.0.1"]


def test_the_password_is_not_on_the_server_command_line(server: EmbeddedRedis) -> None:
    assert server.process is not None
    assert ODD_PASSWORD.encode() not in Path(f"/proc/{server.process.pid}/cmdline").read_bytes()


def test_the_constructor_stays_compatible_and_generates_a_password_per_instance(tmp_path: Path) -> None:
    first, second = EmbeddedRedis(tmp_path), EmbeddedRedis(tmp_path / "b", 6390)
    assert len(first.password) >= 32 and first.password != second.password
    assert second.port == 6390 and first.maxmemory == Settings().redis_maxmemory == "1gb"
    assert first.password in first.url


def test_mask_url_hides_only_the_password() -> None:
    assert mask_url("redis://:s3cr%40t@127.0.0.1:6379/0") == "redis://:***@127.0.0.1:6379/0"
    assert (
        mask_url("to rediss://user:pw@host/1 and http://a:b@c")
        == "to rediss://user:***@host/1 and http://a:***@c"
    )
    assert mask_url("redis://127.0.0.1:6379/0") == "redis://127.0.0.1:6379/0"
    assert mask_url("redis://user@host:6379") == "redis://user@host:6379"


@pytest.mark.parametrize("formatter", [JsonFormatter("t"), TextFormatter("%(message)s")])
def test_log_lines_never_carry_a_url_password(formatter: logging.Formatter) -> None:
    record = logging.LogRecord("t", logging.INFO, __file__, 1, "to redis://:hunter2@r:6379/0", None, None)
    record.redis_url = "redis://:hunter2@r:6379/0"
    line = formatter.format(record)
    assert "hunter2" not in line and "redis://:***@r:6379/0" in line


def test_serve_gives_the_children_the_password_and_logs_it_masked(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    # The children stand in for the worker and the API: they record what they were given and exit,
    # so serve() stops (exit 1, "exited") right after starting the embedded Redis.
    seen = tmp_path / "env.txt"
    probe = f"import os; open({str(seen)!r}, 'a').write(os.environ['INTERPLAY_REDIS_URL'] + '\\n')"
    monkeypatch.setattr(cli.embedded, "worker_command", lambda _c: [sys.executable, "-c", probe])
    monkeypatch.setattr(cli.embedded, "api_command", lambda *_a: [sys.executable, "-c", probe])
    monkeypatch.setattr(cli.embedded.signal, "signal", lambda *_a: None)  # keep pytest's handlers
    password = "not-in-any-log-4f2a"
    settings = Settings(data_dir=tmp_path, redis_password=password, redis_maxmemory="32mb")
    stream = io.StringIO()
    handler = logging.StreamHandler(stream)
    handler.setFormatter(JsonFormatter("supervisor"))
    logging.getLogger().addHandler(handler)
    try:
        with caplog.at_level(logging.INFO, logger="cli.embedded"):
            assert serve(settings, ready_timeout_s=10) == 1
    finally:
        logging.getLogger().removeHandler(handler)
    urls = set(seen.read_text().split())  # the child that exited first wrote before it did
    assert len(urls) == 1 and f":{password}@127.0.0.1:" in urls.pop()
    started = [record for record in caplog.records if record.getMessage() == "embedded redis started"]
    assert started and vars(started[0])["redis_url"].startswith("redis://:***@127.0.0.1:")
    assert password not in stream.getvalue() and "redis://:***@127.0.0.1:" in stream.getvalue()
    assert all(password not in str(vars(record)) for record in caplog.records)


# --- exposure: no keys off loopback unless INTERPLAY_ALLOW_OPEN=1 ---


@pytest.mark.parametrize(
    "host", ["127.0.0.1", "127.8.9.10", "::1", "[::1]", "localhost", "LOCALHOST", "::ffff:127.0.0.1"]
)
def test_loopback_hosts(host: str) -> None:
    assert is_loopback(host)


@pytest.mark.parametrize(
    "host", ["0.0.0.0", "::", "", "10.0.0.5", "192.168.1.2", "example.com", "localhost.example.com"]
)
def test_exposed_hosts(host: str) -> None:
    assert not is_loopback(host)


def test_open_refusal() -> None:
    refusal = open_refusal(Settings(host="0.0.0.0", api_keys=" , "))
    assert refusal is not None and "0.0.0.0" in refusal and OPEN_HINT in refusal
    assert "INTERPLAY_API_KEYS" in refusal and "INTERPLAY_ALLOW_OPEN=1" in refusal
    assert open_refusal(Settings(host="0.0.0.0", api_keys="k1")) is None
    assert open_refusal(Settings(host="0.0.0.0", allow_open=True)) is None
    assert open_refusal(Settings(host="127.0.0.1")) is None
    assert open_refusal(Settings(host="127.0.0.1"), host="::") is not None


def _cli_env(tmp_path: Path, **extra: str) -> dict[str, str]:
    env = {key: value for key, value in os.environ.items() if not key.startswith("INTERPLAY_")}
    return {**env, "INTERPLAY_DATA_DIR": str(tmp_path), "INTERPLAY_API_KEYS": "", **extra}


@pytest.mark.parametrize(
    ("args", "extra"),
    [(["--host", "0.0.0.0"], {}), ([], {"INTERPLAY_HOST": "::"})],
)
def test_serve_refuses_to_listen_off_loopback_without_keys(
    tmp_path: Path, args: list[str], extra: dict[str, str]
) -> None:
    started = time.monotonic()
    result = run_python(["-m", "cli", "serve", *args], _cli_env(tmp_path, **extra), timeout=30)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "INTERPLAY_API_KEYS" in lines[0] and "INTERPLAY_ALLOW_OPEN=1" in lines[0]
    assert time.monotonic() - started < 20 and not (tmp_path / "redis").exists()  # nothing started


def test_allow_open_lifts_the_refusal(tmp_path: Path) -> None:
    env = _cli_env(tmp_path, INTERPLAY_ALLOW_OPEN="1", INTERPLAY_HOST="0.0.0.0")
    probe = "from core.config import get_settings; from core.exposure import open_refusal; "
    probe += "print(open_refusal(get_settings()))"
    result = run_python(["-c", probe], env)
    assert result.returncode == 0 and result.stdout.strip() == "None", result.stderr

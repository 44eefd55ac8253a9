"""Deployment files stay valid: docker-compose.yml against the Compose schema and the repo
(`tests/compose_check.py`, no docker-compose binary needed); Makefile targets; the image's contents.
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import re
import shutil
import subprocess
import time
from pathlib import Path

import httpx
import jsonschema
import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

from cli.embedded import free_port
from scripts import lock
from tests.compose_check import (
    COMPOSE_FILE,
    COMPOSE_SCHEMA,
    ROOT,
    compose_problems,
    interpolate_string,
    load_compose,
)
from tests.stack import Stack


def test_docker_compose_config_is_valid() -> None:
    assert compose_problems(load_compose(COMPOSE_FILE.read_text())) == []


def test_the_vendored_compose_schema_is_a_valid_draft4_schema() -> None:
    jsonschema.Draft4Validator.check_schema(json.loads(COMPOSE_SCHEMA.read_text()))


# (what to break in a copy of docker-compose.yml, what it becomes, a phrase the rejection must carry)
BROKEN_COPIES = {
    "misspelt key": ("stop_grace_period: 2m", "stop_grace_peroid: 2m", "'stop_grace_peroid' does not match"),
    "dangling depends_on": (
        "    depends_on:\n      redis:",
        "    depends_on:\n      cache:",
        "no service 'cache'",
    ),
    "depends_on cycle": (
        "    restart: unless-stopped\n\n  proxy:",
        "    restart: unless-stopped\n    depends_on: [proxy]\n\n  proxy:",
        "depends_on cycle",
    ),
    "waits on a dependency without healthcheck": (
        'test: ["CMD-SHELL", "REDISCLI_AUTH=',
        'disable: true\n      x-test: ["CMD-SHELL", "REDISCLI_AUTH=',
        "has no healthcheck",
    ),
    "undeclared named volume": ("redis-data:/data", "redisdata:/data", "volume 'redisdata' is not declared"),
    "variable without default": (
        "${INTERPLAY_MAX_JOB_SECONDS:-3600}",
        "${INTERPLAY_MAX_JOB_SECONDS}",
        "${INTERPLAY_MAX_JOB_SECONDS} has no default",
    ),
    "broken interpolation": (
        "${INTERPLAY_REDIS_MAXMEMORY:-2gb}",
        "${INTERPLAY REDIS_MAXMEMORY}",
        "invalid interpolation",
    ),
    "build context without Dockerfile": ("build: .", "build: ./tests", "no Dockerfile"),
    "untagged image": ("image: redis:7.4.2-alpine", "image: redis", "names no tag"),
    "bad duration": ("interval: 5s", "interval: 5 seconds", "'5 seconds' is not a 'duration'"),
    "bad port": ('"443:443"', '"443:44E"', "'443:44E' is not valid"),
    "missing app module": ("      - service.app:app\n", "      - service.ap:app\n", "no module 'service.ap'"),
    "missing app attribute": (
        "      - service.app:app\n",
        "      - service.app:application\n",
        "binds no 'application'",
    ),
    "unknown uvicorn option": ("      - --workers\n", "      - --worker\n", "No such option '--worker'"),
    "unknown interplay subcommand": (
        '"interplay", "worker"',
        '"interplay", "wrker"',
        "invalid choice: 'wrker'",
    ),
    "api published directly": (
        '    expose:\n      - "8000"',
        '    ports:\n      - "8000:8000"',
        "only the TLS proxy",
    ),
    "unknown setting": ("INTERPLAY_LOG_FORMAT: json", "INTERPLAY_LOG_FORMATT: json", "INTERPLAY_LOG_FORMATT"),
    "setting of the wrong type": ("${INTERPLAY_WORKER_CONCURRENCY:-2}", "two", "worker_concurrency"),
    "redis url naming no service": ("@redis:6379/0", "@cache:6379/0", "names no service"),
    # what keeps it closed
    "api keys may be left unset": (
        "${INTERPLAY_API_KEYS:?set INTERPLAY_API_KEYS (comma-separated keys)}",
        "${INTERPLAY_API_KEYS:-}",
        "INTERPLAY_API_KEYS must be required",
    ),
    "redis without a password": (
        "    secrets:\n      - redis_password\n    # The password goes",
        "    # The password goes",
        "Redis would take anyone",
    ),
    "redis with its default user on": ("user default off", "user default on", "Redis would take anyone"),
    "redis without its users file": ("--aclfile /tmp/users.acl", "", "Redis would take anyone"),
    "redis password with a default": (
        "file: ${INTERPLAY_REDIS_PASSWORD_FILE:?set INTERPLAY_REDIS_PASSWORD_FILE",
        "file: ${INTERPLAY_REDIS_PASSWORD_FILE:-./password",
        "Redis would take anyone",
    ),
    "redis url without the password": (
        "  INTERPLAY_REDIS_PASSWORD_FILE: /run/secrets/redis_password\n",
        "",
        "carries no password",
    ),
    "worker without the secret": (
        "  build: .\n  secrets:\n    - redis_password\n  environment:",
        "  build: .\n  environment:",
        "services.worker-solve.environment: INTERPLAY_REDIS_URL carries no password",
    ),
    "unknown worker queue": ('"--queues", "solve"', '"--queues", "solv"', "unknown workloads ['solv']"),
    "protected mode off": ("--protected-mode yes", "--protected-mode no", "protected-mode"),
    "no memory cap": ("--maxmemory ${INTERPLAY_REDIS_MAXMEMORY:-2gb}", "", "no --maxmemory"),
    "healthcheck without the password": (
        "REDISCLI_AUTH=$$(tr -d '\\\\r\\\\n' < /run/secrets/redis_password) ",
        "",
        "does not authenticate",
    ),
    "api host not told": ("      INTERPLAY_HOST: 0.0.0.0\n", "", "INTERPLAY_HOST is not '0.0.0.0'"),
}


@pytest.mark.parametrize("case", list(BROKEN_COPIES))
def test_a_broken_copy_of_the_compose_file_is_rejected(case: str) -> None:
    old, new, phrase = BROKEN_COPIES[case]
    text = COMPOSE_FILE.read_text()
    assert old in text, f"docker-compose.yml changed: update the {case!r} case"  # never pass vacuously
    problems = compose_problems(load_compose(text.replace(old, new, 1)))
    assert any(phrase in problem for problem in problems), problems


def test_interpolation_follows_docker_compose_grammar() -> None:
    problems: list[str] = []
    assert interpolate_string("$$HOME ${A:-x} ${B-y} ${C:?set C}", "t", problems) == "$HOME x y <required C>"
    assert problems == []
    interpolate_string("$PLAIN", "t", problems)
    assert problems == ["t: ${PLAIN} has no default (write ${PLAIN:-...})"]


SECRETS = {
    "INTERPLAY_API_KEYS": "key-1,key-2",
    "INTERPLAY_REDIS_PASSWORD_FILE": str(ROOT / "deploy" / "redis" / "interplay.acl"),  # a file that exists
}


def _docker_compose_config(tmp_path: Path, **variables: str) -> subprocess.CompletedProcess[str]:
    # Optional second opinion: CI needs no binary, but a machine that has one runs it too.
    binary = shutil.which("docker-compose")
    if binary is None:
        pytest.skip("no docker-compose binary here; the schema check above stands in for it")
    env_file = tmp_path / "empty.env"  # not a developer's .env beside the compose file
    env_file.write_text("")
    env = {key: value for key, value in os.environ.items() if key not in SECRETS} | variables
    return subprocess.run(
        [binary, "--env-file", str(env_file), "config", "-q"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_docker_compose_binary_accepts_the_file_when_installed(tmp_path: Path) -> None:
    result = _docker_compose_config(tmp_path, **SECRETS)
    assert result.returncode == 0, result.stderr


@pytest.mark.parametrize("missing", list(SECRETS))
def test_docker_compose_refuses_to_start_without_a_secret(tmp_path: Path, missing: str) -> None:
    given = {key: value for key, value in SECRETS.items() if key != missing}
    result = _docker_compose_config(tmp_path, **given)
    assert result.returncode != 0 and f"set {missing}" in result.stderr, result.stderr
    empty = _docker_compose_config(tmp_path, **given, **{missing: ""})  # set but empty: refused too
    assert empty.returncode != 0 and f"set {missing}" in empty.stderr, empty.stderr


def test_the_checker_sees_which_secrets_compose_requires() -> None:
    # The binary-free counterpart: both secrets appear, each only as a required interpolation.
    text = COMPOSE_FILE.read_text()
    for name in SECRETS:
        uses = re.findall(rf"\$\{{{name}(:?[-?]?)", text)
        assert uses and set(uses) == {":?"}, f"{name}: {uses}"


def test_compose_redis_keeps_queues_durable() -> None:
    text = COMPOSE_FILE.read_text()
    assert "--appendonly" in text and "noeviction" in text
    assert "--maxmemory ${INTERPLAY_REDIS_MAXMEMORY:-2gb}" in text


def test_makefile_offers_run_and_test() -> None:
    text = (ROOT / "Makefile").read_text()
    assert "\nrun:" in text and "\ntest:" in text
    assert "torch==2.13.0" in text


def test_the_image_carries_every_package_and_the_shipped_models() -> None:
    dockerfile = (ROOT / "Dockerfile").read_text()
    for package in ("schemas", "clients", "core", "cli", "service", "workers", "engine", "media"):
        assert f"COPY {package} {package}" in dockerfile, package
    assert "COPY models /app/models" in dockerfile and "INTERPLAY_MODELS_DIR=/app/models" in dockerfile


# --- the locks (scripts/lock.py): hashed, inside pyproject's ranges, past the CVE floors, closed ---

LOCK_FILE = ROOT / "requirements.lock"
# Security floors (pyproject.toml says why): pyproject must refuse anything below, and the locks too.
FLOORS = {
    "fastapi": "0.115.3",
    "starlette": "0.49.1",
    "python-multipart": "0.0.18",
    "pillow": "10.3",
}
HASH = re.compile(r"--hash=sha256:[0-9a-f]{64}")


def read_lock(text: str) -> dict[str, Version]:
    """name -> pinned version of a hashed lock; every pin must carry at least one sha256."""
    pins: dict[str, Version] = {}
    logical = re.sub(r"\\\n\s*", " ", text)  # join each pin with its continued --hash lines
    for number, raw in enumerate(logical.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        pin, *hashes = line.split(" --hash=")
        assert hashes and all(HASH.fullmatch("--hash=" + h.strip()) for h in hashes), f"{pin}: no sha256 hash"
        requirement = Requirement(pin)
        specifiers = list(requirement.specifier)
        assert len(specifiers) == 1 and specifiers[0].operator == "==", f"line {number}: {pin!r} is no pin"
        name = canonicalize_name(requirement.name)
        assert name not in pins, f"line {number}: {name} is pinned twice"
        pins[name] = Version(specifiers[0].version)
    return pins


@pytest.mark.parametrize("file", list(lock.LOCKS))
def test_each_lock_pins_every_dependency_within_pyproject_ranges_with_hashes(file: str) -> None:
    pins = read_lock((ROOT / file).read_text())
    assert not lock.UNLOCKED & set(pins), "torch is pinned by version from its own source, not in a lock"
    for requirement in lock.requirements(lock.LOCKS[file]):
        name = canonicalize_name(requirement.name)
        if name in lock.UNLOCKED or (requirement.marker and not requirement.marker.evaluate({"extra": ""})):
            continue
        assert name in pins, f"{name} ({requirement}) is not in {file}"
        assert requirement.specifier.contains(pins[name], prereleases=True), (
            f"{file} pins {name}=={pins[name]}, outside pyproject.toml's {requirement}"
        )


def test_the_image_and_make_install_the_same_releases() -> None:
    image, make = (read_lock((ROOT / file).read_text()) for file in lock.LOCKS)
    assert set(image) < set(make)
    assert {name: make[name] for name in image} == image


@pytest.mark.parametrize("file", list(lock.LOCKS))
def test_pyproject_and_the_locks_hold_the_security_floors(file: str) -> None:
    pins = read_lock((ROOT / file).read_text())
    ranges = {canonicalize_name(r.name): r.specifier for r in lock.requirements(lock.LOCKS[file])}
    for name, floor in FLOORS.items():
        name = canonicalize_name(name)
        lowest = [Version(s.version) for s in ranges[name] if s.operator in (">=", "==", "~=")]
        assert lowest and min(lowest) >= Version(floor), f"pyproject.toml lets {name} below {floor}"
        assert pins[name] >= Version(floor), f"{file} pins {name}=={pins[name]}, below {floor}"


@pytest.mark.parametrize("file", list(lock.LOCKS))
def test_each_lock_is_closed_under_the_dependencies_of_what_it_pins(file: str) -> None:
    # Checked from installed metadata, for the pins installed here at the locked version (a venv
    # that has moved on checks the rest the next time the locks are regenerated from it).
    pins = read_lock((ROOT / file).read_text())
    checked = 0
    for name, version in pins.items():
        try:
            if Version(importlib.metadata.version(name)) != version:
                continue
        except importlib.metadata.PackageNotFoundError:
            continue
        checked += 1
        for dependency in lock._requires(name, set()):
            dependency_name = canonicalize_name(dependency.name)
            if dependency_name in lock.UNLOCKED:
                continue
            assert dependency_name in pins, f"{name}=={version} needs {dependency}, not in {file}"
            assert dependency.specifier.contains(pins[dependency_name], prereleases=True), (
                f"{name}=={version} needs {dependency}; {file} pins {pins[dependency_name]}"
            )
    assert checked, f"no pin of {file} is installed here at its version: nothing was checked"


def test_the_image_and_make_install_the_locks_by_hash_then_the_project_alone() -> None:
    dockerfile = (ROOT / "Dockerfile").read_text()
    assert "COPY requirements.lock" in dockerfile
    assert "pip install --require-hashes --no-deps -r requirements.lock" in dockerfile
    assert "pip install --no-deps ." in dockerfile and "pip check" in dockerfile
    # torch pinned, from the CPU index unless a build names another (compose's gpu profile: CUDA's)
    assert re.search(r"ARG TORCH_INDEX=\S+/whl/cpu\n", dockerfile)
    assert "pip install --no-deps --index-url ${TORCH_INDEX} torch==2.13.0\n" in dockerfile
    assert "ENV INTERPLAY_HOST=0.0.0.0" in dockerfile  # its CMD binds 0.0.0.0: the API checks keys
    makefile = (ROOT / "Makefile").read_text()
    assert "--require-hashes --no-deps -r requirements-dev.lock" in makefile
    assert "--no-deps -e ." in makefile and "pip check" in makefile


NGINX_TEMPLATE = ROOT / "deploy" / "nginx" / "interplay.conf.template"


def _nginx_conf(tmp_path: Path, upstream: str, https_port: int, http_port: int) -> Path:
    """The proxy's template as the nginx image renders it (envsubst of the compose variables), on
    free ports, with a fresh self-signed certificate, inside a minimal main config."""
    tls = tmp_path / "tls"
    tls.mkdir()
    subprocess.run(
        ["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1", "-subj", "/CN=localhost",
         "-keyout", str(tls / "key.pem"), "-out", str(tls / "cert.pem")],
        check=True, capture_output=True, timeout=60,
    )  # fmt: skip
    site = NGINX_TEMPLATE.read_text()
    assert "${API_UPSTREAM}" in site and "${DNS_RESOLVER}" in site
    site = site.replace("${API_UPSTREAM}", upstream).replace("${DNS_RESOLVER}", "127.0.0.1")
    site = site.replace("/etc/nginx/tls", str(tls))
    site = site.replace("listen 443 ssl;", f"listen 127.0.0.1:{https_port} ssl;")
    site = site.replace("listen 80;", f"listen 127.0.0.1:{http_port};")
    (tmp_path / "site.conf").write_text(site)
    main = tmp_path / "nginx.conf"
    temp = {name: tmp_path / name for name in ("body", "proxy", "fastcgi", "uwsgi", "scgi")}
    main.write_text(
        f"daemon off;\nworker_processes 1;\npid {tmp_path / 'nginx.pid'};\n"
        f"error_log {tmp_path / 'error.log'};\n"
        "events { worker_connections 256; }\nhttp {\n  access_log off;\n"
        f"  client_body_temp_path {temp['body']};\n  proxy_temp_path {temp['proxy']};\n"
        f"  fastcgi_temp_path {temp['fastcgi']};\n  uwsgi_temp_path {temp['uwsgi']};\n"
        f"  scgi_temp_path {temp['scgi']};\n  include {tmp_path / 'site.conf'};\n}}\n"
    )
    return main


@pytest.mark.slow
def test_the_tls_proxy_config_passes_nginx_and_serves_the_api(tmp_path: Path, keyed_stack: Stack) -> None:
    """The real nginx binary (Debian's nginx-light: `make test` installs it): `nginx -t` accepts the
    compose proxy's config, and a running nginx serves the API over TLS only, refuses a body past
    its limit itself, and keeps the API's security headers."""
    nginx = shutil.which("nginx") or ("/usr/sbin/nginx" if Path("/usr/sbin/nginx").exists() else None)
    if nginx is None:
        if os.environ.get("CI"):
            pytest.fail("nginx is not installed (make test installs Debian's nginx-light)")
        pytest.skip("nginx is not installed")
    https_port, http_port = free_port(), free_port()
    upstream = keyed_stack.url.removeprefix("http://")
    conf = _nginx_conf(tmp_path, upstream, https_port, http_port)
    checked = subprocess.run([nginx, "-t", "-c", str(conf)], capture_output=True, text=True, timeout=30)
    assert checked.returncode == 0, checked.stderr
    process = subprocess.Popen([nginx, "-c", str(conf)], stderr=subprocess.PIPE)
    try:
        base = f"https://127.0.0.1:{https_port}"
        with httpx.Client(verify=False, timeout=10) as http:
            deadline = time.monotonic() + 10
            while True:
                try:
                    health = http.get(f"{base}/v1/health")
                    break
                except httpx.ConnectError:
                    assert time.monotonic() < deadline and process.poll() is None, "nginx did not start"
                    time.sleep(0.1)
            assert health.status_code == 200 and health.json()["status"] == "ok"
            assert health.headers["strict-transport-security"].startswith("max-age=")
            assert health.headers["x-content-type-options"] == "nosniff"  # the API's, passed through
            assert "server" not in health.headers or "nginx/" not in health.headers["server"]
            jobs = http.get(f"{base}/v1/jobs", headers={"Authorization": "Bearer alice-key"})
            assert jobs.status_code == 200, jobs.text
            assert http.get(f"{base}/v1/jobs").status_code == 401  # the API's keys still decide
            big = http.post(f"{base}/v1/jobs", content=b"x" * (22 * 1024 * 1024))
            assert big.status_code == 413
            # the operator's numbers: served by the API inside the network, not through the door
            assert http.get(f"{base}/metrics").status_code == 404
            plain = httpx.get(f"http://127.0.0.1:{http_port}/v1/health", follow_redirects=False)
            assert plain.status_code == 308 and plain.headers["location"].startswith("https://")
    finally:
        process.terminate()
        process.wait(10)

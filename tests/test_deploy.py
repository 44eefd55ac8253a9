"""Deployment files stay valid: docker-compose.yml against the Compose schema and the repo
(`tests/compose_check.py`, no docker-compose binary needed); Makefile targets; the image's contents.
"""

from __future__ import annotations

import json
import shutil
import subprocess

import jsonschema
import pytest

from tests.compose_check import (
    COMPOSE_FILE,
    COMPOSE_SCHEMA,
    ROOT,
    compose_problems,
    interpolate_string,
    load_compose,
)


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
        "    restart: unless-stopped\n\n  api:",
        "    restart: unless-stopped\n    depends_on: [worker]\n\n  api:",
        "depends_on cycle",
    ),
    "waits on a dependency without healthcheck": (
        'test: ["CMD", "redis-cli", "ping"]',
        "disable: true",
        "has no healthcheck",
    ),
    "undeclared named volume": ("redis-data:/data", "redisdata:/data", "volume 'redisdata' is not declared"),
    "variable without default": (
        "${INTERPLAY_MAX_JOB_SECONDS:-3600}",
        "${INTERPLAY_MAX_JOB_SECONDS}",
        "${INTERPLAY_MAX_JOB_SECONDS} has no default",
    ),
    "broken interpolation": ("${INTERPLAY_API_KEYS:-}", "${INTERPLAY API_KEYS}", "invalid interpolation"),
    "build context without Dockerfile": ("build: .", "build: ./tests", "no Dockerfile"),
    "untagged image": ("image: redis:7-alpine", "image: redis", "names no tag"),
    "bad duration": ("interval: 5s", "interval: 5 seconds", "'5 seconds' is not a 'duration'"),
    "bad port": ('"8000:8000"', '"8000:80OO"', "'8000:80OO' is not valid"),
    "missing app module": ('"service.app:app"', '"service.ap:app"', "no module 'service.ap'"),
    "missing app attribute": ('"service.app:app"', '"service.app:application"', "binds no 'application'"),
    "unknown uvicorn option": ('"--workers", "2"', '"--worker", "2"', "No such option '--worker'"),
    "unknown interplay subcommand": (
        '"interplay", "worker"',
        '"interplay", "wrker"',
        "invalid choice: 'wrker'",
    ),
    "published port is not the served one": ('"8000:8000"', '"8000:8080"', "serves on 8000"),
    "unknown setting": ("INTERPLAY_LOG_FORMAT: json", "INTERPLAY_LOG_FORMATT: json", "INTERPLAY_LOG_FORMATT"),
    "setting of the wrong type": ("${INTERPLAY_WORKER_CONCURRENCY:-2}", "two", "worker_concurrency"),
    "redis url naming no service": ("redis://redis:6379/0", "redis://cache:6379/0", "names no service"),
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


def test_docker_compose_binary_accepts_the_file_when_installed() -> None:
    # Optional second opinion: CI needs no binary, but a machine that has one runs it too.
    binary = shutil.which("docker-compose")
    if binary is None:
        pytest.skip("no docker-compose binary here; the schema check above stands in for it")
    result = subprocess.run([binary, "config", "-q"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr


def test_compose_redis_keeps_queues_durable() -> None:
    text = COMPOSE_FILE.read_text()
    assert "--appendonly" in text and "noeviction" in text


def test_makefile_offers_run_and_test() -> None:
    text = (ROOT / "Makefile").read_text()
    assert "\nrun:" in text and "\ntest:" in text
    assert "torch==2.13.0" in text


def test_the_image_carries_every_package_and_the_shipped_models() -> None:
    dockerfile = (ROOT / "Dockerfile").read_text()
    for package in ("schemas", "clients", "core", "cli", "service", "workers", "engine", "forests"):
        assert f"COPY {package} {package}" in dockerfile, package
    assert "COPY models /app/models" in dockerfile and "INTERPLAY_MODELS_DIR=/app/models" in dockerfile

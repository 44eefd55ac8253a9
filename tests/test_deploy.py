"""Deployment files stay valid: docker-compose parses the compose file, the Makefile has both targets."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_docker_compose_config_is_valid() -> None:
    binary = shutil.which("docker-compose")
    if binary is None:
        if os.environ.get("CI"):
            pytest.fail("CI must have Debian's docker-compose (.ci/run installs it)")
        pytest.skip("docker-compose is not installed here (apt-get install docker-compose)")
    result = subprocess.run([binary, "config", "-q"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr


def test_compose_redis_keeps_queues_durable() -> None:
    text = (ROOT / "docker-compose.yml").read_text()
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

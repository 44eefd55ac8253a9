"""The API process stays light: importing it must not import torch or the engine."""

from __future__ import annotations

from tests.stack import run_python


def test_importing_the_app_does_not_import_torch_or_the_engine() -> None:
    probe = (
        "import sys, service.app; "
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'engine')))"
    )
    result = run_python(
        ["-c", probe], env={"INTERPLAY_REDIS_URL": "redis://127.0.0.1:1/0", "PATH": "/usr/bin"}
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"


def test_the_client_imports_without_server_dependencies() -> None:
    probe = (
        "import sys, clients; "
        "heavy = {'fastapi', 'celery', 'torch', 'redis', 'engine'}; "
        "print(sorted({m.split('.')[0] for m in sys.modules} & heavy))"
    )
    result = run_python(["-c", probe], env={"PATH": "/usr/bin"})
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"

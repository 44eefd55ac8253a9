"""The sync client is generated from the async one: the checked-in file is current, and the check
that says so does fail when the source changes without regenerating, or the output is edited."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from scripts import unasync

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "unasync.py"


def run_check(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, str(SCRIPT), "--check", *args], capture_output=True, text=True, timeout=60
    )


@pytest.fixture
def copy(tmp_path: Path) -> tuple[Path, Path]:
    """A scratch copy of clients/_async and clients/_sync, laid out like the real ones."""
    source, target = tmp_path / "clients" / "_async", tmp_path / "clients" / "_sync"
    shutil.copytree(unasync.SOURCE_DIR, source, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(unasync.TARGET_DIR, target, ignore=shutil.ignore_patterns("__pycache__"))
    return source, target


def test_the_checked_in_sync_client_is_current() -> None:
    result = run_check()
    assert result.returncode == 0, result.stderr


def test_the_check_passes_on_an_untouched_copy(copy: tuple[Path, Path]) -> None:
    """So the failures below come from the mutation, not from checking a copy."""
    source, target = copy
    assert run_check("--source", str(source), "--target", str(target)).returncode == 0


def test_the_check_fails_when_the_source_changes_and_generation_fixes_it(copy: tuple[Path, Path]) -> None:
    source, target = copy
    client = source / "client.py"
    client.write_text(
        client.read_text()
        + '\n    async def ping(self) -> None:\n        await self._client.request("GET", "/v1/health")\n'
    )
    failed = run_check("--source", str(source), "--target", str(target))
    assert failed.returncode == 1
    assert "client.py: not generated from its source" in failed.stderr
    assert '+        self._client.request("GET", "/v1/health")' in failed.stderr

    unasync.generate(source, target)
    assert unasync.problems(source, target) == []
    generated = (target / "client.py").read_text()
    assert '    def ping(self) -> None:\n        self._client.request("GET"' in generated


def test_the_check_fails_when_a_generated_file_is_edited(copy: tuple[Path, Path]) -> None:
    source, target = copy
    generated = target / "forests.py"
    generated.write_text(generated.read_text().replace("def save_plot", "def save_picture"))
    found = unasync.problems(source, target)
    assert len(found) == 1 and found[0].startswith(f"{generated}: not generated")


def test_the_check_fails_on_a_missing_or_orphaned_generated_file(copy: tuple[Path, Path]) -> None:
    source, target = copy
    (target / "trajectories.py").unlink()
    (target / "leftover.py").write_text("")
    found = unasync.problems(source, target)
    assert found == [
        f"{target / 'trajectories.py'}: missing (run scripts/unasync.py)",
        f"{target / 'leftover.py'}: no source {source / 'leftover.py'} (delete it, or write its source)",
    ]
    unasync.generate(source, target)
    assert unasync.problems(source, target) == [] and not (target / "leftover.py").exists()


def test_every_generated_file_starts_with_the_do_not_edit_header() -> None:
    for path in unasync.expected_files(unasync.SOURCE_DIR, unasync.TARGET_DIR):
        first = path.read_text().splitlines()[0]
        assert first == f"# Generated from clients/_async/{path.name} by scripts/unasync.py: do not edit."


@pytest.mark.parametrize(
    ("async_line", "sync_line"),
    [
        ("import asyncio\nimport time\n", "import time\n"),
        ("await asyncio.sleep(delay)", "time.sleep(delay)"),
        ("from clients._async.forests import AsyncForests", "from clients._sync.forests import Forests"),
        ("async def get(self) -> AsyncJobs:", "def get(self) -> Jobs:"),
        ("async with AsyncClient() as api:", "with Client() as api:"),
        ("async for event in stream:", "for event in stream:"),
        ("response = await self._http.aclose()", "response = self._http.close()"),
        ("async def __aenter__(self):", "def __enter__(self):"),
        ("async def __aexit__(self, *exc):", "def __exit__(self, *exc):"),
        ("transport: httpx.AsyncBaseTransport", "transport: httpx.BaseTransport"),
        ("httpx.AsyncClient(base_url=url)", "httpx.Client(base_url=url)"),
        ('"""Asynchronous client."""', '"""Synchronous client."""'),
        # Words that only look async stay as they are.
        *[(text, text) for text in ("awaited = asyncio_free", "Asyncness", "waiter.aclosed")],
    ],
)
def test_each_substitution(async_line: str, sync_line: str) -> None:
    assert unasync.unasync_text(async_line) == sync_line

#!/usr/bin/env python3
"""Write the sync client from the async one: `clients/_async/*.py` -> `clients/_sync/*.py`.

After httpcore's scripts/unasync.py: each generated file is its source with token substitutions
(`async def` -> `def`, `await x` -> `x`, `AsyncClient` -> `Client`, ...) and a header saying it is
generated. `--check` writes nothing and exits 1 when a generated file is missing, stale or edited,
or a file in the target has no source (tests/clients/test_unasync.py runs it).

    python scripts/unasync.py            # regenerate clients/_sync/
    python scripts/unasync.py --check    # exit 1 if clients/_sync/ is not what this would write

Standard library only, so it runs before (or without) installing the project.
"""

from __future__ import annotations

import argparse
import difflib
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SOURCE_DIR = ROOT / "clients" / "_async"
TARGET_DIR = ROOT / "clients" / "_sync"
HANDWRITTEN = frozenset({"__init__.py"})
"""Files of both folders that are written by hand: the packages' docstrings say which is which."""

SUBSTITUTIONS: list[tuple[str, str]] = [
    # The sync twin sleeps with time.sleep; the source imports time anyway (for time.monotonic).
    (r"^import asyncio\n", ""),
    (r"\basyncio\.sleep\b", "time.sleep"),
    (r"\bclients\._async\b", "clients._sync"),
    (r"\basync def\b", "def"),
    (r"\basync with\b", "with"),
    (r"\basync for\b", "for"),
    (r"\bawait ", ""),
    (r"\baclose\b", "close"),
    (r"\b__aenter__\b", "__enter__"),
    (r"\b__aexit__\b", "__exit__"),
    # AsyncClient, AsyncJobs, AsyncForests, ..., and httpx's AsyncClient / AsyncBaseTransport.
    (r"\bAsync([A-Z]\w*)", r"\1"),
    (r"\bAsynchronous\b", "Synchronous"),
]
COMPILED = [(re.compile(pattern, re.MULTILINE), replacement) for pattern, replacement in SUBSTITUTIONS]


def header(source: Path) -> str:
    """The generated file's first line; names the source as clients/_async/x.py wherever the copy is."""
    name = f"{source.parent.parent.name}/{source.parent.name}/{source.name}"
    return f"# Generated from {name} by scripts/unasync.py: do not edit.\n"


def unasync_text(text: str) -> str:
    """`text` with every substitution applied, in order."""
    for pattern, replacement in COMPILED:
        text = pattern.sub(replacement, text)
    return text


def sources(source_dir: Path) -> list[Path]:
    return sorted(path for path in source_dir.glob("*.py") if path.name not in HANDWRITTEN)


def expected_files(source_dir: Path, target_dir: Path) -> dict[Path, str]:
    """What each generated file must hold, by its path in `target_dir`."""
    return {
        target_dir / source.name: header(source) + unasync_text(source.read_text())
        for source in sources(source_dir)
    }


def problems(source_dir: Path = SOURCE_DIR, target_dir: Path = TARGET_DIR) -> list[str]:
    """Why `target_dir` is not what generation would write (empty when it is current)."""
    found: list[str] = []
    expected = expected_files(source_dir, target_dir)
    for path, text in expected.items():
        if not path.exists():
            found.append(f"{path}: missing (run scripts/unasync.py)")
        elif (actual := path.read_text()) != text:
            diff = difflib.unified_diff(
                actual.splitlines(keepends=True), text.splitlines(keepends=True), str(path), "expected", n=1
            )
            found.append(f"{path}: not generated from its source (edited, or stale):\n{''.join(diff)}")
    for path in sorted(target_dir.glob("*.py")):
        if path.name not in HANDWRITTEN and path not in expected:
            found.append(f"{path}: no source {source_dir / path.name} (delete it, or write its source)")
    return found


def generate(source_dir: Path = SOURCE_DIR, target_dir: Path = TARGET_DIR) -> list[Path]:
    """Write every generated file that changes and delete those whose source is gone; what changed."""
    expected = expected_files(source_dir, target_dir)
    changed = []
    target_dir.mkdir(exist_ok=True)
    for path, text in expected.items():
        if not path.exists() or path.read_text() != text:
            path.write_text(text)
            changed.append(path)
    for path in sorted(target_dir.glob("*.py")):
        if path.name not in HANDWRITTEN and path not in expected:
            path.unlink()
            changed.append(path)
    return changed


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--check", action="store_true", help="write nothing; exit 1 if not current")
    parser.add_argument("--source", type=Path, default=SOURCE_DIR, help="the async modules")
    parser.add_argument("--target", type=Path, default=TARGET_DIR, help="where their sync twins go")
    args = parser.parse_args(argv)
    if args.check:
        if found := problems(args.source.resolve(), args.target.resolve()):
            print("\n".join(found), file=sys.stderr)
            return 1
        return 0
    for path in generate(args.source.resolve(), args.target.resolve()):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

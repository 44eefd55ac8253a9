"""Write the hashed locks from the venv the tests ran in.

- `requirements.lock`: what the image installs, `.[server,engine]` and their dependencies;
- `requirements-dev.lock`: what `make` installs, `.[server,engine,test,dev]` and theirs.

Both leave out torch, which is pinned by version and comes from the CPU index (Dockerfile) or the
CPU wheel on this machine's disk (Makefile), and the project itself; both are installed with
`pip install --require-hashes --no-deps`, so every file pip fetches must match a hash here. The
versions are what the venv holds (pip resolved them within pyproject.toml's ranges; the tests hold
the locks to those ranges and the security floors); the hashes, every file of that release on
PyPI, come from `uv pip compile --no-deps --generate-hashes`.

    .venv/bin/python -m scripts.lock        # needs uv (the dev extra) and PyPI
"""

from __future__ import annotations

import importlib.metadata
import shutil
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[1]
LOCKS = {
    "requirements.lock": ("server", "engine"),
    "requirements-dev.lock": ("server", "engine", "test", "dev"),
}
"""lock file -> the extras it holds"""
UNLOCKED = {"torch"}
"""pinned by version, from the CPU index or this machine's wheel (its hash differs per source)"""


def requirements(extras: tuple[str, ...]) -> list[Requirement]:
    """pyproject's base dependencies and those of `extras`."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    listed = [*project["dependencies"]]
    for extra in extras:
        listed += project["optional-dependencies"][extra]
    return [Requirement(text) for text in listed]


def _requires(name: str, extras: set[str]) -> list[Requirement]:
    """What the installed distribution `name` needs here, with `extras`, markers evaluated."""
    needed = []
    for text in importlib.metadata.requires(name) or []:
        requirement = Requirement(text)
        if requirement.marker is None or any(
            requirement.marker.evaluate({"extra": extra}) for extra in {"", *extras}
        ):
            needed.append(requirement)
    return needed


def installed_closure(extras: tuple[str, ...]) -> dict[str, str]:
    """Every distribution the project with `extras` needs, as installed here (name -> version),
    less torch; torch's own dependencies are in it (torch is installed with --no-deps)."""
    found: dict[str, str] = {}
    todo = [
        (requirement, set(requirement.extras))
        for requirement in requirements(extras)
        if requirement.marker is None or requirement.marker.evaluate({"extra": ""})
    ]
    seen: set[tuple[str, frozenset[str]]] = set()
    while todo:  # _requires has evaluated the markers of what it returns
        requirement, wanted = todo.pop()
        name = canonicalize_name(requirement.name)
        if (name, frozenset(wanted)) in seen:
            continue
        seen.add((name, frozenset(wanted)))
        if name not in UNLOCKED:
            found[name] = importlib.metadata.version(name)
        todo += [(dependency, set(dependency.extras)) for dependency in _requires(name, wanted)]
    return dict(sorted(found.items()))


def header(file: str, extras: tuple[str, ...]) -> str:
    installer = "the Dockerfile" if file == "requirements.lock" else "make"
    return (
        f"# What {installer} installs: `.[{','.join(extras)}]`'s dependencies less torch, at the versions\n"
        "# the tests ran with, each with the hashes of its release's files on PyPI; installed with\n"
        "# `pip install --require-hashes --no-deps -r` this file. Regenerate after changing\n"
        "# pyproject.toml or the venv: .venv/bin/python -m scripts.lock\n"
    )


def hashed(pins: dict[str, str]) -> str:
    uv = shutil.which("uv") or str(Path(sys.executable).with_name("uv"))
    with tempfile.TemporaryDirectory() as folder:
        source = Path(folder) / "pins.in"
        source.write_text("".join(f"{name}=={version}\n" for name, version in pins.items()))
        done = subprocess.run(
            [uv, "pip", "compile", "--no-deps", "--generate-hashes", "--no-header", "--no-annotate",
             "--python-version", "3.11", "--index-url", "https://pypi.org/simple", str(source)],
            check=True, capture_output=True, text=True, timeout=600,
        )  # fmt: skip
    return done.stdout


def main() -> int:
    for file, extras in LOCKS.items():
        (ROOT / file).write_text(header(file, extras) + hashed(installed_closure(extras)))
        print(f"wrote {file}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

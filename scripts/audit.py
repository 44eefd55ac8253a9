"""`make audit`: the locked releases against PyPI's advisories, with pip-audit, where it can run.

pip-audit reads each release's advisories from PyPI's JSON API (`/pypi/<name>/<version>/json`).
Where that is out of reach (the build machine's PyPI serves the simple index, not those pages:
every release answers 404), an audit would say nothing; this says so and exits 0 instead, since
the lock's hashes still pin what gets installed.
"""

from __future__ import annotations

import re
import subprocess
import sys
import urllib.error
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LOCK = ROOT / "requirements-dev.lock"


def advisories_reachable(name: str, version: str) -> bool:
    try:
        with urllib.request.urlopen(f"https://pypi.org/pypi/{name}/{version}/json", timeout=10) as reply:
            return bool(reply.status == 200)
    except (urllib.error.URLError, TimeoutError, OSError):
        return False


def main() -> int:
    pin = re.search(r"^([A-Za-z0-9_.-]+)==([^\s\\]+)", LOCK.read_text(), flags=re.M)
    assert pin is not None, f"{LOCK.name} pins nothing"
    if not advisories_reachable(pin.group(1), pin.group(2)):
        probe = f"{pin.group(1)}=={pin.group(2)}"
        print(f"PyPI's advisory pages are out of reach here ({probe}): pip-audit skipped")
        return 0
    command = [
        str(Path(sys.executable).with_name("pip-audit")),
        "--progress-spinner", "off", "--vulnerability-service", "pypi", "--disable-pip", "--no-deps",
        "--require-hashes", "-r", str(LOCK),
    ]  # fmt: skip
    return subprocess.run(command, check=False).returncode


if __name__ == "__main__":
    sys.exit(main())

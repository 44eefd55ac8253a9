"""The client installs with httpx and pydantic alone: importing every client module, both twins and
the generator's output included, may load nothing else outside the standard library."""

from __future__ import annotations

import json

from tests.stack import run_python

ALLOWED = [
    *("httpx", "httpcore", "anyio", "sniffio", "h11", "idna", "certifi"),  # httpx and its dependencies
    *("pydantic", "pydantic_core", "typing_extensions", "annotated_types", "typing_inspection"),
    *("clients", "schemas"),  # the package itself, and the wire schemas it ships with
]
# A finder that refuses any other top-level module, as a venv with only httpx and pydantic would.
PROBE = """
import json, sys
allowed = set(json.loads(sys.argv[1]))
class OnlyAllowed:
    def find_spec(self, name, path=None, target=None):
        top = name.split(".")[0]
        if top in sys.stdlib_module_names or top in allowed or top.startswith("_sysconfigdata"):
            return None
        raise ImportError(f"the client imported {name}")
sys.meta_path.insert(0, OnlyAllowed())
import clients, clients.cli, clients.client, clients.forests, clients.trajectories
from clients import AsyncClient, Client
print("imported")
"""


def test_the_client_imports_with_only_httpx_and_pydantic() -> None:
    result = run_python(["-c", PROBE, json.dumps(ALLOWED)], env={"PATH": "/usr/bin"})
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "imported"

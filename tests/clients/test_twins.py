"""`Client` and `AsyncClient` (and each namespace and result pair) offer the same methods with the
same signatures, the async ones coroutines. The only differences allowed are the documented ones:

- `close` / `__enter__` / `__exit__` are `aclose` / `__aenter__` / `__aexit__` in the async twin;
- a type named `AsyncX` in an async signature is `X` in the sync one (`AsyncForestSolution`,
  `httpx.AsyncBaseTransport`, ...).
"""

from __future__ import annotations

import asyncio
import importlib
import inspect
import pkgutil
import re
from collections.abc import Callable
from typing import Any

import pytest

import clients
import clients._async
from clients import AsyncClient, Client

RENAMED = {"close": "aclose", "__enter__": "__aenter__", "__exit__": "__aexit__"}
"""sync name -> async name"""
SYNC_ONLY_CALLS = {"__init__"}
"""Methods that are plain functions in both twins (they do no I/O)."""


def twin_pairs() -> list[tuple[type, type]]:
    """(sync class, async class) for every class the async source defines, found by module."""
    pairs = []
    for module_info in pkgutil.iter_modules(clients._async.__path__):
        async_module = importlib.import_module(f"clients._async.{module_info.name}")
        sync_module = importlib.import_module(f"clients._sync.{module_info.name}")
        for name, cls in vars(async_module).items():
            if inspect.isclass(cls) and cls.__module__ == async_module.__name__:
                pairs.append((getattr(sync_module, name.removeprefix("Async")), cls))
    return pairs


PAIRS = twin_pairs()


def own_methods(cls: type) -> dict[str, Callable[..., Any]]:
    """Public methods (and the dunders that matter) the class itself defines, not pydantic's."""
    return {
        name: value
        for name, value in vars(cls).items()
        if inspect.isfunction(value)
        and value.__qualname__.startswith(f"{cls.__name__}.")
        and (not name.startswith("_") or name in {"__init__", *RENAMED, *RENAMED.values()})
    }


def as_sync(signature: inspect.Signature) -> str:
    return re.sub(r"\bAsync(?=[A-Z])", "", str(signature))


def test_every_twin_pair_is_found() -> None:
    names = {sync.__name__ for sync, _ in PAIRS}
    assert names == {
        "Client",
        "Jobs",
        "Forests",
        "ForestSolution",
        "Models",
        "CoverageSolution",
        "CoverageEvaluation",
    }
    assert (Client, AsyncClient) in PAIRS
    assert clients.Client.__module__ == "clients._sync.client"  # the public name is the generated one


@pytest.mark.parametrize(("sync_cls", "async_cls"), PAIRS, ids=[sync.__name__ for sync, _ in PAIRS])
def test_twins_have_the_same_methods_and_signatures(sync_cls: type, async_cls: type) -> None:
    sync_methods, async_methods = own_methods(sync_cls), own_methods(async_cls)
    assert sorted(RENAMED.get(name, name) for name in sync_methods) == sorted(async_methods)
    for name, sync_method in sync_methods.items():
        async_method = async_methods[RENAMED.get(name, name)]
        assert as_sync(inspect.signature(async_method)) == str(inspect.signature(sync_method)), name
        assert not inspect.iscoroutinefunction(sync_method), name
        if name not in SYNC_ONLY_CALLS:
            assert inspect.iscoroutinefunction(async_method), f"{async_cls.__name__}.{async_method.__name__}"


@pytest.mark.parametrize(("sync_cls", "async_cls"), PAIRS, ids=[sync.__name__ for sync, _ in PAIRS])
def test_twin_models_have_the_same_fields(sync_cls: type, async_cls: type) -> None:
    sync_fields = getattr(sync_cls, "model_fields", {})
    assert sync_fields.keys() == getattr(async_cls, "model_fields", {}).keys()


def test_both_clients_hold_the_same_namespaces() -> None:
    """Instance attributes are invisible to the class comparison: jobs, forests, models."""
    sync_client, async_client = Client("http://127.0.0.1:9"), AsyncClient("http://127.0.0.1:9")
    try:

        def namespaces(client: object) -> dict[str, str]:
            return {name: type(value).__name__ for name, value in vars(client).items() if name[0] != "_"}

        assert namespaces(sync_client) == {"jobs": "Jobs", "forests": "Forests", "models": "Models"}
        assert {name: f"Async{kind}" for name, kind in namespaces(sync_client).items()} == namespaces(
            async_client
        )
    finally:
        sync_client.close()
        asyncio.run(async_client.aclose())

"""The clients, after replicate-python: `client.jobs.create / get / list / cancel / wait`.

`AsyncClient` (clients/_async/client.py) is the one source; `Client` (clients/_sync/client.py) is
generated from it by `scripts/unasync.py`, so the two have the same methods, one awaited.
"""

from clients._async.client import AsyncClient, AsyncJobs
from clients._sync.client import Client, Jobs
from clients._wire.core import DEFAULT_URL, RETRY_STATUSES, ClientCore, ProgressHook

__all__ = [
    "DEFAULT_URL",
    "RETRY_STATUSES",
    "AsyncClient",
    "AsyncJobs",
    "Client",
    "ClientCore",
    "Jobs",
    "ProgressHook",
]

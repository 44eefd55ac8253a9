"""The Interplay Python client: `Client` and `AsyncClient` (httpx), typed models, one error path.

Installs without the server's dependencies: `pip install interplay` brings httpx and pydantic only.
"""

from clients.client import AsyncClient, Client
from clients.errors import APIError, JobCanceled, JobFailed, JobTimeout
from schemas.jobs import Event, Job, JobList

__all__ = [
    "APIError",
    "AsyncClient",
    "Client",
    "Event",
    "Job",
    "JobCanceled",
    "JobFailed",
    "JobList",
    "JobTimeout",
]

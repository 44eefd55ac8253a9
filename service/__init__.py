"""The HTTP front end (FastAPI) only: validates, stores jobs, enqueues them by task name.

Shared infrastructure lives in `core`; never imports torch or the engine."""

__version__ = "0.1.0"

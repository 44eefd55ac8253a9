"""The FastAPI front end: validates, stores jobs, enqueues them by task name. Never imports torch."""

__version__ = "0.1.0"

"""Celery workers: thin tasks that run engine handlers with progress and cooperative cancellation."""

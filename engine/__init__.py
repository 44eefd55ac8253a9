"""The science: games, solvers and evaluators. Pure Python + torch (+ scipy, shapely).

Never imports FastAPI, Celery or httpx: usable as a library or from a notebook.
"""

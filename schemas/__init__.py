"""Wire schemas: the one definition of every JSON shape that crosses a process boundary.

Imports only pydantic, so the API, the workers and the client library all share these models
without dragging in torch or FastAPI.
"""

"""Infrastructure the API (`service`) and the workers (`workers`) share, and neither owns.

`config` (settings from the environment), `logs` (JSON/text logging with job context),
`celery_app` (the one Celery configuration both sides derive from), `jobstore` (the Redis layout
and Lua scripts of jobs, events and artifacts), `modelstore` (trained and shipped trajectory
models), `gcpause` (pausing the collector around big acyclic payloads). Imports neither FastAPI
nor torch nor the engine.
"""

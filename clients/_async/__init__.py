"""The one source of both clients: `AsyncClient` and its namespaces, edited by hand.

`scripts/unasync.py` writes the sync twin of every module here into `clients/_sync/` (check with
`python scripts/unasync.py --check`). Write code that reads right after its substitutions: no
`(await x).attr` (name the awaited value instead), and words like `AsyncX` only where `X` is meant
in the sync file.
"""

"""The sync client, `Client` and its namespaces: every module here except this one is generated.

`python scripts/unasync.py` writes them from `clients/_async/`; edit those, never these.
"""

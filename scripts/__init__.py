"""Developer scripts (not installed): `python scripts/<name>.py` from the repository root."""

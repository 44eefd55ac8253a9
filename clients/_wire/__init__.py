"""What the async and the sync client share, with no I/O: requests built, retry rules, responses read.

`clients/_async/` (the source) and `clients/_sync/` (generated from it) only send, await and sleep;
everything here is plain functions and models, so the twins cannot drift in what they send.
"""

"""The `interplay` command and the embedded stack it starts.

`cli.main` is the console script: the client's commands come from `clients.cli`, the server's
(`serve`, `worker`, `predictor`) are added here and import the server packages only when run,
so `interplay submit` works with the client install alone.
"""

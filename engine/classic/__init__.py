"""Small games with known equilibria (SPEC §1): matrix games and continuous games, and their jobs."""

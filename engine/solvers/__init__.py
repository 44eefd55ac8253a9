"""Solvers share one shape (`engine.solvers.base.Solver`): `step()` -> metrics, `strategy()`."""

"""The forest family's job handlers: `forest.solve`, `forest.evaluate` and `policy.train`."""

from engine.forest.jobs.solve import evaluate_forest, solve_forest
from engine.forest.jobs.train import train_policy

HANDLERS = {"forest.solve": solve_forest, "forest.evaluate": evaluate_forest, "policy.train": train_policy}

"""The science: games, solvers and evaluators. Pure Python + torch (+ scipy, shapely).

Never imports FastAPI, Celery or httpx: usable as a library or from a notebook.
"""

import torch as _torch

# Adam's moment estimates for idle units decay into denormal floats, which made DeepFP's CPU steps
# 10× slower after ~1000 games. Flushing them to zero must happen before torch starts its thread
# pool (threads copy the flag when created), so it is set when the engine is first imported.
_torch.set_flush_denormal(True)

"""Forest helpers of the client: `client.forests.upload(...)` and `client.solve_forest(...)`.

The classes are generated twins (clients/_async/forests.py -> clients/_sync/forests.py); the
requests they send are built in clients/_wire/forests.py.
"""

from clients._async.forests import AsyncForests, AsyncForestSolution
from clients._sync.forests import Forests, ForestSolution
from clients._wire.forests import IMAGE_TYPES

__all__ = ["IMAGE_TYPES", "AsyncForestSolution", "AsyncForests", "ForestSolution", "Forests"]

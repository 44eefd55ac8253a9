"""`/`: the web page (static files under `service/static/`, no build step), public like the API's
description; its calls to the API carry the key the person types in."""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter
from fastapi.responses import FileResponse

STATIC_DIR = Path(__file__).resolve().parents[1] / "static"
router = APIRouter(tags=["page"])


@router.get(
    "/",
    operation_id="page",
    response_class=FileResponse,
    responses={
        200: {"description": "The web page.", "content": {"text/html": {"schema": {"type": "string"}}}}
    },
)
async def page() -> FileResponse:
    """The web page: forests, coverage, trajectories and your jobs, over this API."""
    return FileResponse(
        STATIC_DIR / "index.html", media_type="text/html", headers={"Cache-Control": "no-cache"}
    )

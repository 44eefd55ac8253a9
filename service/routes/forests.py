"""/v1/forests: upload a forest (image, tree list or preset), read it back, render it."""

from __future__ import annotations

import json
import re
import uuid
from typing import Annotated

import anyio
import numpy as np
from fastapi import APIRouter, Depends, Path, Request, Response
from pydantic import ValidationError
from starlette.applications import Starlette
from starlette.datastructures import UploadFile

from media.images import GRID, ForestImageError, density_from_image
from media.presets import PRESET_TREES
from media.records import ForestData
from media.render import render_forest
from schemas.forests import UUID_PATTERN, ForestCreate, ForestInfo
from schemas.problems import FieldError
from service.deps import ForestStoreDep, OwnerDep, SettingsDep
from service.middleware import BodyTooLargeError
from service.problems import (
    ProblemError,
    problem_responses,
    quota_problem,
    storage_problem,
    validation_problem,
)
from service.store import QuotaExceededError

router = APIRouter(prefix="/v1/forests", tags=["forests"])


def _forest_id(
    forest_id: Annotated[
        str, Path(description="The forest id returned at upload (any other string is 404).")
    ],
) -> str:
    """Ids are opaque to clients: one this API never issues is not found, and never reaches a key."""
    if re.fullmatch(UUID_PATTERN, forest_id) is None:
        raise ProblemError(404, f"no forest {forest_id!r}", code="forest_not_found")
    return forest_id


ForestIdPath = Annotated[str, Depends(_forest_id)]
MAX_TREES_TOTAL = 1e9
IMAGE_FIELDS = ("file", "density", "trees_total")

UPLOAD_BODY = {
    "requestBody": {
        "required": True,
        "content": {
            "application/json": {"schema": {"$ref": "#/components/schemas/ForestCreate"}},
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "required": ["file"],
                    "additionalProperties": False,
                    "properties": {
                        "file": {
                            "type": "string",
                            "format": "binary",
                            "description": "PNG or JPEG, <= 4096²",
                        },
                        "density": {
                            "type": "string",
                            "enum": ["dark", "bright"],
                            "default": "dark",
                            "description": "which pixels are trees",
                        },
                        "trees_total": {
                            "type": "number",
                            "exclusiveMinimum": 0,
                            "maximum": MAX_TREES_TOTAL,
                            "default": PRESET_TREES,
                            "description": "trees in the whole forest",
                        },
                    },
                },
                "encoding": {"file": {"contentType": "image/png, image/jpeg"}},
            },
        },
    }
}


def _info(record: dict) -> ForestInfo:
    forest_id = str(record["id"])
    return ForestInfo(
        id=forest_id,
        kind=record["kind"],
        trees_total=float(record["trees_total"]),
        preset=record.get("preset") or None,
        name=record.get("name") or None,
        grid_size=int(record["grid_size"]) if record.get("grid_size") else None,
        tree_count=int(record["tree_count"]) if record.get("tree_count") else None,
        created_at=record["created_at"],
        urls={"self": f"/v1/forests/{forest_id}", "image": f"/v1/forests/{forest_id}/image.png"},
    )


def decode_limiter(app: Starlette) -> anyio.CapacityLimiter:
    """The process's bound on images decoded at once (`max_upload_decodes`: a 4096² decode holds
    ~300 MB), made at first use; uploads past it wait their turn."""
    limiter: anyio.CapacityLimiter | None = getattr(app.state, "decode_limiter", None)
    if limiter is None:  # no await since the check: one event loop never makes two
        limiter = app.state.decode_limiter = anyio.CapacityLimiter(app.state.settings.max_upload_decodes)
    return limiter


def owner_decode_lock(app: Starlette, owner: str) -> anyio.Lock:
    """One decode at a time per key and process: a key's uploads queue behind each other, not in
    front of everyone else's, so with two decoders another key always finds one (one lock per
    configured key, and 'public')."""
    locks: dict[str, anyio.Lock] = app.state.__dict__.setdefault("owner_decode_locks", {})
    return locks.setdefault(owner, anyio.Lock())


async def decode(app: Starlette, data: bytes, trees_are: str, owner: str = "public") -> np.ndarray:
    """`density_from_image` in a thread: one at a time for `owner`, at most `max_upload_decodes` at
    once in this process."""
    async with owner_decode_lock(app, owner):
        return await anyio.to_thread.run_sync(
            density_from_image, data, trees_are, limiter=decode_limiter(app)
        )


async def _from_image(request: Request, owner: str) -> tuple[str, float, bytes, dict]:
    try:
        form = await request.form(max_files=1, max_fields=4)
    except BodyTooLargeError as error:  # the limit was passed while the parts streamed in
        raise ProblemError(
            413, str(error.detail), code="body_too_large", headers={"Connection": "close"}
        ) from error
    except Exception as error:  # malformed multipart of any kind
        raise ProblemError(400, f"the multipart body could not be parsed: {error}") from error
    unknown = sorted(set(form.keys()) - set(IMAGE_FIELDS))
    if unknown:
        raise ProblemError(
            422,
            f"unknown multipart field(s) {unknown}; send {', '.join(IMAGE_FIELDS)}",
            errors=[FieldError(pointer=f"/{name}", message="unknown field") for name in unknown],
        )
    upload = form.get("file")
    if not isinstance(upload, UploadFile):
        raise ProblemError(
            422,
            "send the image as the multipart field 'file'",
            errors=[FieldError(pointer="/file", message="required: a PNG or JPEG file")],
        )
    trees_are = str(form.get("density", "dark"))
    try:
        trees_total = float(str(form.get("trees_total", PRESET_TREES)))
    except ValueError:  # an empty field too: a number is what the document promises to take
        trees_total = float("nan")
    if not 0 < trees_total <= MAX_TREES_TOTAL:  # also rejects NaN
        raise ProblemError(
            422,
            f"trees_total must be a number in (0, {MAX_TREES_TOTAL:g}]",
            errors=[FieldError(pointer="/trees_total", message="out of range")],
        )
    data = await upload.read()
    try:
        grid = await decode(request.app, data, trees_are, owner)
    except ForestImageError as error:
        pointer = "/density" if "density must" in str(error) else "/file"
        raise ProblemError(
            error.status, str(error), errors=[FieldError(pointer=pointer, message=str(error))]
        ) from error
    if grid.sum() <= 0:
        raise ProblemError(
            422,
            "the image has no trees inside its inscribed circle (try density=bright)",
            errors=[FieldError(pointer="/file", message="no trees")],
        )
    return "image", trees_total, grid.astype(np.float32).tobytes(), {"grid_size": GRID}


def _from_json(raw: bytes) -> tuple[str, float, bytes, dict]:
    try:
        json.loads(raw)  # malformed JSON is a 400 here too, with the stdlib's message as elsewhere
    except (ValueError, RecursionError) as error:
        raise ProblemError(400, f"the body is not valid JSON: {error}", code="malformed_json") from error
    try:  # strict, from the text: JSON's own types only ("0.5" is no coordinate), as the document says
        forest = ForestCreate.model_validate_json(raw, strict=True)
    except ValidationError as error:
        raise validation_problem(error, ()) from error
    if (forest.trees is None) == (forest.preset is None):
        raise ProblemError(
            422,
            "send exactly one of 'trees' and 'preset'",
            errors=[FieldError(pointer="", message="one of trees, preset")],
        )
    if forest.preset is not None:
        return "preset", PRESET_TREES, b"", {"preset": forest.preset, "name": forest.name}
    points = np.asarray(forest.trees, dtype=np.float64)
    outside = np.flatnonzero(np.hypot(points[:, 0], points[:, 1]) > 1.0)
    if outside.size:
        index = int(outside[0])
        message = f"tree {index} at {points[index].tolist()} lies outside the unit disk ({outside.size} do)"
        raise ProblemError(422, message, errors=[FieldError(pointer=f"/trees/{index}", message=message)])
    return "trees", float(len(points)), points.tobytes(), {"tree_count": len(points), "name": forest.name}


@router.post(
    "",
    operation_id="forests-upload",
    status_code=201,
    response_model=ForestInfo,
    openapi_extra=UPLOAD_BODY,
    responses=problem_responses(400, 401, 413, 415, 422, 429, 503),
)
async def create_forest(
    request: Request, response: Response, forests: ForestStoreDep, owner: OwnerDep, settings: SettingsDep
) -> ForestInfo:
    """Upload a forest: multipart PNG/JPEG (`file`, `density`, `trees_total`), or JSON trees / preset.
    A key keeps at most `max_forests` of them (429 past it: delete some)."""
    if await forests.count(owner) >= settings.max_forests:  # before the body is read and decoded
        raise _quota_exceeded(settings.max_forests)
    try:  # the key's upload rate, also before the body is read: a flood costs a round trip each
        await forests.spend_upload_token(owner, settings.upload_rate, settings.upload_burst)
    except QuotaExceededError as error:
        raise quota_problem(error, settings, "uploads") from error
    media = request.headers.get("content-type", "").split(";", 1)[0].strip().lower()
    if media == "multipart/form-data":
        kind, trees_total, data, extra = await _from_image(request, owner)
    elif media in ("application/json", "") or media.endswith("+json"):
        kind, trees_total, data, extra = _from_json(await request.body())
    else:
        raise ProblemError(415, f"send multipart/form-data (an image) or application/json, not {media}")
    forest_id = str(uuid.uuid4())
    try:
        record = await forests.create(
            forest_id,
            owner,
            kind,
            trees_total,
            data,
            max_forests=settings.max_forests,
            max_stored_bytes=settings.max_stored_bytes,
            **extra,
        )
    except QuotaExceededError as error:  # the count above raced with other uploads: the store decides
        if error.which == "storage":
            raise storage_problem(settings) from error
        raise _quota_exceeded(settings.max_forests) from error
    response.headers["Location"] = f"/v1/forests/{forest_id}"
    return _info(record)


def _quota_exceeded(cap: int) -> ProblemError:
    # No Retry-After: a storage quota frees up when forests are deleted, not with time.
    return ProblemError(
        429,
        f"this API key keeps {cap} forests, its quota: DELETE /v1/forests/{{id}} those no longer needed",
        code="quota_exceeded",
    )


@router.get(
    "/{forest_id}",
    operation_id="forests-get",
    response_model=ForestInfo,
    responses=problem_responses(401, 404, 422, 503),
)
async def get_forest(forest_id: ForestIdPath, forests: ForestStoreDep, owner: OwnerDep) -> ForestInfo:
    """A forest's metadata."""
    record = await forests.get(forest_id, owner)
    if record is None:
        raise ProblemError(404, f"no forest {forest_id!r}", code="forest_not_found")
    return _info(record)


@router.delete(
    "/{forest_id}",
    operation_id="forests-delete",
    status_code=204,
    response_class=Response,
    responses=problem_responses(401, 404, 422, 503),
)
async def delete_forest(forest_id: ForestIdPath, forests: ForestStoreDep, owner: OwnerDep) -> Response:
    """Delete one of your forests, freeing its place in your quota; jobs that read it later fail."""
    if not await forests.delete(forest_id, owner):
        raise ProblemError(404, f"no forest {forest_id!r}", code="forest_not_found")
    return Response(status_code=204)


def _render(record: dict) -> bytes:
    forest = ForestData.from_record(record)
    return render_forest(density=forest.density, trees=forest.trees)


@router.get(
    "/{forest_id}/image.png",
    operation_id="forests-image",
    response_class=Response,
    responses={
        200: {
            "content": {"image/png": {"schema": {"type": "string", "format": "binary"}}},
            "description": "The forest, drawn.",
        },
        **problem_responses(401, 404, 422, 503),
    },
)
async def forest_image(forest_id: ForestIdPath, forests: ForestStoreDep, owner: OwnerDep) -> Response:
    """A rendering of the forest: trees green, darker where denser."""
    record = await forests.get(forest_id, owner, with_data=True)
    if record is None:
        raise ProblemError(404, f"no forest {forest_id!r}", code="forest_not_found")
    return Response(content=await anyio.to_thread.run_sync(_render, record), media_type="image/png")

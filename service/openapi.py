"""The OpenAPI document at /openapi.json, made the exact contract of the service.

FastAPI's document describes what its routes declare; several routes do their own parsing (the
forest upload, the job input, checked against the schema of its type), so the document is finished
here: every schema it refers to is in it, `POST /v1/jobs` takes one branch per job type this
deployment offers, validation errors are problem+json like every other error, and responses carry
the headers and OpenAPI links (create a job, then read, cancel, follow or delete it) that clients
and stateful testers follow.
"""

from __future__ import annotations

import copy
import re
from collections.abc import Iterator
from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from fastapi.routing import APIRoute
from pydantic import BaseModel
from pydantic.json_schema import models_json_schema

from core import modelstore
from core.config import Settings
from schemas.forests import ForestCreate
from schemas.job_types import JobTypeSpec, offered_job_types
from schemas.jobs import JobCreate
from schemas.problems import PROBLEM_CONTENT_TYPE, Problem

REF_PREFIX = "#/components/schemas/"
PROBLEM_REF = {"$ref": f"{REF_PREFIX}Problem"}
FASTAPI_VALIDATION_SCHEMAS = ("HTTPValidationError", "ValidationError")
"""FastAPI's default 422 body; this service answers every 422 as a Problem instead"""


def operation_id(route: APIRoute) -> str:
    """`resource-verb` for a route without an explicit `operation_id` (every route of this service
    has one; this keeps a route added without one in the same scheme): the router's tag, then the
    words of the function's name that are not the resource, e.g. `delete_forest` -> `forests-delete`."""
    resource = route.tags[0] if route.tags else ""
    resource_words = {str(resource), str(resource).rstrip("s")}
    verb = "-".join(word for word in route.name.split("_") if word not in resource_words)
    return f"{resource}-{verb}" if resource and verb else str(resource or route.name).replace("_", "-")


def job_create_variant_name(spec: JobTypeSpec) -> str:
    """`matrix.solve` -> `MatrixSolveJobCreate`: the component of that job type's request body."""
    return "".join(part.capitalize() for part in re.split(r"[._-]", spec.name)) + "JobCreate"


def _json_schemas(models: list[type[BaseModel]]) -> dict[str, Any]:
    """The validation JSON schemas of `models` and of every model they use, keyed by component name."""
    _refs, top = models_json_schema(
        [(model, "validation") for model in models], ref_template=REF_PREFIX + "{model}"
    )
    schemas: dict[str, Any] = top.get("$defs", {})  # every model given lands here, by its name
    return schemas


def _add_components(components: dict[str, Any], schemas: dict[str, Any]) -> None:
    """Adds the schemas FastAPI did not generate; one it did (the same model, perhaps in its
    serialization form, as for Problem) stays as it is."""
    for name, schema in schemas.items():
        components.setdefault(name, schema)


def _job_create_schemas(base: dict[str, Any], specs: list[JobTypeSpec]) -> dict[str, Any]:
    """`JobCreate` as one branch per offered job type, its `input` that type's input schema; the
    route validates the same way (type first, then the input against that type's model)."""
    metadata = base["properties"]["metadata"]
    variants: dict[str, Any] = {}
    for spec in specs:
        variants[job_create_variant_name(spec)] = {
            "title": job_create_variant_name(spec),  # generated clients name their classes by it
            "description": f"`{spec.name}`: {spec.description}",
            "type": "object",
            "additionalProperties": False,
            "required": ["type", "input"],
            "properties": {
                "type": {"type": "string", "const": spec.name},
                "input": {"$ref": REF_PREFIX + spec.input_model.__name__},
                "metadata": metadata,
            },
        }
    mapping = {spec.name: REF_PREFIX + job_create_variant_name(spec) for spec in specs}
    union = {
        "title": base.get("title", "JobCreate"),
        "description": base.get("description", ""),
        "oneOf": [{"$ref": reference} for reference in mapping.values()],
        "discriminator": {"propertyName": "type", "mapping": mapping},
    }
    return {"JobCreate": union, **variants}


def _reserve_shipped_model_names(components: dict[str, Any]) -> None:
    """A training job may not take a shipped model's name (nor 'cvm'): the names are this
    deployment's, so the document states them rather than the static input schema."""
    reserved = sorted({"cvm", *modelstore.shipped_models()})
    for component in ("TrajectoryTrainInput", "PolicyTrainInput"):
        train = components.get(component)
        if train is not None:
            train["properties"]["name"]["not"] = {"enum": reserved}


def _operations(document: dict[str, Any]) -> Iterator[tuple[str, str, dict[str, Any]]]:
    for path, item in document.get("paths", {}).items():
        for method, operation in item.items():
            if isinstance(operation, dict) and "responses" in operation:
                yield path, method, operation


def _problems_for_validation_errors(document: dict[str, Any]) -> None:
    """FastAPI documents its own 422 body on routes with parameters; the handlers send a Problem."""
    for _path, _method, operation in _operations(document):
        for response in operation["responses"].values():
            content = response.get("content", {})
            schema = content.get("application/json", {}).get("schema", {})
            if schema.get("$ref", "").removeprefix(REF_PREFIX) in FASTAPI_VALIDATION_SCHEMAS:
                response["description"] = "Invalid request"
                response["content"] = {PROBLEM_CONTENT_TYPE: {"schema": dict(PROBLEM_REF)}}
    schemas = document["components"]["schemas"]
    for name in FASTAPI_VALIDATION_SCHEMAS:
        schemas.pop(name, None)


RESPONSE_HEADERS: dict[str, dict[str, Any]] = {
    "Location": {"description": "The created resource.", "required": True, "schema": {"type": "string"}},
    "Preference-Applied": {
        "description": "`wait=N` when the request's `Prefer: wait=N` was honoured.",
        "schema": {"type": "string"},
    },
    "Retry-After": {"description": "Seconds to wait before retrying.", "schema": {"type": "string"}},
    "WWW-Authenticate": {"description": "The authentication scheme expected.", "schema": {"type": "string"}},
}
HEADERS_BY_OPERATION: dict[tuple[str, str], list[str]] = {
    ("jobs-create", "200"): ["Location", "Preference-Applied"],
    ("jobs-create", "202"): ["Location", "Preference-Applied"],
    ("forests-upload", "201"): ["Location"],
}
HEADERS_BY_STATUS: dict[str, list[str]] = {"401": ["WWW-Authenticate"], "503": ["Retry-After"]}


def _add_response_headers(document: dict[str, Any]) -> None:
    for _path, _method, operation in _operations(document):
        for status, response in operation["responses"].items():
            names = HEADERS_BY_OPERATION.get((operation.get("operationId", ""), status), [])
            for name in names + HEADERS_BY_STATUS.get(status, []):
                response.setdefault("headers", {})[name] = dict(RESPONSE_HEADERS[name])


JOB_FROM_BODY = {"job_id": "$response.body#/id"}
# No link to jobs-artifact: a job has no artifacts when it is created, so `$response.body#/artifacts/0`
# would not resolve; nor from a listing's first entry, which an empty page lacks.
JOB_LINKS = {
    "GetJob": {"operationId": "jobs-get", "parameters": JOB_FROM_BODY, "description": "Read the job."},
    "CancelJob": {"operationId": "jobs-cancel", "parameters": JOB_FROM_BODY, "description": "Cancel it."},
    "JobEvents": {"operationId": "jobs-events", "parameters": JOB_FROM_BODY, "description": "Its log."},
    "DeleteJob": {"operationId": "jobs-delete", "parameters": JOB_FROM_BODY, "description": "Delete it."},
}
FOREST_FROM_BODY = {"forest_id": "$response.body#/id"}
LINKS: dict[tuple[str, str], dict[str, Any]] = {
    ("jobs-create", "200"): JOB_LINKS,
    ("jobs-create", "202"): JOB_LINKS,
    ("jobs-get", "200"): {name: link for name, link in JOB_LINKS.items() if name != "GetJob"},
    ("jobs-cancel", "200"): {name: link for name, link in JOB_LINKS.items() if name != "CancelJob"},
    ("forests-upload", "201"): {
        "GetForest": {"operationId": "forests-get", "parameters": FOREST_FROM_BODY},
        "ForestImage": {"operationId": "forests-image", "parameters": FOREST_FROM_BODY},
    },
    ("forests-get", "200"): {
        "ForestImage": {"operationId": "forests-image", "parameters": FOREST_FROM_BODY},
    },
    ("models-list", "200"): {
        "GetFirstModel": {"operationId": "models-get", "parameters": {"name": "$response.body#/data/0/name"}},
    },
}


def _add_links(document: dict[str, Any]) -> None:
    known = {operation.get("operationId") for _path, _method, operation in _operations(document)}
    for _path, _method, operation in _operations(document):
        for status, response in operation["responses"].items():
            links = LINKS.get((operation.get("operationId", ""), status))
            if links:
                response["links"] = {
                    name: copy.deepcopy(link) for name, link in links.items() if link["operationId"] in known
                }


def _references(node: Any) -> Iterator[str]:
    """Every `$ref` in a JSON document."""
    if isinstance(node, dict):
        for key, value in node.items():
            if key == "$ref" and isinstance(value, str):
                yield value
            else:
                yield from _references(value)
    elif isinstance(node, list):
        for value in node:
            yield from _references(value)


def _check_references(document: dict[str, Any]) -> None:
    schemas = document["components"]["schemas"]
    missing = sorted({ref for ref in _references(document) if ref.removeprefix(REF_PREFIX) not in schemas})
    if missing:
        raise RuntimeError(f"the OpenAPI document refers to schemas it lacks: {missing}")


def build_openapi(app: FastAPI, settings: Settings) -> dict[str, Any]:
    """The finished document for `app` as `settings` configure it (debug job types only when offered)."""
    document = get_openapi(
        title=app.title,
        version=app.version,
        openapi_version=app.openapi_version,
        description=app.description,
        routes=app.routes,
    )
    specs = offered_job_types(settings.debug_jobs)
    components = document.setdefault("components", {}).setdefault("schemas", {})
    # Bodies the routes parse themselves: the JSON forest upload, the submit and each type's input.
    parsed_by_routes: list[type[BaseModel]] = [Problem, ForestCreate, JobCreate]
    parsed_by_routes += [spec.input_model for spec in specs]
    _add_components(components, _json_schemas(parsed_by_routes))
    if "JobCreate" in components:
        components.update(_job_create_schemas(components["JobCreate"], specs))
    _reserve_shipped_model_names(components)
    _problems_for_validation_errors(document)
    _add_response_headers(document)
    _add_links(document)
    _check_references(document)
    return document

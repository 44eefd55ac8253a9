"""/docs (Swagger UI) and /redoc: the API's description as pages, their scripts pinned to exact
releases with Subresource Integrity.

The pages run on the origin that holds a user's key (typed into Swagger UI's Authorize), so what
they load must be exactly what was reviewed: FastAPI's defaults load `swagger-ui-dist@5` (a floating
major) from the CDN with no integrity check. Here each file is one release, and the browser refuses
it if its bytes differ from the hash (taken from the npm registry's tarball of that release, which
the CDN serves byte for byte; `tests/service/test_guards.py` checks the pins).
"""

from __future__ import annotations

import json

from fastapi import APIRouter
from fastapi.openapi.docs import get_swagger_ui_oauth2_redirect_html
from fastapi.responses import HTMLResponse

router = APIRouter(include_in_schema=False)

CDN = "https://cdn.jsdelivr.net/npm"
SWAGGER_UI = "swagger-ui-dist@5.36.0"
REDOC = "redoc@2.5.1"
PINNED = {
    f"{CDN}/{SWAGGER_UI}/swagger-ui-bundle.js": (
        "sha384-fUpRgC19yPykTqzdrUbdAg8NTiu16NEKf9U12J+IJWCg8/1mEI8f2+PEIz60Wyd+"
    ),
    f"{CDN}/{SWAGGER_UI}/swagger-ui.css": (
        "sha384-z/AtSaOHGn5MJ5auAHXUypohywlIWLBZo1jeGmhdpVIbCnFhxAH92cwdV41oyINc"
    ),
    f"{CDN}/{REDOC}/bundles/redoc.standalone.js": (
        "sha384-up2uPEo+8XzxuLXKGY4DOk79DbbRclvlcx22QZ60aPWQf8LW69XJ8BWzLFewC05H"
    ),
}
"""each file's URL -> its SRI hash (sha384 of the file in the release's npm tarball)"""


def _tag(url: str) -> str:
    if url.endswith(".css"):
        return f'<link rel="stylesheet" href="{url}" integrity="{PINNED[url]}" crossorigin="anonymous">'
    return f'<script src="{url}" integrity="{PINNED[url]}" crossorigin="anonymous"></script>'


SWAGGER_PAGE = f"""<!doctype html>
<html><head><meta charset="utf-8"><title>Interplay API</title>
{_tag(f"{CDN}/{SWAGGER_UI}/swagger-ui.css")}
</head><body><div id="swagger-ui"></div>
{_tag(f"{CDN}/{SWAGGER_UI}/swagger-ui-bundle.js")}
<script>
SwaggerUIBundle({json.dumps({
    "url": "/openapi.json",
    "dom_id": "#swagger-ui",
    "oauth2RedirectUrl": "/docs/oauth2-redirect",
    "deepLinking": True,
    "showExtensions": True,
})});
</script></body></html>
"""

REDOC_PAGE = f"""<!doctype html>
<html><head><meta charset="utf-8"><title>Interplay API</title></head>
<body><redoc spec-url="/openapi.json"></redoc>
{_tag(f"{CDN}/{REDOC}/bundles/redoc.standalone.js")}
</body></html>
"""


@router.get("/docs")
async def swagger_ui() -> HTMLResponse:
    return HTMLResponse(SWAGGER_PAGE)


@router.get("/docs/oauth2-redirect")
async def swagger_ui_redirect() -> HTMLResponse:
    return get_swagger_ui_oauth2_redirect_html()


@router.get("/redoc")
async def redoc() -> HTMLResponse:
    return HTMLResponse(REDOC_PAGE)

"""The REST API (`/api/v1`) over `RegistryService`; OpenAPI at `/docs` and `/openapi.json`.

`create_app` assembles it: the middleware, the web pages (`registry_server.web`), one router per
resource (`registry_server.routes`: the registry, agents, publishing, archives, tokens, keys,
signatures, certification) and the exception handlers. The answers and request bodies are the
wire's models (`manifests.api_schema`), the parameters' bounds and declared errors
`registry_server.schemas`.

Errors leave in one place: the exception handlers below turn every `AgentpkgError` (and every
HTTP or validation error) into `{"error": {"code", "message", "hint", "problems"}}` with the
error's HTTP status, and `middleware.LastResort` answers whatever escapes them as JSON too (a
browser's web page gets an HTML page); the client turns that back into the same exception type
(`client.remote.raise_for_status`).

The OpenAPI document says what to expect: each route declares its answer model and the errors it
can give (`schemas.errors`), every parameter its pattern and length limit, publish its raw
`application/octet-stream` body. `tests/test_schemathesis.py` holds the server to it.
"""
from __future__ import annotations

import math

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.utils import get_openapi
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match

from agentpkg.manifests.api_schema import API_PREFIX as API
from agentpkg.manifests.errors import AgentpkgError, NotFound, PayloadTooLarge
from agentpkg.manifests.problems import Problem, Where
from agentpkg.registry_server import verification, web
from agentpkg.registry_server.middleware import BodyLimit, LastResort
from agentpkg.registry_server.routes import agents, archives, certification, keys, publish, registry, signatures, tokens
from agentpkg.registry_server.service import RegistryService

MAX_PROBLEMS = 20
PROBLEM_CHARS = 300
# in the order the OpenAPI document lists them
ROUTERS = (registry, agents, publish, archives, signatures, keys, tokens, certification)


def create_app(service: RegistryService) -> FastAPI:
    # /docs is the web pages' own Swagger UI (assets served by this app, not a CDN)
    app = FastAPI(title="agentpkg registry", version="1", description="Publish, find and install RL agents.",
                  docs_url=None, redoc_url=None)
    app.state.service = service  # what every route's `deps.Service` is
    config = service.config
    # uploads are verified in helper processes (registry_server.verification), under an admission bound
    app.state.verifiers = verification.verifiers(config.verify_processes)
    app.state.admission = verification.Admission(config.verify_processes, config.publish_queue, config.publish_wait_s)
    _add_error_handlers(app)
    # outermost first: the security headers and the last resort see everything, the body limit
    # everything but uploads
    app.add_middleware(BodyLimit, exempt=(("POST", f"{API}{publish.PATH}"),))
    app.add_middleware(LastResort, page=web.page_for_error)  # a web page's failure is an HTML page
    web.mount(app, service)
    for module in ROUTERS:
        app.include_router(module.router, prefix=API)
    app.openapi = lambda: _openapi(app)
    return app


def _openapi(app: FastAPI) -> dict:
    """FastAPI's document, less its own 422 `HTTPValidationError`: this API answers bad requests
    with `400` and `ErrorResponse` (declared per route), and 422 only for uploads that fail verification."""
    if app.openapi_schema is None:
        document = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
        for operations in document.get("paths", {}).values():
            for operation in operations.values():
                answer = operation.get("responses", {}).get("422", {})
                if "HTTPValidationError" in str(answer):
                    del operation["responses"]["422"]
        for unused in ("HTTPValidationError", "ValidationError"):
            document.get("components", {}).get("schemas", {}).pop(unused, None)
        app.openapi_schema = document
    return app.openapi_schema


def _error(error: AgentpkgError, headers: dict | None = None) -> JSONResponse:
    retry_after = getattr(error, "retry_after", None)  # a busy or unavailable registry says when to come back
    if retry_after is not None:
        headers = {**(headers or {}), "Retry-After": str(max(1, math.ceil(retry_after)))}
    return JSONResponse({"error": error.to_dict()}, status_code=error.status, headers=headers)


def _problem(error: dict) -> Problem:
    """The request field pydantic names (`body.name`, `query.limit`), and what is wrong with it; the
    line is cut at PROBLEM_CHARS (a hostile request's keys can be long), the field kept whole."""
    loc = tuple(p if isinstance(p, int) else str(p) for p in error["loc"])
    label = ".".join(str(p) for p in loc)
    line = f"{label}: {error['msg']}"
    if len(line) <= PROBLEM_CHARS:
        return Problem(Where(field=loc, label=label), str(error["msg"]))
    return Problem(Where(field=loc), line[:PROBLEM_CHARS])


def _add_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(AgentpkgError)
    async def agentpkg_error(_request: Request, error: AgentpkgError) -> JSONResponse:
        return _error(error)

    @app.exception_handler(RequestValidationError)
    async def invalid_request(_request: Request, error: RequestValidationError) -> JSONResponse:
        # bounded: a hostile request can make thousands of problems, each naming its input's keys
        found = error.errors()
        problems = [_problem(e) for e in found[:MAX_PROBLEMS]]
        if len(found) > MAX_PROBLEMS:
            problems.append(f"... and {len(found) - MAX_PROBLEMS} more")
        return _error(AgentpkgError("the request is not valid", problems=problems,
                                    hint="The parameters, their patterns and limits are in /openapi.json "
                                         "(and /docs)."))

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, error: StarletteHTTPException) -> JSONResponse:
        if error.status_code == 404 and web.wants_html(request):
            return web.not_found_page(request)
        if error.status_code == 404:
            return _error(NotFound(f"no such endpoint: {request.method} {request.url.path[:200]}",
                                   hint=f"The API lives under {API}; see /docs."))
        if error.status_code == 413:
            return _error(PayloadTooLarge(str(error.detail)))
        headers = dict(error.headers or {})
        if error.status_code == 405:
            # every method of the path, not only those of the first route that matched it
            headers["Allow"] = _allowed_methods(request)
            generic = AgentpkgError(f"{request.method} is not allowed on {request.url.path[:200]}",
                                    hint=f"Allowed: {headers['Allow']}.")
        else:
            generic = AgentpkgError(str(error.detail)[:PROBLEM_CHARS])
        generic.status = error.status_code
        return _error(generic, headers=headers)


def _allowed_methods(request: Request) -> str:
    """Every method the API's routes take at the request's path (matched within their routers, whose
    paths are relative to `API`)."""
    path = request.url.path
    if not path.startswith(API + "/"):
        return ""
    # a plain scope: the request's own carries the route FastAPI matched, which would stand in for its path
    scope = {"type": "http", "method": request.method, "path": path[len(API):], "root_path": ""}
    methods: set[str] = set()
    for module in ROUTERS:
        for route in module.router.routes:
            match, _ = route.matches(scope)
            if match == Match.PARTIAL:
                methods |= getattr(route, "methods", None) or set()
    return ", ".join(sorted(methods))

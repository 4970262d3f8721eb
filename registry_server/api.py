"""The REST API (`/api/v1`) over `RegistryService`; OpenAPI at `/docs` and `/openapi.json`.

Errors leave in one place: the exception handlers below turn every `AgentpkgError` into
`{"error": {"code", "message", "hint", "problems"}}` with the error's HTTP status; the client turns
that back into the same exception type (`client.remote.raise_for_status`).

Uploads are the raw archive bytes (`application/octet-stream`) read as a stream, so an upload over
the size limit is refused as soon as it passes the limit, before it is buffered whole.
"""
# no `from __future__ import annotations`: FastAPI must see the Depends() closures below as objects

from typing import Annotated

from fastapi import Depends, FastAPI, Header, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, StreamingResponse
from pydantic import BaseModel, Field
from starlette.exceptions import HTTPException as StarletteHTTPException

from manifests.errors import AgentpkgError, NotFound
from registry_server.auth import Principal, missing_token
from registry_server.service import RegistryService, too_large

API = "/api/v1"


class YankBody(BaseModel):
    reason: str = ""


class TokenBody(BaseModel):
    scopes: list[str] = Field(min_length=1)
    description: str = ""


def create_app(service: RegistryService) -> FastAPI:
    app = FastAPI(title="agentpkg registry", version="1", description="Publish, find and install RL agents.")
    app.state.service = service
    _add_error_handlers(app)

    def principal(authorization: Annotated[str | None, Header()] = None) -> Principal | None:
        token = authorization.removeprefix("Bearer ").strip() if authorization else None
        return service.authenticate(token)

    def required(what: str):
        def dependency(found: Annotated[Principal | None, Depends(principal)]) -> Principal:
            if found is None:
                raise missing_token(what)
            return found
        return dependency

    @app.get(f"{API}/health")
    def health() -> dict:
        return service.health()

    @app.get(f"{API}/agents")
    def search(q: str | None = None, level: str | None = None, robot: str | None = None, goal: str | None = None,
               action: str | None = None, observation: str | None = None,
               limit: Annotated[int, Query(ge=1, le=1000)] = 100) -> list[dict]:
        return service.search(text=q, level=level, robot=robot, goal=goal, action=action,
                              observation=observation, limit=limit)

    @app.get(f"{API}/agents/{{name}}")
    def agent(name: str) -> dict:
        return service.agent(name)

    @app.get(f"{API}/agents/{{name}}/versions/{{version}}")
    def version(name: str, version: str) -> dict:
        return service.version(name, version)

    @app.get(f"{API}/resolve")
    def resolve(requirement: str) -> dict:
        return service.resolve(requirement)

    @app.api_route(f"{API}/agents/{{name}}/versions/{{version}}/archive", methods=["GET", "HEAD"])
    def archive(name: str, version: str) -> StreamingResponse:
        found = service.archive(name, version)
        headers = {"ETag": f'"{found["sha256"]}"', "Content-Length": str(found["size"]),
                   "Content-Disposition": f'attachment; filename="{name}-{version}.agent"'}
        return StreamingResponse(service.blobs.chunks(found["sha256"]), media_type="application/octet-stream",
                                 headers=headers)

    @app.post(f"{API}/agents", status_code=201)
    async def publish(request: Request, who: Annotated[Principal, Depends(required("publishing"))]) -> JSONResponse:
        data = await _read_limited(request, service.config.max_upload_bytes)
        result = await run_in_threadpool(service.publish, data, who)
        return JSONResponse(result, status_code=201 if result["created"] else 200)

    @app.post(f"{API}/agents/{{name}}/versions/{{version}}/yank")
    def yank(name: str, version: str, body: YankBody,
             who: Annotated[Principal, Depends(required("yanking"))]) -> dict:
        return service.yank(name, version, body.reason, who)

    @app.post(f"{API}/agents/{{name}}/versions/{{version}}/unyank")
    def unyank(name: str, version: str, who: Annotated[Principal, Depends(required("unyanking"))]) -> dict:
        return service.yank(name, version, None, who, undo=True)

    @app.get(f"{API}/whoami")
    def whoami(who: Annotated[Principal, Depends(required("whoami"))]) -> dict:
        return {"token_id": who.token_id, "scopes": list(who.scopes)}

    @app.get(f"{API}/tokens")
    def list_tokens(who: Annotated[Principal, Depends(required("listing tokens"))]) -> list[dict]:
        return service.list_tokens(who)

    @app.post(f"{API}/tokens", status_code=201)
    def create_token(body: TokenBody, who: Annotated[Principal, Depends(required("creating tokens"))]) -> dict:
        return service.create_token(body.scopes, body.description, who)

    @app.delete(f"{API}/tokens/{{token_id}}")
    def revoke_token(token_id: int, who: Annotated[Principal, Depends(required("revoking tokens"))]) -> dict:
        return service.revoke_token(token_id, who)

    @app.post(f"{API}/gc")
    def gc(who: Annotated[Principal, Depends(required("gc"))], grace_s: float | None = None) -> dict:
        return service.gc(who, grace_s)

    return app


async def _read_limited(request: Request, limit: int) -> bytes:
    declared = request.headers.get("content-length")
    if declared and declared.isdigit() and int(declared) > limit:
        raise too_large(int(declared), limit)
    body = bytearray()
    async for chunk in request.stream():
        body += chunk
        if len(body) > limit:
            raise too_large(len(body), limit)
    return bytes(body)


def _error(error: AgentpkgError) -> JSONResponse:
    return JSONResponse({"error": error.to_dict()}, status_code=error.status)


def _add_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(AgentpkgError)
    async def agentpkg_error(_request: Request, error: AgentpkgError) -> JSONResponse:
        return _error(error)

    @app.exception_handler(RequestValidationError)
    async def invalid_request(_request: Request, error: RequestValidationError) -> JSONResponse:
        problems = [f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in error.errors()]
        return _error(AgentpkgError("the request is not valid", problems=problems))

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, error: StarletteHTTPException) -> JSONResponse:
        if error.status_code == 404:
            return _error(NotFound(f"no such endpoint: {request.method} {request.url.path}",
                                   hint=f"The API lives under {API}; see /docs."))
        generic = AgentpkgError(str(error.detail))
        generic.status = error.status_code
        return _error(generic)

"""The REST API (`/api/v1`) over `RegistryService`; OpenAPI at `/docs` and `/openapi.json`.

Errors leave in one place: the exception handlers below turn every `AgentpkgError` (and every
HTTP or validation error) into `{"error": {"code", "message", "hint", "problems"}}` with the
error's HTTP status, and `middleware.LastResort` answers whatever escapes them as JSON too (a
browser's web page gets an HTML page); the client turns that back into the same exception type
(`client.remote.raise_for_status`).

The OpenAPI document says what to expect: each route declares its answer model and the errors it
can give (`schemas.errors`), every parameter its pattern and length limit, publish its raw
`application/octet-stream` body. `tests/test_schemathesis.py` holds the server to it.

Uploads are the raw archive bytes, streamed into a temp file in the blob folder while they are
hashed (`blobs.Incoming`), so an upload over the size limit is refused as soon as it passes the
limit and memory does not grow with the package; one that stalls (`upload_idle_timeout_s`) or
drips (`upload_deadline_s` in all) is cut off with `408 request_timeout`. The service verifies it
from that file and moves it into place. `GET /resolve?archive=true` is install's one round trip:
the archive, with the resolution in a header.
Authentication comes first, then the size limit, then the service (which checks the token's
scope on the manifest before it verifies the rest). A signed publish carries its signature in
one header (`X-Agentpkg-Signature: KEY_ID:SIGNATURE`), so version and signature are stored in one
transaction or not at all (docs/signing.md).
"""
# no `from __future__ import annotations`: FastAPI must see the Depends() closures below as objects

import asyncio
import json
import math
from typing import Annotated

from fastapi import Depends, FastAPI, Header, Request, Response, Security
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.utils import get_openapi
from fastapi.responses import JSONResponse, StreamingResponse
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match

from manifests.errors import AgentpkgError, NotFound, PayloadTooLarge, RequestTimeout, Unauthorized
from registry_server import certify, verification, web
from registry_server import schemas as s
from registry_server.auth import Principal, missing_token
from registry_server.blobs import Incoming
from registry_server.middleware import BodyLimit, LastResort
from registry_server.service import RegistryService, too_large

API = "/api/v1"
RESOLVED_HEADER = "X-Agentpkg-Resolved"
LIMIT_HEADER = "X-Agentpkg-Max-Package-Bytes"
RESOLVED_FIELDS = ("name", "version", "sha256", "size", "yanked", "yank_reason", "published_at", "signatures")
MAX_PROBLEMS = 20
PROBLEM_CHARS = 300


# declared for the docs and for schemathesis; the header itself is parsed in `principal`
bearer = HTTPBearer(auto_error=False, description="a registry token: `Authorization: Bearer apk_...`")
Credentials = Annotated[HTTPAuthorizationCredentials | None, Security(bearer)]
# `publish --sign`: the signature travels with the archive, so the version and its signature are
# stored in one transaction (or neither is)
SignatureHeader = Annotated[str | None, Header(
    alias="X-Agentpkg-Signature", pattern=s.SIGNED_BY_PATTERN, min_length=105, max_length=105,
    description="`KEY_ID:SIGNATURE`: the signing key's id and its signature of {name, version, sha256}")]


def create_app(service: RegistryService) -> FastAPI:
    # /docs is the web pages' own Swagger UI (assets served by this app, not a CDN)
    app = FastAPI(title="agentpkg registry", version="1", description="Publish, find and install RL agents.",
                  docs_url=None, redoc_url=None)
    app.state.service = service
    config = service.config
    # uploads are verified in helper processes (registry_server.verification), under an admission bound
    verifiers = verification.verifiers(config.verify_processes)
    admission = verification.Admission(config.verify_processes, config.publish_queue, config.publish_wait_s)
    app.state.verifiers, app.state.admission = verifiers, admission  # for diagnostics and tests
    _add_error_handlers(app)
    # outermost first: the security headers and the last resort see everything, the body limit
    # everything but uploads
    app.add_middleware(BodyLimit, exempt=(("POST", f"{API}/agents"),))
    app.add_middleware(LastResort, page=web.page_for_error)  # a web page's failure is an HTML page
    web.mount(app, service)

    def principal(request: Request, _declared: Credentials) -> Principal | None:
        header = request.headers.get("authorization")
        if not header:
            return None
        scheme, _, token = header.partition(" ")
        if scheme.lower() != "bearer" or not token.strip():
            raise Unauthorized("the Authorization header is not `Bearer <token>`",
                               hint="Send `Authorization: Bearer apk_...` (agentpkg login does this for you).")
        return service.authenticate(token.strip())

    def required(what: str):
        def dependency(found: Annotated[Principal | None, Depends(principal)]) -> Principal:
            if found is None:
                raise missing_token(what)
            return found
        return dependency

    @app.get(f"{API}/health", response_model=s.Health, responses=s.errors())
    def health() -> dict:
        return service.health()

    @app.get(f"{API}/limits", response_model=s.RegistryLimits, responses=s.errors())
    def limits() -> dict:
        return service.limits()

    @app.get(f"{API}/agents", response_model=list[s.SearchHit], responses=s.errors())
    def search(q: s.SearchText = None, level: s.Level = None, robot: s.Robot = None,
               goal: Annotated[str | None, s.port_type_query("goal")] = None,
               action: Annotated[str | None, s.port_type_query("action")] = None,
               observation: Annotated[str | None, s.port_type_query("observation")] = None,
               limit: s.Limit = 100) -> list[dict]:
        return service.search(text=q, level=level, robot=robot, goal=goal, action=action,
                              observation=observation, limit=limit)

    @app.post(f"{API}/agents", status_code=201, response_model=s.PublishResult, response_description="published",
              responses={200: {"model": s.PublishResult, "description": "these exact bytes were published already"},
                         **s.errors(401, 403, 408, 409, 413, 422)},
              openapi_extra={"requestBody": {"required": True, "description": "the `.agent` archive", "content": {
                  "application/octet-stream": {"schema": {"type": "string", "format": "binary"}}}}})
    async def publish(request: Request, who: Annotated[Principal, Depends(required("publishing"))],
                      signature: SignatureHeader = None) -> JSONResponse:
        signed = None if signature is None else dict(zip(("key_id", "signature"), signature.split(":", 1)))
        config = service.config
        busy = admission.refusal()  # this worker has its limit of publishes in progress: 503 + Retry-After
        if busy is not None:
            # read to its end and dropped: a server that answers before the body is in resets the
            # connection on close, and the client would see a lost connection instead of the 503
            await _receive(request, _Discarded(config.max_upload_bytes), config.upload_idle_timeout_s,
                           config.upload_deadline_s)
            raise busy
        async with admission.publish():
            with service.blobs.receive(config.max_upload_bytes, too_large) as incoming:
                await _receive(request, incoming, config.upload_idle_timeout_s, config.upload_deadline_s)
                incoming.close()
                async with admission.verifying():  # a helper process verifies: this loop and its GIL only wait
                    text = await run_in_threadpool(verifiers.check, incoming.path, config.max_upload_bytes, who)
                result = await run_in_threadpool(service.publish_checked, incoming, text, who, signed)
        return JSONResponse(result, status_code=201 if result["created"] else 200)

    @app.get(f"{API}/agents/{{name}}", response_model=s.AgentInfo, responses=s.errors(404))
    def agent(name: s.Name, newest: s.Newest = None) -> dict:
        return service.agent(name, newest)

    @app.get(f"{API}/agents/{{name}}/versions/{{version}}", response_model=s.VersionDetail, responses=s.errors(404))
    def version(name: s.Name, version: s.Version) -> dict:
        return service.version(name, version)

    @app.get(f"{API}/resolve", response_model=s.SignedVersion, responses={200: {
        "description": "the version `install` would pick; with `archive=true` its archive, the resolution in "
                       "the `X-Agentpkg-Resolved` header (this JSON) and the registry's package limit in "
                       "`X-Agentpkg-Max-Package-Bytes`",
        "content": {"application/octet-stream": {"schema": {"type": "string", "format": "binary"}}}},
        **s.errors(404, 422)})
    def resolve(requirement: s.RequirementText, archive: s.ArchiveFlag = False) -> Response:
        found = s.SignedVersion.model_validate(service.resolve(requirement)).model_dump(mode="json")
        if not archive or not service.blobs.exists(found["sha256"]):
            # (a lost blob: the resolution alone, so a client with the archive cached still installs,
            # and one without gets the blob's own error from /archive)
            return JSONResponse(found)
        # install's one round trip: resolved and downloaded in one answer. The header holds what install
        # reads (not the description, whose length only the manifest bounds); json.dumps writes ASCII
        blob, headers = _archive_headers(service, found["name"], found["version"], found["sha256"])
        headers[RESOLVED_HEADER] = json.dumps({k: found[k] for k in RESOLVED_FIELDS}, separators=(",", ":"))
        headers[LIMIT_HEADER] = str(service.config.max_upload_bytes)
        return StreamingResponse(service.blobs.chunks(blob["sha256"]), media_type="application/octet-stream",
                                 headers=headers)

    archive_answer = {200: {"description": "the archive; `ETag` is its sha256", "content": {
        "application/octet-stream": {"schema": {"type": "string", "format": "binary"}}}}, **s.errors(404)}

    @app.get(f"{API}/agents/{{name}}/versions/{{version}}/archive", response_class=Response,
             responses=archive_answer)
    def archive(name: s.Name, version: s.Version) -> Response:
        found, headers = _archive_headers(service, name, version)
        return StreamingResponse(service.blobs.chunks(found["sha256"]), media_type="application/octet-stream",
                                 headers=headers)

    @app.head(f"{API}/agents/{{name}}/versions/{{version}}/archive", response_class=Response,
              responses=archive_answer)
    def archive_head(name: s.Name, version: s.Version) -> Response:
        _found, headers = _archive_headers(service, name, version)
        return Response(media_type="application/octet-stream", headers=headers)

    @app.post(f"{API}/agents/{{name}}/versions/{{version}}/yank", response_model=s.VersionSummary,
              responses=s.errors(401, 403, 404, 413))
    def yank(name: s.Name, version: s.Version, body: s.YankBody,
             who: Annotated[Principal, Depends(required("yanking"))]) -> dict:
        return service.yank(name, version, body.reason, who)

    @app.post(f"{API}/agents/{{name}}/versions/{{version}}/unyank", response_model=s.VersionSummary,
              responses=s.errors(401, 403, 404))
    def unyank(name: s.Name, version: s.Version, who: Annotated[Principal, Depends(required("unyanking"))]) -> dict:
        return service.yank(name, version, None, who, undo=True)

    @app.post(f"{API}/agents/{{name}}/versions/{{version}}/signatures", response_model=s.SignedVersion,
              responses=s.errors(401, 403, 404, 409, 413, 422))
    def add_signature(name: s.Name, version: s.Version, body: s.SignatureBody,
                      who: Annotated[Principal, Depends(required("signing"))]) -> dict:
        return service.add_signature(name, version, body.key_id, body.signature, who)

    @app.post(f"{API}/keys", response_model=s.KeyInfo, responses=s.errors(401, 403, 409, 413, 422))
    def register_key(body: s.KeyBody, who: Annotated[Principal, Depends(required("registering a key"))]) -> dict:
        return service.register_key(body.public_key, body.description, who)

    @app.get(f"{API}/keys", response_model=list[s.KeyInfo], responses=s.errors(401))
    def list_keys(who: Annotated[Principal, Depends(required("listing keys"))]) -> list[dict]:
        return service.list_keys(who)

    @app.delete(f"{API}/keys/{{key_id}}", response_model=s.KeyInfo, responses=s.errors(401, 404))
    def revoke_key(key_id: s.KeyId, who: Annotated[Principal, Depends(required("revoking a key"))]) -> dict:
        return service.revoke_key(key_id, who)

    @app.get(f"{API}/whoami", response_model=s.WhoAmI, responses=s.errors(401))
    def whoami(who: Annotated[Principal, Depends(required("whoami"))]) -> dict:
        return {"token_id": who.token_id, "scopes": list(who.scopes)}

    @app.get(f"{API}/tokens", response_model=list[s.TokenInfo], responses=s.errors(401, 403))
    def list_tokens(who: Annotated[Principal, Depends(required("listing tokens"))]) -> list[dict]:
        return service.list_tokens(who)

    @app.post(f"{API}/tokens", status_code=201, response_model=s.NewToken, responses=s.errors(401, 403, 413))
    def create_token(body: s.TokenBody, who: Annotated[Principal, Depends(required("creating tokens"))]) -> dict:
        return service.create_token(body.scopes, body.description, who)

    @app.delete(f"{API}/tokens/{{token_id}}", response_model=s.TokenInfo, responses=s.errors(401, 403, 404))
    def revoke_token(token_id: s.TokenId, who: Annotated[Principal, Depends(required("revoking tokens"))]) -> dict:
        return service.revoke_token(token_id, who)

    @app.post(f"{API}/gc", response_model=s.GcResult, responses=s.errors(401, 403))
    def gc(who: Annotated[Principal, Depends(required("gc"))], grace_s: s.GraceSeconds = None) -> dict:
        return service.gc(who, grace_s)

    @app.get(f"{API}/registry-key", response_model=s.RegistryKeyAnswer, responses=s.errors())
    def registry_key() -> dict:
        return certify.registry_key(service).public()

    @app.post(f"{API}/agents/{{name}}/versions/{{version}}/certify", status_code=202, response_model=s.CertifyJob,
              response_description="queued", responses=s.errors(401, 403, 404, 409, 429))
    def request_certification(name: s.Name, version: s.Version,
                              who: Annotated[Principal, Depends(required("certifying"))]) -> dict:
        job = certify.request(service, name, version, who)
        worker = getattr(app.state, "certify_worker", None)
        if worker is not None:
            worker.wake()
        return job

    @app.get(f"{API}/agents/{{name}}/versions/{{version}}/certificate", response_model=s.Certificate,
             responses=s.errors(404))
    def certificate(name: s.Name, version: s.Version) -> dict:
        return certify.certificate(service, name, version)

    app.openapi = lambda: _openapi(app)
    return app


def _archive_headers(service: RegistryService, name: str, version: str,
                     sha256: str | None = None) -> tuple[dict, dict]:
    found = service.archive(name, version) if sha256 is None else service.blob(sha256)
    return found, {"ETag": f'"{found["sha256"]}"', "Content-Length": str(found["size"]),
                   "Content-Disposition": f'attachment; filename="{name}-{version}.agent"'}


class _Discarded:
    """Where a refused upload's bytes go: counted against the limit, kept nowhere."""

    def __init__(self, limit: int):
        self.limit, self.size = limit, 0

    def write(self, chunk: bytes) -> None:
        if self.size + len(chunk) > self.limit:
            raise too_large(self.size + len(chunk), self.limit)
        self.size += len(chunk)


async def _receive(request: Request, incoming: Incoming | _Discarded, idle_s: float, deadline_s: float) -> None:
    """Streams the request body into `incoming` (hashed, size-limited as it arrives)."""
    declared = request.headers.get("content-length")
    if declared and declared.isdigit() and int(declared) > incoming.limit:
        raise too_large(int(declared), incoming.limit)
    chunks = request.stream().__aiter__()
    loop = asyncio.get_running_loop()
    deadline = loop.time() + deadline_s
    while True:
        left = deadline - loop.time()
        try:
            chunk = await asyncio.wait_for(chunks.__anext__(), max(min(idle_s, left), 0))
        except StopAsyncIteration:
            break
        except TimeoutError:
            if left <= idle_s:
                raise RequestTimeout(f"the upload took longer than {deadline_s:g} s ({incoming.size:,} bytes so "
                                     "far); cut off", hint="Publish over a faster connection, or ask the registry "
                                                           "admin to raise upload_deadline_s.") from None
            raise RequestTimeout(f"the upload sent nothing for {idle_s:g} s after {incoming.size:,} bytes; cut off",
                                 hint="Check the connection and publish again.") from None
        # a page-cache write of one chunk (64 KiB at most from uvicorn): cheaper than a thread hop
        incoming.write(chunk)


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


def _problem(error: dict) -> str:
    where = ".".join(str(p) for p in error["loc"])
    return f"{where}: {error['msg']}"[:PROBLEM_CHARS]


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
    methods: set[str] = set()
    for route in request.app.router.routes:
        match, _ = route.matches(request.scope)
        if match == Match.PARTIAL:
            methods |= getattr(route, "methods", None) or set()
    return ", ".join(sorted(methods))

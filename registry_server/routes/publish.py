"""`POST /agents`: publishing, the raw `.agent` bytes streamed into the blob folder as they arrive.

The upload is hashed and size-checked chunk by chunk into a temp file (`blobs.Incoming`), so one
over the size limit is refused as soon as it passes the limit and memory does not grow with the
package; one that stalls (`upload_idle_timeout_s`) or drips (`upload_deadline_s` in all) is cut off
with `408 request_timeout`. Authentication comes first, then the size limit, then admission
(`verification.Admission`: a worker with its limit of publishes in progress answers `503
registry_busy`), then a verifier process checks the upload (the token's scope on its manifest
before anything expensive) and the service publishes it. A signed publish carries its signature in
one header (`X-Agentpkg-Signature: KEY_ID:SIGNATURE`), so version and signature are stored in one
transaction or not at all (docs/signing.md).
"""
# no `from __future__ import annotations`: FastAPI must see the Depends() objects in the annotations

import asyncio
from typing import Annotated

from fastapi import APIRouter, Depends, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse

from agentpkg.manifests import api_schema as api
from agentpkg.manifests.errors import RequestTimeout
from agentpkg.registry_server import schemas as s
from agentpkg.registry_server.auth import Principal
from agentpkg.registry_server.blobs import Incoming
from agentpkg.registry_server.routes.deps import Service, required
from agentpkg.registry_server.service import too_large

router = APIRouter()
PATH = "/agents"  # exempt from the app's body limit (`middleware.BodyLimit`): uploads have their own


@router.post(PATH, status_code=201, response_model=api.PublishResult, response_description="published",
             responses={200: {"model": api.PublishResult, "description": "these exact bytes were published already"},
                        **s.errors(401, 403, 408, 409, 413, 422)},
             openapi_extra={"requestBody": {"required": True, "description": "the `.agent` archive", "content": {
                 "application/octet-stream": {"schema": {"type": "string", "format": "binary"}}}}})
async def publish(request: Request, service: Service, who: Annotated[Principal, Depends(required("publishing"))],
                  signature: s.SignedBy = None) -> JSONResponse:
    signed = None if signature is None else dict(zip(("key_id", "signature"), signature.split(":", 1)))
    config = service.config
    verifiers, admission = request.app.state.verifiers, request.app.state.admission
    busy = admission.refusal()  # this worker has its limit of publishes in progress: 503 + Retry-After
    if busy is not None:
        # read to its end and dropped: a server that answers before the body is in resets the
        # connection on close, and the client would see a lost connection instead of the 503
        await receive(request, Discarded(config.max_upload_bytes), config.upload_idle_timeout_s,
                      config.upload_deadline_s)
        raise busy
    async with admission.publish():
        with service.blobs.receive(config.max_upload_bytes, too_large) as incoming:
            await receive(request, incoming, config.upload_idle_timeout_s, config.upload_deadline_s)
            incoming.close()
            async with admission.verifying():  # a helper process verifies: this loop and its GIL only wait
                text = await run_in_threadpool(verifiers.check, incoming.path, config.max_upload_bytes, who)
            result = await run_in_threadpool(service.publish_checked, incoming, text, who, signed)
    return JSONResponse(result.model_dump(mode="json"), status_code=201 if result.created else 200)


class Discarded:
    """Where a refused upload's bytes go: counted against the limit, kept nowhere."""

    def __init__(self, limit: int):
        self.limit, self.size = limit, 0

    def write(self, chunk: bytes) -> None:
        if self.size + len(chunk) > self.limit:
            raise too_large(self.size + len(chunk), self.limit)
        self.size += len(chunk)


async def receive(request: Request, incoming: Incoming | Discarded, idle_s: float, deadline_s: float) -> None:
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

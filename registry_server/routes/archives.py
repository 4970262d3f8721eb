"""`/resolve` and a version's archive: what `install` reads.

`GET /resolve?archive=true` is install's one round trip: the archive itself, with the resolution in
the `X-Agentpkg-Resolved` header (compact JSON of `api.RESOLVED_FIELDS`, without the description,
whose length only the manifest bounds) and the registry's package limit in
`X-Agentpkg-Max-Package-Bytes`. Archives stream from the blob folder, `ETag` their sha256.
"""
# no `from __future__ import annotations`: FastAPI must see the Depends() objects in the annotations

import json

from fastapi import APIRouter, Response
from fastapi.responses import JSONResponse, StreamingResponse

from agentpkg.manifests import api_schema as api
from agentpkg.registry_server import schemas as s
from agentpkg.registry_server.routes.deps import Service
from agentpkg.registry_server.service import RegistryService

router = APIRouter()
BINARY = {"application/octet-stream": {"schema": {"type": "string", "format": "binary"}}}
ARCHIVE_ANSWER = {200: {"description": "the archive; `ETag` is its sha256", "content": BINARY}, **s.errors(404)}


@router.get("/resolve", response_model=api.SignedVersion, responses={200: {
    "description": "the version `install` would pick; with `archive=true` its archive, the resolution in "
                   "the `X-Agentpkg-Resolved` header (this JSON) and the registry's package limit in "
                   "`X-Agentpkg-Max-Package-Bytes`",
    "content": BINARY}, **s.errors(404, 422)})
def resolve(service: Service, requirement: s.RequirementText, archive: s.ArchiveFlag = False,
            kind: s.KindQuery = None) -> Response:
    found = service.resolve(requirement, kind).model_dump(mode="json")
    if not archive or not service.blobs.exists(found["sha256"]):
        # (a lost blob: the resolution alone, so a client with the archive cached still installs,
        # and one without gets the blob's own error from /archive)
        return JSONResponse(found)
    # install's one round trip: resolved and downloaded in one answer; json.dumps writes ASCII
    blob, headers = archive_headers(service, found["name"], found["version"], found["sha256"])
    headers[api.RESOLVED_HEADER] = json.dumps({k: found[k] for k in api.RESOLVED_FIELDS}, separators=(",", ":"))
    headers[api.LIMIT_HEADER] = str(service.config.max_upload_bytes)
    return StreamingResponse(service.blobs.chunks(blob["sha256"]), media_type="application/octet-stream",
                             headers=headers)


@router.get("/agents/{name}/versions/{version}/archive", response_class=Response, responses=ARCHIVE_ANSWER)
def archive(service: Service, name: s.Name, version: s.Version) -> Response:
    found, headers = archive_headers(service, name, version)
    return StreamingResponse(service.blobs.chunks(found["sha256"]), media_type="application/octet-stream",
                             headers=headers)


@router.head("/agents/{name}/versions/{version}/archive", response_class=Response, responses=ARCHIVE_ANSWER)
def archive_head(service: Service, name: s.Name, version: s.Version) -> Response:
    _found, headers = archive_headers(service, name, version)
    return Response(media_type="application/octet-stream", headers=headers)


def archive_headers(service: RegistryService, name: str, version: str,
                    sha256: str | None = None) -> tuple[dict, dict]:
    found = service.archive(name, version) if sha256 is None else service.blob(sha256)
    return found, {"ETag": f'"{found["sha256"]}"', "Content-Length": str(found["size"]),
                   "Content-Disposition": f'attachment; filename="{name}-{version}.agent"'}

"""`/agents/{name}/versions/{version}/signatures`: signing a published version (docs/signing.md)."""
# no `from __future__ import annotations`: FastAPI must see the Depends() objects in the annotations

from typing import Annotated

from fastapi import APIRouter, Depends

from agentpkg.manifests import api_schema as api
from agentpkg.registry_server import schemas as s
from agentpkg.registry_server.auth import Principal
from agentpkg.registry_server.routes.deps import Service, required

router = APIRouter()


@router.post("/agents/{name}/versions/{version}/signatures", response_model=api.SignedVersion,
             responses=s.errors(401, 403, 404, 409, 413, 422))
def add_signature(service: Service, name: s.Name, version: s.Version, body: api.SignatureBody,
                  who: Annotated[Principal, Depends(required("signing"))]) -> api.SignedVersion:
    return service.add_signature(name, version, body.key_id, body.signature, who)

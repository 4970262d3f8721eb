"""`/keys`: publishers' signing keys on this registry (docs/signing.md)."""
# no `from __future__ import annotations`: FastAPI must see the Depends() objects in the annotations

from typing import Annotated

from fastapi import APIRouter, Depends

from agentpkg.manifests import api_schema as api
from agentpkg.registry_server import schemas as s
from agentpkg.registry_server.auth import Principal
from agentpkg.registry_server.routes.deps import Service, required

router = APIRouter()


@router.post("/keys", response_model=api.KeyInfo, responses=s.errors(401, 403, 409, 413, 422))
def register_key(service: Service, body: api.KeyBody,
                 who: Annotated[Principal, Depends(required("registering a key"))]) -> api.KeyInfo:
    return service.register_key(body.public_key, body.description, who)


@router.get("/keys", response_model=list[api.KeyInfo], responses=s.errors(401))
def list_keys(service: Service, who: Annotated[Principal, Depends(required("listing keys"))]) -> list[api.KeyInfo]:
    return service.list_keys(who)


@router.delete("/keys/{key_id}", response_model=api.KeyInfo, responses=s.errors(401, 404))
def revoke_key(service: Service, key_id: s.KeyId,
               who: Annotated[Principal, Depends(required("revoking a key"))]) -> api.KeyInfo:
    return service.revoke_key(key_id, who)

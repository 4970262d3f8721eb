"""`/whoami` and `/tokens`: the calling token, and managing tokens (admin)."""
# no `from __future__ import annotations`: FastAPI must see the Depends() objects in the annotations

from typing import Annotated

from fastapi import APIRouter, Depends

from agentpkg.manifests import api_schema as api
from agentpkg.registry_server import schemas as s
from agentpkg.registry_server.auth import Principal
from agentpkg.registry_server.routes.deps import Service, required

router = APIRouter()


@router.get("/whoami", response_model=api.WhoAmI, responses=s.errors(401))
def whoami(who: Annotated[Principal, Depends(required("whoami"))]) -> api.WhoAmI:
    return api.WhoAmI(token_id=who.token_id, scopes=list(who.scopes))


@router.get("/tokens", response_model=list[api.TokenInfo], responses=s.errors(401, 403))
def list_tokens(service: Service, who: Annotated[Principal, Depends(required("listing tokens"))]) -> list[api.TokenInfo]:
    return service.list_tokens(who)


@router.post("/tokens", status_code=201, response_model=api.NewToken, responses=s.errors(401, 403, 413))
def create_token(service: Service, body: api.TokenBody,
                 who: Annotated[Principal, Depends(required("creating tokens"))]) -> api.NewToken:
    return service.create_token(body.scopes, body.description, who)


@router.delete("/tokens/{token_id}", response_model=api.TokenInfo, responses=s.errors(401, 403, 404))
def revoke_token(service: Service, token_id: s.TokenId,
                 who: Annotated[Principal, Depends(required("revoking tokens"))]) -> api.TokenInfo:
    return service.revoke_token(token_id, who)

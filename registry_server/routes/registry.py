"""`/health`, `/limits` and `/gc`: the registry itself."""
# no `from __future__ import annotations`: FastAPI must see the Depends() objects in the annotations

from typing import Annotated

from fastapi import APIRouter, Depends

from agentpkg.manifests import api_schema as api
from agentpkg.registry_server import schemas as s
from agentpkg.registry_server.auth import Principal
from agentpkg.registry_server.routes.deps import Service, required

router = APIRouter()


@router.get("/health", response_model=api.Health, responses=s.errors())
def health(service: Service) -> api.Health:
    return service.health()


@router.get("/limits", response_model=api.RegistryLimits, responses=s.errors())
def limits(service: Service) -> api.RegistryLimits:
    return service.limits()


@router.post("/gc", response_model=api.GcResult, responses=s.errors(401, 403))
def gc(service: Service, who: Annotated[Principal, Depends(required("gc"))],
       grace_s: s.GraceSeconds = None) -> api.GcResult:
    return service.gc(who, grace_s)

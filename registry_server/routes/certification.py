"""The registry's certificate key, certification requests and certificates (docs/certificates.md)."""
# no `from __future__ import annotations`: FastAPI must see the Depends() objects in the annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Request

from agentpkg.manifests import api_schema as api
from agentpkg.registry_server import certify
from agentpkg.registry_server import schemas as s
from agentpkg.registry_server.auth import Principal
from agentpkg.registry_server.routes.deps import Service, required

router = APIRouter()


@router.get("/registry-key", response_model=api.RegistryKeyAnswer, responses=s.errors())
def registry_key(service: Service) -> api.RegistryKeyAnswer:
    return certify.registry_key(service).public()


@router.post("/agents/{name}/versions/{version}/certify", status_code=202, response_model=api.CertifyJob,
             response_description="queued", responses=s.errors(401, 403, 404, 409, 429))
def request_certification(request: Request, service: Service, name: s.Name, version: s.Version,
                          who: Annotated[Principal, Depends(required("certifying"))]) -> api.CertifyJob:
    job = certify.request(service, name, version, who)
    worker = getattr(request.app.state, "certify_worker", None)  # `serve` runs one; its tests may
    if worker is not None:
        worker.wake()
    return job


@router.get("/agents/{name}/versions/{version}/certificate", response_model=api.Certificate, responses=s.errors(404))
def certificate(service: Service, name: s.Name, version: s.Version) -> api.Certificate:
    return certify.certificate(service, name, version)

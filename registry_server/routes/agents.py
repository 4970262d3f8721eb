"""`/agents`: search; `/agents/{name}` and its versions; yanking and unyanking a version."""
# no `from __future__ import annotations`: FastAPI must see the Depends() objects in the annotations

from typing import Annotated

from fastapi import APIRouter, Depends

from agentpkg.manifests import api_schema as api
from agentpkg.registry_server import schemas as s
from agentpkg.registry_server.auth import Principal
from agentpkg.registry_server.routes.deps import Service, required

router = APIRouter()


@router.get("/agents", response_model=list[api.SearchHit], responses=s.errors())
def search(service: Service, q: s.SearchText = None, level: s.Level = None, robot: s.Robot = None,
           goal: Annotated[str | None, s.port_type_query("goal")] = None,
           action: Annotated[str | None, s.port_type_query("action")] = None,
           observation: Annotated[str | None, s.port_type_query("observation")] = None,
           kind: s.KindQuery = None, limit: s.Limit = 100) -> list[api.SearchHit]:
    return service.search(text=q, level=level, robot=robot, goal=goal, action=action, observation=observation,
                          kind=kind, limit=limit)


@router.get("/agents/{name}", response_model=api.AgentInfo, responses=s.errors(404))
def agent(service: Service, name: s.Name, newest: s.Newest = None) -> api.AgentInfo:
    return service.agent(name, newest)


@router.get("/agents/{name}/versions/{version}", response_model=api.VersionDetail, responses=s.errors(404))
def version(service: Service, name: s.Name, version: s.Version) -> api.VersionDetail:
    return service.version(name, version)


@router.post("/agents/{name}/versions/{version}/yank", response_model=api.VersionSummary,
             responses=s.errors(401, 403, 404, 413))
def yank(service: Service, name: s.Name, version: s.Version, body: api.YankBody,
         who: Annotated[Principal, Depends(required("yanking"))]) -> api.VersionSummary:
    return service.yank(name, version, body.reason, who)


@router.post("/agents/{name}/versions/{version}/unyank", response_model=api.VersionSummary,
             responses=s.errors(401, 403, 404))
def unyank(service: Service, name: s.Name, version: s.Version,
           who: Annotated[Principal, Depends(required("unyanking"))]) -> api.VersionSummary:
    return service.yank(name, version, None, who, undo=True)

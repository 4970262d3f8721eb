"""The web pages' routes: `/`, `/agents/{name}[/{version}]`, the diff page, package images, `/docs`.

Every route here is left out of the OpenAPI document (`include_in_schema=False`): the document
describes `/api/v1` only. Parameters are checked against the API's own patterns and limits
(`registry_server.schemas`, `manifests.semver`) before anything is read; a bad one gives an HTML
page that says what was wrong (400 for the search form, 404 for a path), never a traceback.
Package images come from the verified archive, only files its manifest lists (which verification
proved are exactly the archive's index), only image kinds, with their own content type,
`X-Content-Type-Options: nosniff` and a check that the bytes start like that kind of image.
"""
from __future__ import annotations

import re
from pathlib import PurePosixPath

from fastapi import APIRouter, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import HTMLResponse, Response

import agentpkg.registry_server.web.queries as queries
import agentpkg.registry_server.web.views as views
from agentpkg.manifests import identifiers, semver
from agentpkg.manifests.composite import STACK_KIND
from agentpkg.manifests.errors import AgentpkgError, IntegrityError, NotFound
from agentpkg.manifests.ports import PORT_TYPES
from agentpkg.registry_server import schemas as s
from agentpkg.registry_server.search import SearchQuery
from agentpkg.registry_server.web.render import IMAGE_TYPES, environment, is_image, swagger_folder

TEMPLATES = environment()
FILTERS = ("level", "robot", "goal", "observation", "action", "tag")
TEXT_RE = re.compile(s.TEXT_PATTERN)


def page(template: str, status: int = 200, **context) -> HTMLResponse:
    return HTMLResponse(TEMPLATES.get_template(template).render(**context), status_code=status)


def error_page(status: int, title: str, message: str, hint: str | None = None) -> HTMLResponse:
    return page("error.html", status, title=title, message=message, hint=hint)


def not_found_page(request: Request) -> HTMLResponse:
    return error_page(404, "Not found", f"There is no page at {request.url.path[:200]}.",
                      "The agents are listed on the front page; the API lives under /api/v1.")


def wants_html(request: Request) -> bool:
    """A browser asking for a page (not the API, not a client that asked for JSON)."""
    return not request.url.path.startswith("/api/") and "text/html" in request.headers.get("accept", "")


def checked_name(name: str) -> str:
    if len(name) > s.NAME_MAX or not semver.NAME_RE.match(name):
        raise NotFound(f"'{identifiers.show(name)}' is not an agent name (lowercase letters, digits and _)")
    return name


def checked_version(version: str) -> str:
    if len(version) > s.VERSION_MAX or not semver.VERSION_RE.match(version):
        raise NotFound(f"'{identifiers.show(version)}' is not a version (exact semver, e.g. 1.2.0)")
    return version


def search_form(request: Request) -> tuple[SearchQuery, int, dict, list[str]]:
    """The search form's query, page and values as typed; problems instead of a 422 JSON body."""
    params = request.query_params
    values = {key: params.get(key, "").strip() for key in ("q", *FILTERS)}
    problems = []
    if len(values["q"]) > s.QUERY_MAX or not TEXT_RE.match(values["q"]):
        problems.append(f"the search text must be printable and at most {s.QUERY_MAX} characters")
        values["q"] = ""
    if values["level"] not in ("", "high", "low"):
        problems.append("level is high or low")
    if values["robot"] and (len(values["robot"]) > s.ROBOT_MAX or not identifiers.IDENTIFIER_RE.match(values["robot"])):
        problems.append("robot is a robot name such as ur5e")
    for role in ("goal", "observation", "action"):
        if values[role] and values[role] not in PORT_TYPES:
            problems.append(f"{role} is a port type such as position3d")
    if values["tag"] and (len(values["tag"]) > identifiers.IDENTIFIER_MAX or not identifiers.IDENTIFIER_RE.match(values["tag"])):
        problems.append("a tag is letters, digits and _ . : / -")
    raw_page = params.get("page", "1")
    number = int(raw_page) if re.fullmatch(r"[0-9]{1,6}", raw_page) else 0  # not isdigit(): '²' is a digit
    if not 1 <= number <= queries.MAX_PAGE:
        problems.append(f"page is a number from 1 to {queries.MAX_PAGE}")
        number = 1
    if problems:
        for key in FILTERS:
            values[key] = ""
    query = SearchQuery(text=values["q"] or None, **{k: values[k] or None for k in FILTERS})
    return query, number, values, problems


def router(service) -> APIRouter:
    web = APIRouter(include_in_schema=False)

    def guarded(render):
        """Runs a page builder in the thread pool; the registry's errors become HTML pages (NotFound: 404)."""
        async def run(*args) -> Response:
            try:
                return await run_in_threadpool(render, *args)
            except NotFound as error:
                return error_page(404, "Not found", error.message, error.hint)
            except IntegrityError as error:  # a blob that no longer matches its digest: the registry's fault
                return error_page(500, "Damaged archive", error.message,
                                  "Tell the registry admin: its blob folder needs restoring from a backup.")
            except AgentpkgError as error:
                return error_page(error.status, "Error", error.message, error.hint)
        return run

    def index(request: Request) -> HTMLResponse:
        query, number, values, problems = search_form(request)
        with service.sessions() as session:
            found = queries.hits_page(session, query, number)
            robots = queries.robots(session)
        # relative links: the Host header is the client's to choose
        links = {n: "?" + request.url.include_query_params(page=n).query for n in (found.page - 1, found.page + 1)}
        return page("index.html", 400 if problems else 200, found=found, values=values, problems=problems,
                    robots=robots, port_types=PORT_TYPES, links=links, filtered=any(values.values()))

    def agent(name: str, version: str | None, request: Request) -> HTMLResponse:
        every = request.query_params.get("versions") == "all"
        with service.sessions() as session:
            wanted = None if version is None else checked_version(version)
            if queries.kind_of(session, checked_name(name)) == STACK_KIND:  # a composite has a page of its own
                return page("composite.html", **views.composite_view(service, session, name, wanted, every))
            return page("agent.html", **views.version_view(service, session, checked_name(name), wanted, every))

    def diff(name: str, spec: str) -> HTMLResponse:
        old, dots, new = spec.partition("...")
        if not dots:
            raise NotFound(f"'{identifiers.show(spec)}' is not OLD...NEW (e.g. 1.0.0...2.0.0)")
        with service.sessions() as session:
            return page("diff.html", **views.diff_view(service, session, checked_name(name), checked_version(old),
                                                       checked_version(new)))

    def image(name: str, version: str, path: str) -> Response:
        with service.sessions() as session:
            versions = queries.versions_of(service, session, checked_name(name))
            row = queries.shown_version(name, versions, checked_version(version))
            manifest = queries.manifest_of(session, row.id)
        kind = IMAGE_TYPES.get(PurePosixPath(path).suffix.lower())
        if path not in getattr(manifest, "files", ()) or kind is None:  # a composite holds no images
            raise NotFound(f"{name} {version} has no image '{identifiers.show(path)}'",
                           hint=f"Its files: {', '.join(getattr(manifest, 'files', ())) or 'none'}.")
        data = queries.archive_file(service, row.sha256, path) or b""
        if not is_image(data, kind):
            raise NotFound(f"{name} {version}: '{path}' is not a {kind.split('/')[1].upper()} image")
        # the bytes of a version never change (immutable), so browsers may keep them
        return Response(data, media_type=kind, headers={"Cache-Control": "public, max-age=86400",
                                                        "Content-Disposition": "inline"})

    @web.get("/", response_class=HTMLResponse)
    async def index_page(request: Request) -> Response:
        try:
            return await run_in_threadpool(index, request)
        except AgentpkgError as error:  # a query the form's checks let through but search refuses
            return error_page(400, "Search", error.message, error.hint)

    @web.get("/agents/{name}", response_class=HTMLResponse)
    async def agent_page(name: str, request: Request) -> Response:
        return await guarded(agent)(name, None, request)

    @web.get("/agents/{name}/diff/{spec}", response_class=HTMLResponse)
    async def diff_page(name: str, spec: str) -> Response:
        return await guarded(diff)(name, spec)

    @web.get("/agents/{name}/{version}", response_class=HTMLResponse)
    async def version_page(name: str, version: str, request: Request) -> Response:
        return await guarded(agent)(name, version, request)

    @web.get("/agents/{name}/{version}/files/{path:path}")
    async def package_image(name: str, version: str, path: str) -> Response:
        return await guarded(image)(name, version, path)

    @web.get("/docs", response_class=HTMLResponse)
    async def docs() -> Response:
        if swagger_folder() is None:
            return error_page(503, "API documentation", "Swagger UI is not installed beside this registry.",
                              "Install the swagger-ui-bundle package; the OpenAPI document is at /openapi.json.")
        return page("docs.html")

    return web

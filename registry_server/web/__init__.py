"""The registry's web pages: server-rendered HTML (Jinja2) for people, beside the JSON API.

- `routes`  the pages (`/`, `/agents/{name}[/{version}]`, `/agents/{name}/diff/{a}...{b}`, package
            images, `/docs`) and the HTML error pages;
- `views`   what each page shows, built from the registry's stored facts;
- `queries` the reads behind them (only the columns a page shows, paged in SQL);
- `render`  the Jinja2 environment (autoescape on) and the card's markdown, made inert;
- `templates/`, `static/` the HTML, the CSS and two tiny scripts, all served by the app itself.

Nothing is fetched from anywhere else: the Swagger UI of `/docs` is the `swagger-ui-bundle`
package's copy, served from `/static/swagger/`. Every answer of the app carries the security
headers of `SecurityHeaders`: a Content-Security-Policy that allows only the app's own scripts,
styles and images (no inline script), `X-Frame-Options: DENY`, `X-Content-Type-Options: nosniff`
and a `Referrer-Policy`.

Imports `manifests` and the rest of `registry_server`; the API module mounts it (`mount`).
"""
from __future__ import annotations

from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.responses import FileResponse, Response
from fastapi.staticfiles import StaticFiles
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from agentpkg.registry_server.web.render import swagger_folder
from agentpkg.registry_server.web.routes import error_page, not_found_page, router, wants_html

STATIC = Path(__file__).parent / "static"
SWAGGER_FILES = ("swagger-ui-bundle.js", "swagger-ui.css")
PAGE_POLICY = ("default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self'; object-src 'none'; "
               "base-uri 'none'; form-action 'self'; frame-ancestors 'none'")
# Swagger UI sets style attributes from its scripts and draws its icons as data: URLs
DOCS_POLICY = ("default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data:; "
               "object-src 'none'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'")
HEADERS = [(b"x-frame-options", b"DENY"), (b"x-content-type-options", b"nosniff"),
           (b"referrer-policy", b"same-origin")]

__all__ = ["mount", "not_found_page", "error_page", "wants_html", "page_for_error"]


class SecurityHeaders:
    """Adds the security headers to every answer (pages, images, static files, the API)."""

    def __init__(self, app: ASGIApp):
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        policy = (DOCS_POLICY if scope["path"] == "/docs" else PAGE_POLICY).encode()

        async def adding(message: Message) -> None:
            if message["type"] == "http.response.start":
                present = {name.lower() for name, _ in message.get("headers", [])}
                extra = [(k, v) for k, v in [(b"content-security-policy", policy), *HEADERS] if k not in present]
                message = {**message, "headers": [*message.get("headers", []), *extra]}
            await send(message)

        await self.app(scope, receive, adding)


def mount(app: FastAPI, service) -> None:
    """The pages, the static files and Swagger UI's assets on `app`; the headers around all of it."""
    app.include_router(router(service))
    app.mount("/static/site", StaticFiles(directory=STATIC), name="static")

    @app.get("/static/swagger/{file}", include_in_schema=False)
    def swagger_asset(file: str) -> Response:
        folder = swagger_folder()
        if file not in SWAGGER_FILES or folder is None:
            return error_page(404, "Not found", f"There is no Swagger UI file '{file[:100]}' here.",
                              None if folder else "Install swagger-ui-bundle beside the registry for /docs.")
        return FileResponse(folder / file)

    app.add_middleware(SecurityHeaders)


def page_for_error(scope: Scope, status: int, title: str, message: str, hint: str) -> Response | None:
    """The HTML error page for a browser's request that failed past every handler (a database
    outage: `middleware.LastResort`), or None for the API and clients that asked for JSON."""
    if not wants_html(Request(scope)):
        return None
    return error_page(status, title, message, hint)

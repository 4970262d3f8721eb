"""ASGI middleware around the API: the last-resort error answer and the size of JSON bodies.

`LastResort` sits outside the app's exception handlers (which answer every `AgentpkgError` and
HTTP error): whatever still escapes becomes a JSON answer, never uvicorn's plain-text 500 with a
traceback in the server log and none of our error shape for the client:

- a client that went away mid-request (`ClientDisconnect`, a cancelled stream): one info line;
- the database busy or unreachable (SQLAlchemy `OperationalError`): `503 registry_unavailable`;
- anything else: `500 internal_error`, its traceback logged once on the server, never sent.

A web page (a browser's request outside `/api/`, as `page(scope, ...)` decides) gets the same
status and message as an HTML error page; the API always answers JSON.

`BodyLimit` refuses bodies over `MAX_JSON_BODY` on every route but publish (which bounds its
archive itself while streaming it), so a 1 GB token request is never buffered whole.
"""
from __future__ import annotations

import json
import logging
from typing import Callable

from sqlalchemy.exc import OperationalError
from starlette.exceptions import HTTPException
from starlette.requests import ClientDisconnect
from starlette.responses import Response
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from agentpkg.registry_server.db import UNAVAILABLE

# uvicorn's own error logger: its lines come out where, and formatted as, the server's do
log = logging.getLogger("uvicorn.error")

MAX_JSON_BODY = 64 * 1024


def error_body(code: str, message: str, hint: str | None = None) -> bytes:
    return json.dumps({"error": {"code": code, "message": message, "hint": hint, "problems": []}}).encode()


async def send_json_error(send: Send, status: int, body: bytes, headers: list | None = None) -> None:
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                            *(headers or [])]})
    await send({"type": "http.response.body", "body": body})


# (scope, status, title, message, hint) -> the web page's HTML answer, or None for an API request
PageFor = Callable[[Scope, int, str, str, str], Response | None]


class LastResort:
    def __init__(self, app: ASGIApp, page: PageFor | None = None):
        self.app = app
        self.page = page

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = False

        async def watching(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        what = f"{scope.get('method', '?')} {scope.get('path', '?')}"
        try:
            await self.app(scope, receive, watching)
        except ClientDisconnect:
            log.info("%s: the client disconnected before the request was done", what)
        except OperationalError as error:
            log.warning("%s: database unavailable: %s", what, str(error.orig)[:200])
            if not started:
                await self._answer(scope, receive, send, 503, "registry_unavailable", "Registry unavailable",
                                   UNAVAILABLE, "Try again in a moment; if it persists, tell the registry admin.",
                                   [(b"retry-after", b"5")])
        except Exception:  # the last resort: by design it catches what nothing else did
            log.exception("%s: unexpected error", what)
            if not started:
                await self._answer(scope, receive, send, 500, "internal_error", "Internal error",
                                   "the registry hit an unexpected error; it is logged on the server",
                                   "Try again; if it persists, tell the registry admin (the server log has the details).")

    async def _answer(self, scope: Scope, receive: Receive, send: Send, status: int, code: str, title: str,
                      message: str, hint: str, headers: list | None = None) -> None:
        page = self.page(scope, status, title, message, hint) if self.page is not None else None
        if page is None:
            await send_json_error(send, status, error_body(code, message, hint), headers)
            return
        for name, value in headers or []:
            page.headers[name.decode()] = value.decode()
        await page(scope, receive, send)


class BodyTooLarge(HTTPException):
    """Raised while reading a body past the limit; an HTTPException so that FastAPI's body parser
    passes it on to the app's handlers (JSON `413 payload_too_large`) instead of making it a 400."""

    def __init__(self, size: int, limit: int):
        super().__init__(413, f"the request body is {size:,} bytes or more, over the limit of {limit:,} bytes "
                              "for JSON requests")


class BodyLimit:
    """Refuses a request body over `limit` bytes, except on the routes in `exempt` (method, path)."""

    def __init__(self, app: ASGIApp, limit: int = MAX_JSON_BODY, exempt: tuple[tuple[str, str], ...] = ()):
        self.app = app
        self.limit = limit
        self.exempt = set(exempt)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or (scope["method"], scope["path"]) in self.exempt:
            await self.app(scope, receive, send)
            return
        declared = dict(scope["headers"]).get(b"content-length", b"")
        if declared.isdigit() and int(declared) > self.limit:
            await send_json_error(send, 413, error_body("payload_too_large", BodyTooLarge(int(declared), self.limit).detail))
            return
        received = 0

        async def counting() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.limit:
                    raise BodyTooLarge(received, self.limit)
            return message

        await self.app(scope, counting, send)

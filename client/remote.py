"""The registry over HTTP (`AGENTPKG_REGISTRY=http(s)://...`), with httpx.

Every response passes through `raise_for_status`, the one place where the server's JSON errors
(`{"error": {"code", "message", "hint", "problems"}}`) become the same `AgentpkgError` subclasses
the service raised (looked up in `ERRORS_BY_CODE`), with a 503's `Retry-After` as `retry_after`.
Transport failures and timeouts on JSON calls become `RegistryUnavailable`. Requests safe to send
twice (GET, HEAD and publish) are sent again when the registry answers 503 or the connection is
lost mid-exchange, with backoff, a line on stderr each time (`client.retry`, `_retrying`). It is a
`client.backend.RegistryBackend`, as `client.embedded.EmbeddedBackend` is.

Nothing a server sends is read unbounded: a JSON answer stops at `MAX_JSON_BYTES`, the resolution
header of install's one-request answer at `MAX_RESOLVED_HEADER`, an archive at the size that
resolution promised, every read waits at most `read_timeout_s` and one answer or download at most
`deadline_s` in all (a "slow drip" cannot hold the client). Every answer is then parsed strictly
into the wire's model (`manifests.api_schema` through `client.answers.parse_answer`); what it means
(the agent asked for, the requirement, the size) is `client.registry`'s to check. Publishing
streams an archive file from disk; nothing here holds a whole archive.
"""
from __future__ import annotations

import itertools
import json
import sys
import time
from collections import Counter
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator, TypeVar

import httpx

from agentpkg.client.answers import MAX_JSON_BYTES, InvalidAnswer, announced_limit, parse_answer
from agentpkg.client.backend import Progress, Served, Sink
from agentpkg.client.retry import RetryPolicy
from agentpkg.client.retry import kind as retry_kind
from agentpkg.client.retry import notice as retry_notice
from agentpkg.client.retry import why as retry_why
from agentpkg.manifests import api_schema as api
from agentpkg.manifests.api_schema import API_PREFIX as API
from agentpkg.manifests.api_schema import LIMIT_HEADER, RESOLVED_HEADER, SIGNATURE_HEADER
from agentpkg.manifests.errors import ERRORS_BY_CODE, AgentpkgError, IntegrityError, NotFound, RegistryUnavailable

# the resolution with 16 signatures and a 1,000-character yank reason is ~12 KB; httpcore stops any
# header block at 100 KiB before this is read
MAX_RESOLVED_HEADER = 32 * 1024
UPLOAD_CHUNK = 1024 * 1024
T = TypeVar("T")
SAFE_METHODS = ("GET", "HEAD")  # retried on a busy answer or a lost connection; so is publish (client.retry)
# a connection lost during the exchange (a worker that died or restarted, a kept-alive connection the
# server had closed): worth asking again. One never made (nothing listens there) is not.
DROPPED = (httpx.RemoteProtocolError, httpx.ReadError, httpx.WriteError)


def _to_stderr(text: str) -> None:
    print(text, file=sys.stderr)


class _TooSlow(Exception):
    pass


def _declared_length(response: httpx.Response) -> int | None:
    try:
        return int(response.headers["content-length"])
    except (KeyError, ValueError):
        return None


def _read_json_body(response: httpx.Response, deadline: float) -> bytes:
    """The body, decoded, refused past MAX_JSON_BYTES (checked while reading, not after)."""
    declared = _declared_length(response)
    if declared is not None and declared > MAX_JSON_BYTES:
        raise _oversize(response, f"announced {declared:,} bytes")
    parts, size = [], 0
    for chunk in response.iter_bytes():
        size += len(chunk)
        if size > MAX_JSON_BYTES:
            raise _oversize(response, f"sent more than {MAX_JSON_BYTES:,} bytes")
        if time.monotonic() > deadline:
            raise _TooSlow()
        parts.append(chunk)
    return b"".join(parts)


def _oversize(response: httpx.Response, what: str) -> InvalidAnswer:
    return InvalidAnswer(f"the registry's answer to {response.request.method} {response.request.url} {what}; "
                         f"agentpkg reads at most {MAX_JSON_BYTES:,} bytes of JSON; refused",
                         hint="Check that AGENTPKG_REGISTRY / --registry points at an agentpkg registry you trust.")


def _parse_json(response: httpx.Response, body: bytes):
    try:
        return json.loads(body)
    except (ValueError, RecursionError):
        content_type = response.headers.get("content-type", "no content type")
        raise InvalidAnswer(f"the registry's answer to {response.request.method} {response.request.url} is not "
                            f"JSON ({content_type}, {len(body):,} bytes); refused",
                            hint="Is AGENTPKG_REGISTRY / --registry an agentpkg registry?") from None


def raise_for_status(response: httpx.Response, body: bytes = b"") -> None:
    """Raises the `AgentpkgError` a failed response carries; returns quietly on success."""
    if response.is_success:
        return
    try:
        error = json.loads(body)["error"]
        cls = ERRORS_BY_CODE.get(error["code"], AgentpkgError)
        message, hint, problems = error["message"], error.get("hint"), error.get("problems")
        if not (isinstance(message, str) and isinstance(hint, (str, type(None)))
                and isinstance(problems, (list, type(None))) and all(isinstance(p, str) for p in problems or [])):
            raise TypeError("not an agentpkg error")
    except (ValueError, KeyError, TypeError, RecursionError):
        cls = RegistryUnavailable if response.status_code >= 500 else AgentpkgError
        error = cls(f"the registry answered {response.status_code} {response.reason_phrase} for "
                    f"{response.request.method} {response.request.url}",
                    hint="Is AGENTPKG_REGISTRY / --registry an agentpkg registry?")
        error.status = response.status_code  # a proxy's 502 is not the registry's 503
    else:
        error = cls(message, hint=hint, problems=problems)
    if hasattr(error, "retry_after"):  # a busy registry (503) says when to ask again
        error.retry_after = _retry_after(response)
    raise error from None


def _retry_after(response: httpx.Response) -> float | None:
    """`Retry-After` in seconds (the registry sends a number; an HTTP date or garbage counts as absent)."""
    text = response.headers.get("retry-after", "")
    return float(text) if text.isdigit() and len(text) <= 6 else None


def transient(error: Exception) -> bool:
    """Worth asking again: a 503 answer, or a connection lost during the exchange."""
    if isinstance(error, AgentpkgError):
        return isinstance(error, RegistryUnavailable) and error.status == 503
    return isinstance(error, DROPPED)


class RemoteBackend:
    def __init__(self, url: str, token: str | None = None, read_timeout_s: float = 30.0,
                 deadline_s: float = 600.0, retry: RetryPolicy = RetryPolicy(),
                 notice: Callable[[str], None] | None = None):
        self.url = url.rstrip("/")
        self.read_timeout_s = read_timeout_s
        self.deadline_s = deadline_s
        self.retry = retry
        self.notice = notice or _to_stderr  # one line per retry
        self.retried: Counter[str] = Counter()  # retries so far by `client.retry.kind` (for benchmarks)
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self.http = httpx.Client(base_url=self.url + API, headers=headers, timeout=httpx.Timeout(read_timeout_s))

    def close(self) -> None:
        self.http.close()

    def _unreachable(self, why: str) -> RegistryUnavailable:
        return RegistryUnavailable(f"cannot reach the registry at {self.url}: {why}",
                                   hint="Check --registry / AGENTPKG_REGISTRY and that `agentpkg serve` runs there.")

    def _why_no_answer(self, error: Exception) -> str:
        """What stopped an answer that never came whole: the deadline, a read timeout, the transport."""
        if isinstance(error, _TooSlow):
            return f"its answer took longer than {self.deadline_s:g} s (AGENTPKG_DOWNLOAD_DEADLINE_S)"
        if isinstance(error, httpx.TimeoutException):
            return f"no answer for {self.read_timeout_s:g} s (AGENTPKG_READ_TIMEOUT_S)"
        return str(error)

    def _cut_short(self, what: str, error: Exception, received: int, size: int) -> IntegrityError:
        """A download that stopped before its promised size: why, and how many bytes really arrived."""
        stopped = f"stopped after {received:,} of {size:,} bytes"
        if isinstance(error, _TooSlow):
            return IntegrityError(f"{what} took longer than {self.deadline_s:g} s (AGENTPKG_DOWNLOAD_DEADLINE_S); "
                                  f"{stopped}")
        if isinstance(error, httpx.TimeoutException):
            return IntegrityError(f"{what} stalled: no data for {self.read_timeout_s:g} s (AGENTPKG_READ_TIMEOUT_S); "
                                  f"{stopped}")
        return IntegrityError(f"{what} was cut short after {received:,} of {size:,} bytes ({error})")

    def _retrying(self, safe: bool, deadline: float, attempt: Callable[[], T]) -> T:
        """`attempt()`, tried again under `self.retry` when it is `safe` to send twice and it met a
        busy registry or lost its connection (`client.retry`); the last error is raised."""
        started = time.monotonic()
        for number in itertools.count(1):
            try:
                return attempt()
            except (AgentpkgError, *DROPPED) as error:
                wait = self.retry.wait(number, time.monotonic() - started, getattr(error, "retry_after", None)) \
                    if safe and transient(error) else None
                if wait is None or time.monotonic() + wait > deadline:
                    raise
                self.retried[retry_kind(error)] += 1
                self.notice(retry_notice(retry_why(error), wait, number, self.retry))
                time.sleep(wait)
        raise AssertionError("unreachable")  # pragma: no cover

    def _call(self, method: str, path: str, model, what: str,
              body: Callable[[], bytes | Iterator[bytes]] | None = None, safe: bool | None = None, **kwargs):
        """One JSON exchange, its answer parsed as `model` (`what` names it in a refusal). `body()`
        gives the content for each try; `safe` (GET and HEAD unless told) lets a busy answer or a lost
        connection be retried."""
        deadline = time.monotonic() + self.deadline_s

        def attempt():
            content = body() if body is not None else None
            with self.http.stream(method, path, content=content, **kwargs) as response:
                data = _read_json_body(response, deadline)
            raise_for_status(response, data)
            return _parse_json(response, data)
        try:
            answer = self._retrying(method in SAFE_METHODS if safe is None else safe, deadline, attempt)
        except (_TooSlow, httpx.TransportError) as error:
            raise self._unreachable(self._why_no_answer(error)) from None
        return parse_answer(model, answer, what, self.url)

    def _open(self, path: str, deadline: float, **kwargs) -> httpx.Response:
        """GET `path` with the answer's body unread (the caller closes it) when it succeeds; an error
        answer is read and raised here, a busy one (or a lost connection) retried first."""
        def attempt() -> httpx.Response:
            response = self.http.send(self.http.build_request("GET", path, **kwargs), stream=True)
            if response.is_success:
                return response
            try:
                data = _read_json_body(response, deadline)
            finally:
                response.close()
            raise_for_status(response, data)
            raise AssertionError("unreachable")  # pragma: no cover
        return self._retrying(True, deadline, attempt)

    def health(self) -> api.Health:
        return self._call("GET", "/health", api.Health, "/health")

    def limits(self) -> api.RegistryLimits | None:
        """The registry's package limit; None from a registry older than `/limits`, which announces none."""
        try:
            return self._call("GET", "/limits", api.RegistryLimits, "its package limit")
        except NotFound:
            return None

    def publish(self, archive: bytes | Path, signature: dict | None = None) -> api.PublishResult:
        """Uploads archive bytes, or an archive file streamed from disk in chunks (never read whole)."""
        headers = {"Content-Type": "application/octet-stream"}
        if signature is not None:  # one header, so the version and its signature are stored together
            headers[SIGNATURE_HEADER] = f"{signature['key_id']}:{signature['signature']}"
        # safe to send again: the same bytes published twice answer 200 "already published"
        if isinstance(archive, (bytes, bytearray)):
            data = bytes(archive)
            return self._call("POST", "/agents", api.PublishResult, "the publish", body=lambda: data, safe=True,
                              headers=headers)
        # the length up front, so a registry refuses an archive over its limit before any of it is sent
        headers["Content-Length"] = str(Path(archive).stat().st_size)
        return self._call("POST", "/agents", api.PublishResult, "the publish", body=lambda: _file_chunks(Path(archive)),
                          safe=True, headers=headers)

    def add_signature(self, name: str, version: str, signature: dict) -> api.SignedVersion:
        body = api.SignatureBody.model_construct(key_id=signature["key_id"], signature=signature["signature"])
        return self._call("POST", f"/agents/{name}/versions/{version}/signatures", api.SignedVersion,
                          "the signature upload", json=body.model_dump())

    def register_key(self, public_key: str, description: str = "") -> api.KeyInfo:
        body = api.KeyBody.model_construct(public_key=public_key, description=description)
        return self._call("POST", "/keys", api.KeyInfo, "key register", json=body.model_dump())

    def list_keys(self) -> list[api.KeyInfo]:
        return self._call("GET", "/keys", list[api.KeyInfo], "key registered")

    def revoke_key(self, key_id: str) -> api.KeyInfo:
        return self._call("DELETE", f"/keys/{key_id}", api.KeyInfo, "key unregister")

    def resolve(self, requirement: str, kind: str | None = None) -> api.SignedVersion:
        return self._call("GET", "/resolve", api.SignedVersion, f"/resolve {requirement}",
                          params=_with_kind({"requirement": requirement}, kind))

    @contextmanager
    def resolve_archive(self, requirement: str, kind: str | None = None) -> Iterator[Served]:
        """Install's one round trip: `GET /resolve?archive=true` answers the archive, the resolution in
        `X-Agentpkg-Resolved`. Yields it with the body unread (`Served.copy` streams it); leaving the
        block without copying drops the connection. A registry that ignores `archive` (older than it)
        answers the resolution as JSON: `Served.copy` is then None and the caller downloads the archive."""
        deadline = time.monotonic() + self.deadline_s
        what = f"/resolve {requirement}"
        try:
            response = self._open("/resolve", deadline,
                                  params=_with_kind({"requirement": requirement, "archive": "true"}, kind),
                                  headers={"Accept-Encoding": "identity"})
            try:
                # the header says "this is the archive"; without it the answer is JSON (an older registry
                # answers the resolution alone), read as carefully as any JSON answer
                if RESOLVED_HEADER not in response.headers:
                    data = _parse_json(response, _read_json_body(response, deadline))
                    yield Served(parse_answer(api.SignedVersion, data, what, self.url), None)
                    return
                answer: api.SignedVersion = parse_answer(api.SignedVersion, _resolved_header(response), what, self.url)
                limit = announced_limit(response.headers.get(LIMIT_HEADER), self.url)

                def copy(sink: Sink, size: int, progress: Progress | None = None) -> int:
                    return self._copy_body(response, f"the download of {answer.name} {answer.version}", sink, size,
                                           progress, deadline)
                yield Served(answer, limit, copy)
            finally:
                response.close()
        except (_TooSlow, httpx.TransportError) as error:
            raise self._unreachable(self._why_no_answer(error)) from None

    def agent(self, name: str, newest: int | None = None) -> api.AgentInfo:
        # a registry that does not know `newest` ignores it and answers every version
        return self._call("GET", f"/agents/{name}", api.AgentInfo, name, params={"newest": newest} if newest else None)

    def version(self, name: str, version: str) -> api.VersionDetail:
        return self._call("GET", f"/agents/{name}/versions/{version}", api.VersionDetail, f"{name} {version}")

    def search(self, *, text: str | None = None, level: str | None = None, robot: str | None = None,
               goal: str | None = None, action: str | None = None, observation: str | None = None,
               kind: str | None = None, limit: int = 100) -> list[api.SearchHit]:
        filters = {"q": text, "level": level, "robot": robot, "goal": goal, "action": action,
                   "observation": observation, "kind": kind, "limit": limit}
        return self._call("GET", "/agents", list[api.SearchHit], "the search",
                          params={k: v for k, v in filters.items() if v is not None})

    def yank(self, name: str, version: str, reason: str | None, undo: bool = False) -> api.VersionSummary:
        if undo:
            return self._call("POST", f"/agents/{name}/versions/{version}/unyank", api.VersionSummary, "the yank")
        body = api.YankBody.model_construct(reason=reason or "")
        return self._call("POST", f"/agents/{name}/versions/{version}/yank", api.VersionSummary, "the yank",
                          json=body.model_dump())

    def whoami(self) -> api.WhoAmI:
        return self._call("GET", "/whoami", api.WhoAmI, "whoami")

    def create_token(self, scopes: list[str], description: str = "") -> api.NewToken:
        body = api.TokenBody.model_construct(scopes=scopes, description=description)
        return self._call("POST", "/tokens", api.NewToken, "token create", json=body.model_dump())

    def list_tokens(self) -> list[api.TokenInfo]:
        return self._call("GET", "/tokens", list[api.TokenInfo], "token list")

    def revoke_token(self, token_id: int) -> api.TokenInfo:
        return self._call("DELETE", f"/tokens/{token_id}", api.TokenInfo, "token revoke")

    def gc(self, grace_s: float | None = None) -> api.GcResult:
        return self._call("POST", "/gc", api.GcResult, "gc", params={} if grace_s is None else {"grace_s": grace_s})

    def registry_key(self) -> api.RegistryKeyAnswer:
        return self._call("GET", "/registry-key", api.RegistryKeyAnswer, "/registry-key")

    def certify(self, name: str, version: str) -> api.CertifyJob:
        """Queues a certification (admin); the server's worker runs it."""
        return self._call("POST", f"/agents/{name}/versions/{version}/certify", api.CertifyJob, "the certify request")

    def certificate(self, name: str, version: str) -> api.Certificate:
        return self._call("GET", f"/agents/{name}/versions/{version}/certificate", api.Certificate,
                          f"the certificate of {name} {version}")

    def download(self, name: str, version: str, sink: Sink, size: int, progress: Progress | None = None) -> int:
        """Streams exactly `size` bytes (what /resolve promised) into `sink`, or raises IntegrityError.

        More bytes than promised, a Content-Length that disagrees, a read that waits over
        `read_timeout_s` or a download over `deadline_s` stop it at once; the message counts the
        bytes that really arrived.
        """
        what = f"the download of {name} {version}"
        deadline = time.monotonic() + self.deadline_s
        try:
            # identity: the archive is gzip already, and its bytes are what the digest covers
            response = self._open(f"/agents/{name}/versions/{version}/archive", deadline,
                                  headers={"Accept-Encoding": "identity"})
            try:
                return self._copy_body(response, what, sink, size, progress, deadline)
            finally:
                response.close()
        # an error answer that drips, or no answer's headers in time (the body's own are caught in _copy_body)
        except (_TooSlow, httpx.TransportError) as error:
            raise self._cut_short(what, error, 0, size) from None

    def _copy_body(self, response: httpx.Response, what: str, sink: Sink, size: int, progress: Progress | None,
                   deadline: float) -> int:
        """Streams exactly `size` bytes of an archive answer into `sink`, or raises IntegrityError."""
        received = 0
        try:
            declared = _declared_length(response)
            if declared is not None and declared != size:
                raise IntegrityError(f"{what}: its Content-Length is {declared:,} bytes, but the registry "
                                     f"promised {size:,}; refused before reading it")
            for chunk in response.iter_raw():  # each chunk as it arrives, so the count is real
                if received + len(chunk) > size:
                    raise IntegrityError(f"{what} sent more than the {size:,} bytes promised; stopped")
                sink.write(chunk)
                received += len(chunk)
                if progress:
                    progress(received, size)
                if time.monotonic() > deadline:
                    raise _TooSlow()
        except (_TooSlow, httpx.TransportError) as error:
            raise self._cut_short(what, error, received, size) from None
        if received != size:
            raise IntegrityError(f"{what} was cut short after {received:,} of {size:,} bytes")
        return received


def _resolved_header(response: httpx.Response) -> object:
    text = response.headers[RESOLVED_HEADER]
    where = f"{response.request.method} {response.request.url}"
    try:
        if len(text) > MAX_RESOLVED_HEADER:
            raise ValueError("too long")
        return json.loads(text)
    except (ValueError, RecursionError):
        raise InvalidAnswer(f"the registry's answer to {where} has a {RESOLVED_HEADER} header that is not JSON of at "
                            f"most {MAX_RESOLVED_HEADER:,} characters; refused",
                            hint="Is AGENTPKG_REGISTRY / --registry an agentpkg registry?") from None


def _with_kind(params: dict, kind: str | None) -> dict:
    """`params` and the package kind asked for, if any (none: as asked before registries had kinds)."""
    return params if kind is None else {**params, "kind": kind}


def _file_chunks(path: Path) -> Iterator[bytes]:
    with open(path, "rb") as handle:
        while chunk := handle.read(UPLOAD_CHUNK):
            yield chunk

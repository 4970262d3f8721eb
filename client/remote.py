"""The registry over HTTP (`AGENTPKG_REGISTRY=http(s)://...`), with httpx.

Every response passes through `raise_for_status`, the one place where the server's JSON errors
(`{"error": {"code", "message", "hint", "problems"}}`) become the same `AgentpkgError` subclasses
the service raised (looked up in `ERRORS_BY_CODE`). Transport failures become
`RegistryUnavailable`. Method names and return values match `client.embedded.EmbeddedBackend`.
"""
from __future__ import annotations

from typing import BinaryIO, Callable

import httpx

from manifests.errors import ERRORS_BY_CODE, AgentpkgError, IntegrityError, RegistryUnavailable

API = "/api/v1"
Progress = Callable[[int, int], None]


def raise_for_status(response: httpx.Response) -> None:
    """Raises the `AgentpkgError` a failed response carries; returns quietly on success."""
    if response.is_success:
        return
    try:
        error = response.json()["error"]
        cls = ERRORS_BY_CODE.get(error["code"], AgentpkgError)
        raise cls(error["message"], hint=error.get("hint"), problems=error.get("problems"))
    except (ValueError, KeyError, TypeError):
        pass
    cls = RegistryUnavailable if response.status_code >= 500 else AgentpkgError
    raise cls(f"the registry answered {response.status_code} {response.reason_phrase} for "
              f"{response.request.method} {response.request.url}", hint="Is AGENTPKG_REGISTRY an agentpkg registry?")


class RemoteBackend:
    def __init__(self, url: str, token: str | None = None, timeout: float = 30.0):
        self.url = url.rstrip("/")
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self.http = httpx.Client(base_url=self.url + API, headers=headers, timeout=timeout)

    def close(self) -> None:
        self.http.close()

    def _call(self, method: str, path: str, **kwargs):
        try:
            response = self.http.request(method, path, **kwargs)
        except httpx.TransportError as error:
            raise RegistryUnavailable(f"cannot reach the registry at {self.url}: {error}",
                                      hint="Check AGENTPKG_REGISTRY and that `agentpkg serve` runs there.") from None
        raise_for_status(response)
        return response.json()

    def health(self) -> dict:
        return self._call("GET", "/health")

    def publish(self, data: bytes) -> dict:
        return self._call("POST", "/agents", content=data, headers={"Content-Type": "application/octet-stream"})

    def resolve(self, requirement: str) -> dict:
        return self._call("GET", "/resolve", params={"requirement": requirement})

    def agent(self, name: str) -> dict:
        return self._call("GET", f"/agents/{name}")

    def version(self, name: str, version: str) -> dict:
        return self._call("GET", f"/agents/{name}/versions/{version}")

    def search(self, **filters) -> list[dict]:
        params = {("q" if k == "text" else k): v for k, v in filters.items() if v is not None}
        return self._call("GET", "/agents", params=params)

    def yank(self, name: str, version: str, reason: str | None, undo: bool = False) -> dict:
        if undo:
            return self._call("POST", f"/agents/{name}/versions/{version}/unyank")
        return self._call("POST", f"/agents/{name}/versions/{version}/yank", json={"reason": reason or ""})

    def whoami(self) -> dict:
        return self._call("GET", "/whoami")

    def create_token(self, scopes: list[str], description: str = "") -> dict:
        return self._call("POST", "/tokens", json={"scopes": scopes, "description": description})

    def list_tokens(self) -> list[dict]:
        return self._call("GET", "/tokens")

    def revoke_token(self, token_id: int) -> dict:
        return self._call("DELETE", f"/tokens/{token_id}")

    def gc(self, grace_s: float | None = None) -> dict:
        return self._call("POST", "/gc", params={} if grace_s is None else {"grace_s": grace_s})

    def download(self, name: str, version: str, sink: BinaryIO, progress: Progress | None = None) -> int:
        """Streams the archive into `sink`; raises IntegrityError when it arrives short."""
        received = 0
        total = 0
        try:
            with self.http.stream("GET", f"/agents/{name}/versions/{version}/archive") as response:
                if not response.is_success:
                    response.read()
                    raise_for_status(response)
                total = int(response.headers.get("content-length", 0))
                for chunk in response.iter_bytes(1024 * 1024):
                    sink.write(chunk)
                    received += len(chunk)
                    if progress:
                        progress(received, total)
        except httpx.TransportError as error:
            raise IntegrityError(f"the download of {name} {version} was cut short after {received:,} of "
                                 f"{total:,} bytes ({error})") from None
        if total and received != total:
            raise IntegrityError(f"the download of {name} {version} gave {received:,} bytes, "
                                 f"but its Content-Length is {total:,}")
        return received

"""Registry tokens saved by `agentpkg login`: `settings.credentials_file` (JSON, mode 0600).

`{"tokens": {"<registry url>": "<token>"}}`. `AGENTPKG_TOKEN` (read in client.settings) wins over
the file.
"""
from __future__ import annotations

import json
from pathlib import Path

from client.settings import Settings
from manifests.manifest import write_atomic


def _load(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def _key(url: str) -> str:
    return url.rstrip("/")


def token_for(settings: Settings, url: str | None = None) -> str | None:
    if settings.token:
        return settings.token
    return _load(settings.credentials_file).get("tokens", {}).get(_key(url or settings.registry))


def save_token(settings: Settings, url: str, token: str) -> Path:
    path = settings.credentials_file
    data = _load(path)
    data.setdefault("tokens", {})[_key(url)] = token
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, json.dumps(data, indent=2, sort_keys=True).encode(), mode=0o600)
    return path

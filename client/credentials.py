"""What `agentpkg login` saves: `settings.credentials_file` (JSON, mode 0600).

    {"tokens": {"<registry url>": "<token>"}, "default_registry": "<registry url>"}

`AGENTPKG_TOKEN` (read in client.settings) wins over the saved tokens; `--registry` and
`AGENTPKG_REGISTRY` win over the saved default registry. The file is validated when read: a
corrupt one is a clear `ConfigError` naming it, never silently ignored (that would quietly send
commands to another registry), and one that others can read or write is refused
(client/file_modes.py).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from agentpkg.client.file_modes import SECRET, check_mode
from agentpkg.manifests.errors import ConfigError
from agentpkg.manifests.package_io.files import write_atomic

if TYPE_CHECKING:  # only a type here: settings reads the saved default registry through this module
    from agentpkg.client.settings import Settings

MAX_FILE_BYTES = 1024 * 1024


class Credentials(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    tokens: dict[str, str] = Field(default_factory=dict)
    default_registry: str | None = None


def _load(path: Path) -> Credentials:
    check_mode(path, "the credentials file", SECRET,
               "and log in again (`agentpkg login URL`) if others may have copied its tokens")
    try:
        if not path.is_file():
            return Credentials()
        if path.stat().st_size > MAX_FILE_BYTES:
            raise ConfigError(f"{path}: the credentials file is over {MAX_FILE_BYTES:,} bytes; it is not one "
                              "agentpkg wrote", hint="Delete it and run `agentpkg login URL` again.")
        data = json.loads(path.read_text(encoding="utf-8"))
        return Credentials.model_validate(data)
    except (OSError, UnicodeDecodeError, ValueError, ValidationError) as error:
        reason = error.errors()[0]["msg"] if isinstance(error, ValidationError) else str(error)
        raise ConfigError(f"{path}: the credentials file is corrupt ({reason})",
                          hint='It should be {"tokens": {"URL": "TOKEN"}, "default_registry": "URL"}. '
                               "Fix it, or delete it and run `agentpkg login URL` again.") from None


def _key(url: str) -> str:
    return url.rstrip("/")


def token_for(settings: Settings, url: str | None = None) -> str | None:
    if settings.token:
        return settings.token
    return _load(settings.credentials_file).tokens.get(_key(url or settings.registry))


def default_registry(settings: Settings) -> str | None:
    """The registry the last `agentpkg login URL` made the default, if any."""
    return _load(settings.credentials_file).default_registry


def save_token(settings: Settings, url: str, token: str, make_default: bool = True) -> Path:
    """Saves the token for `url` and (by default) makes `url` the default registry."""
    path = settings.credentials_file
    data = _load(path)
    data.tokens[_key(url)] = token
    if make_default:
        data.default_registry = _key(url)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, json.dumps(data.model_dump(), indent=2, sort_keys=True).encode(), mode=0o600)
    return path

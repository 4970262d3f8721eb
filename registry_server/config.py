"""Where a registry keeps its data: one folder by default, or a database URL plus a blob folder.

Layout of a registry folder (the embedded registry and `agentpkg serve --data DIR` share it):

    DIR/registry.db        SQLite metadata (agents, versions, port facets, tokens)
    DIR/blobs/<sha256>     archives, content-addressed
    DIR/blobs/.*.tmp       blobs being written (collected by gc when stale)
    DIR/admin-token        the first admin token, mode 0600 (written by the first `serve`)
    DIR/registry.toml      optional settings of this registry, read by both ways in:
                           max_upload_bytes, gc_grace_s, database_url, blob_dir

A team points several workers at one PostgreSQL URL (`database_url`) and one shared blob folder.
"""
from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

from manifests.errors import ConfigError

DEFAULT_MAX_UPLOAD = 64 * 1024 * 1024
DB_FILE = "registry.db"
BLOB_DIR = "blobs"
ADMIN_TOKEN_FILE = "admin-token"
SETTINGS_FILE = "registry.toml"
FILE_KEYS = ("max_upload_bytes", "gc_grace_s", "database_url", "blob_dir")


@dataclass(frozen=True)
class RegistryConfig:
    data_dir: Path
    database_url: str | None = None
    blob_dir: Path | None = None
    max_upload_bytes: int = DEFAULT_MAX_UPLOAD
    # orphaned blobs and temp files younger than this are left alone: a concurrent publish may be
    # between writing its blob and committing its row
    gc_grace_s: float = 3600.0

    @classmethod
    def for_folder(cls, folder: str | Path, **overrides) -> "RegistryConfig":
        """The folder's config: defaults, then `registry.toml` there, then non-None `overrides`."""
        folder = Path(folder).expanduser()
        values = _read_settings_file(folder / SETTINGS_FILE)
        values.update({k: v for k, v in overrides.items() if v is not None})
        if values.get("blob_dir") is not None:
            values["blob_dir"] = Path(values["blob_dir"])
        return cls(data_dir=folder, **values)

    @property
    def url(self) -> str:
        return self.database_url or f"sqlite:///{self.data_dir / DB_FILE}"

    @property
    def blobs(self) -> Path:
        return self.blob_dir or self.data_dir / BLOB_DIR

    @property
    def admin_token_file(self) -> Path:
        return self.data_dir / ADMIN_TOKEN_FILE


def _read_settings_file(path: Path) -> dict:
    if not path.is_file():
        return {}
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"{path}: not valid TOML: {error}") from None
    unknown = sorted(set(data) - set(FILE_KEYS))
    if unknown:
        raise ConfigError(f"{path}: unknown setting(s) {', '.join(unknown)}", hint=f"Known: {', '.join(FILE_KEYS)}.")
    return data

"""Where a registry keeps its data: one folder by default, or a database URL plus a blob folder.

Layout of a registry folder (the embedded registry and `agentpkg serve --data DIR` share it):

    DIR/registry.db        SQLite metadata (agents, versions, port facets, tokens)
    DIR/blobs/<sha256>     archives, content-addressed
    DIR/blobs/.*.tmp       blobs being written (collected by gc when stale)
    DIR/admin-token        the first admin token, mode 0600 (written by the first `serve`)
    DIR/registry.toml      optional settings of this registry, read by both ways in:
                           max_upload_bytes, gc_grace_s, upload_idle_timeout_s, upload_deadline_s,
                           certify_episodes, certify_cpu_s, certify_memory_mb, certify_wall_s,
                           certify_queue_per_token, certify_queue_max,
                           verify_processes, publish_queue, publish_wait_s, worker_healthcheck_s,
                           database_url, blob_dir
    DIR/registry-key       the registry's ed25519 signing key for certificates, 0600 (first start)

The settings are a strict pydantic model (`FileSettings`): right types (a string is not a number),
finite, within bounds, a database URL with a known scheme; every problem is listed in one
`ConfigError` naming the file (or the command line) and the key.

A team points several workers at one PostgreSQL URL (`database_url`) and one shared blob folder.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, StringConstraints, ValidationError, field_validator

from agentpkg.manifests.base import format_validation_error
from agentpkg.manifests.errors import ConfigError
from agentpkg.manifests.toml_safe import load_toml_file

DEFAULT_MAX_UPLOAD = 64 * 1024 * 1024
MIN_MAX_UPLOAD = 1024
MAX_MAX_UPLOAD = 4 * 1024**3
MAX_GC_GRACE_S = 30 * 24 * 3600.0
DEFAULT_UPLOAD_IDLE_S = 60.0
DEFAULT_UPLOAD_DEADLINE_S = 600.0
DEFAULT_CERTIFY_EPISODES = 50
DEFAULT_CERTIFY_CPU_S = 600.0
DEFAULT_CERTIFY_MEMORY_MB = 2048
DEFAULT_CERTIFY_WALL_S = 900.0
DEFAULT_CERTIFY_QUEUE_PER_TOKEN = 16
DEFAULT_CERTIFY_QUEUE_MAX = 1000
DEFAULT_VERIFY_PROCESSES = 2
DEFAULT_PUBLISH_QUEUE = 16
DEFAULT_PUBLISH_WAIT_S = 10.0
DEFAULT_WORKER_HEALTHCHECK_S = 30.0
DB_FILE = "registry.db"
BLOB_DIR = "blobs"
ADMIN_TOKEN_FILE = "admin-token"
REGISTRY_KEY_FILE = "registry-key"  # the ed25519 key certificates are signed with (PEM, 0600)
SETTINGS_FILE = "registry.toml"
# SQLAlchemy URLs of the databases the registry is written for, with an optional driver
DATABASE_URL_PATTERN = r"(sqlite|postgresql)(\+[a-z0-9_]+)?://[^\x00-\x1f\x7f]*"


class FileSettings(BaseModel):
    """The keys of `registry.toml` (and their command-line overrides), strictly typed and bounded."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)

    # the registry's one package-size limit: uploads over it are refused, and clients read it
    # (`GET /limits`) to refuse bigger publishes early and to install packages up to it
    max_upload_bytes: int = Field(DEFAULT_MAX_UPLOAD, ge=MIN_MAX_UPLOAD, le=MAX_MAX_UPLOAD,
                                  description="largest package accepted and served, 1 KiB to 4 GiB")
    # orphaned blobs and temp files younger than this are left alone: a concurrent publish may be
    # between writing its blob and committing its row
    gc_grace_s: float = Field(3600.0, ge=0, le=MAX_GC_GRACE_S, description="0 s to 30 days")
    # an upload that sends nothing for this long is cut off (a slow client holds a worker otherwise)
    upload_idle_timeout_s: float = Field(DEFAULT_UPLOAD_IDLE_S, gt=0, le=3600)
    # and one that drips a byte at a time is cut off when the whole upload takes longer than this
    upload_deadline_s: float = Field(DEFAULT_UPLOAD_DEADLINE_S, gt=0, le=86400)
    # behaviour certificates (docs/certificates.md): reach goals per certification, and the limits of
    # the worker process that runs a package's evaluation (CPU seconds, address space, wall clock)
    certify_episodes: int = Field(DEFAULT_CERTIFY_EPISODES, ge=1, le=10_000)
    certify_cpu_s: float = Field(DEFAULT_CERTIFY_CPU_S, gt=0, le=86400)
    certify_memory_mb: int = Field(DEFAULT_CERTIFY_MEMORY_MB, ge=256, le=65536)
    certify_wall_s: float = Field(DEFAULT_CERTIFY_WALL_S, gt=0, le=86400)
    # certification requests queued at once by one token, and in all (publish-queued jobs count in
    # all): past either, a request is answered 429 with Retry-After (registry_server.certify.request)
    certify_queue_per_token: int = Field(DEFAULT_CERTIFY_QUEUE_PER_TOKEN, ge=1, le=10_000)
    certify_queue_max: int = Field(DEFAULT_CERTIFY_QUEUE_MAX, ge=1, le=100_000)
    # saturation (docs/deploy.md): each worker verifies uploads in this many helper processes; at most
    # publish_queue publishes are in progress in a worker (each holds a temp file up to the package
    # limit) and none waits over publish_wait_s for a helper: past either it is answered 503 with
    # Retry-After, which clients honour and retry
    verify_processes: int = Field(DEFAULT_VERIFY_PROCESSES, ge=1, le=64)
    publish_queue: int = Field(DEFAULT_PUBLISH_QUEUE, ge=1, le=1024)
    publish_wait_s: float = Field(DEFAULT_PUBLISH_WAIT_S, gt=0, le=600)
    # `--workers N`: how long the supervisor waits for a worker's answer to its health ping before it
    # kills the worker as hung (with every request it holds)
    worker_healthcheck_s: float = Field(DEFAULT_WORKER_HEALTHCHECK_S, ge=1, le=3600)
    database_url: Annotated[str, StringConstraints(max_length=2048)] | None = None
    blob_dir: Annotated[str, StringConstraints(min_length=1, max_length=4096, pattern=r"^[^\x00]*$")] | None = None

    @field_validator("database_url")
    @classmethod
    def _known_scheme(cls, url: str | None) -> str | None:
        if url is not None and not re.fullmatch(DATABASE_URL_PATTERN, url):
            # the scheme only: the rest of a URL may hold a password
            scheme = url.partition(":")[0][:32]
            raise ValueError(f"'{scheme}:...' is not a database URL this registry knows; use sqlite:///PATH "
                             "or postgresql+psycopg://USER:PASSWORD@HOST/DB")
        return url


FILE_KEYS = tuple(FileSettings.model_fields)


@dataclass(frozen=True)
class RegistryConfig:
    data_dir: Path
    database_url: str | None = None
    blob_dir: Path | None = None
    max_upload_bytes: int = DEFAULT_MAX_UPLOAD
    gc_grace_s: float = 3600.0
    upload_idle_timeout_s: float = DEFAULT_UPLOAD_IDLE_S
    upload_deadline_s: float = DEFAULT_UPLOAD_DEADLINE_S
    certify_episodes: int = DEFAULT_CERTIFY_EPISODES
    certify_cpu_s: float = DEFAULT_CERTIFY_CPU_S
    certify_memory_mb: int = DEFAULT_CERTIFY_MEMORY_MB
    certify_wall_s: float = DEFAULT_CERTIFY_WALL_S
    certify_queue_per_token: int = DEFAULT_CERTIFY_QUEUE_PER_TOKEN
    certify_queue_max: int = DEFAULT_CERTIFY_QUEUE_MAX
    verify_processes: int = DEFAULT_VERIFY_PROCESSES
    publish_queue: int = DEFAULT_PUBLISH_QUEUE
    publish_wait_s: float = DEFAULT_PUBLISH_WAIT_S
    worker_healthcheck_s: float = DEFAULT_WORKER_HEALTHCHECK_S

    @classmethod
    def for_folder(cls, folder: str | Path, **overrides) -> "RegistryConfig":
        """The folder's config: defaults, then `registry.toml` there, then non-None `overrides`.

        A relative `blob_dir` in the file is relative to the folder; a `blob_dir` override is a
        path as given (the command line's `--blobs`).
        """
        folder = Path(folder).expanduser()
        values = _read_settings_file(folder / SETTINGS_FILE)
        if values.get("blob_dir") is not None:
            values["blob_dir"] = folder / values["blob_dir"]
        given = {k: str(v) if k == "blob_dir" else v for k, v in overrides.items() if v is not None}
        checked = _validate(given, "the registry settings given on the command line")
        values.update({k: v for k, v in checked.items() if k in given})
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

    @property
    def registry_key_file(self) -> Path:
        return self.data_dir / REGISTRY_KEY_FILE


def _validate(values: dict, source: str) -> dict:
    try:
        return FileSettings.model_validate(values).model_dump()
    except ValidationError as error:
        problems = [line.replace("Extra inputs are not permitted", "not a registry setting")
                    for line in format_validation_error(error, values)]
        raise ConfigError(f"{source}: invalid registry settings ({len(problems)} problem"
                          f"{'s' if len(problems) != 1 else ''}):", problems=problems,
                          hint=f"Known settings: {', '.join(FILE_KEYS)}; see docs/registry.md.") from None


def _read_settings_file(path: Path) -> dict:
    if not path.is_file():
        return {}
    data, _text = load_toml_file(path, "registry settings", ConfigError)
    checked = _validate(data, str(path))
    return {k: v for k, v in checked.items() if k in data}

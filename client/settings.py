"""Every environment variable agentpkg reads, read in this one place (a pydantic-settings model).

| variable                        | meaning                                                 | default          |
|---------------------------------|---------------------------------------------------------|------------------|
| `AGENTPKG_HOME`                 | where installed agents, the cache and credentials live  | `~/.agentpkg`    |
| `AGENTPKG_REGISTRY`             | a registry folder (embedded) or an `http(s)://` URL     | login's, else `$HOME/registry` |
| `AGENTPKG_TOKEN`                | the token used to publish / yank (overrides `login`)    | none             |
| `AGENTPKG_DEBUG`                | `1` shows tracebacks for user errors                    | off              |
| `AGENTPKG_OFFLINE`              | `1`: install from the store and the cache only          | off              |
| `AGENTPKG_MAX_ARCHIVE_BYTES`    | the client's ceiling on archives it downloads or reads, over any registry's own limit | 4 GiB |
| `AGENTPKG_READ_TIMEOUT_S`       | the longest wait for any byte from a registry           | 30               |
| `AGENTPKG_DOWNLOAD_DEADLINE_S`  | the longest one answer or download may take in all      | 600              |
| `AGENTPKG_RETRY_ATTEMPTS`       | tries in all for a request the registry answers 503 (busy) or drops; `1`: no retries | 5 |
| `AGENTPKG_RETRY_TOTAL_S`        | no retry begins later than this after the first try     | 60               |
| `AGENTPKG_SIGNING_KEY`          | the private key `publish --sign` signs with (PEM, 0600) | `$HOME/keys/signing.key` |
| `AGENTPKG_TRUSTED_KEYS`         | the trust file: which keys may sign which names         | `$HOME/trusted-keys.toml` |
| `AGENTPKG_REQUIRE_SIGNED`       | `1`: install and the runtime refuse unsigned agents     | off              |
| `AGENTPKG_ROBOTS`               | a folder of robot descriptions (`<name>/robot.toml`), searched after the shipped ones | none (then `$HOME/robots`) |

A value that does not parse (`AGENTPKG_OFFLINE=maybe`) is a `ConfigError` naming the variable.
`get_settings()` reads the environment at call time (not at import), so tests and subprocesses
can change it; `get_settings(registry=...)` is how `--registry` wins over the environment.
"""
from __future__ import annotations

from pathlib import Path

from pydantic import Field, ValidationError, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from agentpkg.client.credentials import default_registry
from agentpkg.client.retry import DEFAULT_ATTEMPTS, DEFAULT_TOTAL_S, RetryPolicy
from agentpkg.manifests.errors import ConfigError

ENV_PREFIX = "AGENTPKG_"
# a registry answer above this is refused whatever its Content-Length says: a stalled or
# malicious registry cannot hold the client forever or fill its memory
CEILING_ARCHIVE_BYTES = 4 * 1024**3


def _is_url(text: str) -> bool:
    return text.startswith(("http://", "https://"))


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix=ENV_PREFIX, env_ignore_empty=True, extra="ignore",
                                      frozen=True)

    home: Path = Field(default_factory=lambda: Path.home() / ".agentpkg")
    registry: str = ""  # empty: `login`'s default registry, else `<home>/registry` (see get_settings)
    token: str | None = None
    debug: bool = False
    offline: bool = False
    # the registry's package limit governs installs; this ceiling holds whatever a registry announces
    max_archive_bytes: int = Field(CEILING_ARCHIVE_BYTES, ge=1024, le=CEILING_ARCHIVE_BYTES)
    read_timeout_s: float = Field(30.0, gt=0, le=3600)
    download_deadline_s: float = Field(600.0, gt=0, le=24 * 3600)
    # GET, HEAD and publish are sent again when a registry is busy (503) or drops them (client.retry)
    retry_attempts: int = Field(DEFAULT_ATTEMPTS, ge=1, le=100)
    retry_total_s: float = Field(DEFAULT_TOTAL_S, ge=0, le=24 * 3600)
    signing_key: Path | None = None  # None: <home>/keys/signing.key (see signing_key_file)
    trusted_keys: Path | None = None  # None: <home>/trusted-keys.toml (see trusted_keys_file)
    require_signed: bool = False
    robots: Path | None = None  # robot descriptions by name, before <home>/robots (runtime.robots.models)

    @field_validator("home")
    @classmethod
    def _expand_home(cls, value: Path) -> Path:
        return Path(value).expanduser()

    @field_validator("registry")
    @classmethod
    def _expand_registry(cls, value: str) -> str:
        value = value.strip()
        return value if not value or _is_url(value) else str(Path(value).expanduser())

    @property
    def registry_is_remote(self) -> bool:
        return _is_url(self.registry)

    @property
    def store_dir(self) -> Path:
        """Installed agents: `<home>/agents/<name>/<version>/`."""
        return self.home / "agents"

    @property
    def cache_dir(self) -> Path:
        """Downloaded archives by sha256: `<home>/cache/<sha256>` (+ `<sha256>.json`: what it is)."""
        return self.home / "cache"

    @property
    def retry(self) -> RetryPolicy:
        return RetryPolicy(attempts=self.retry_attempts, total_s=self.retry_total_s)

    @property
    def credentials_file(self) -> Path:
        return self.home / "credentials.json"

    @property
    def signing_key_file(self) -> Path:
        """The publisher's private key (`agentpkg key generate`), 0600."""
        return Path(self.signing_key).expanduser() if self.signing_key else self.home / "keys" / "signing.key"

    @property
    def trusted_keys_file(self) -> Path:
        """Which public keys are trusted to sign which names (`agentpkg key trust`)."""
        return Path(self.trusted_keys).expanduser() if self.trusted_keys else self.home / "trusted-keys.toml"


def _config_error(error: ValidationError) -> ConfigError:
    problems = []
    for item in error.errors():
        field = str(item["loc"][0]) if item["loc"] else "?"
        variable = ENV_PREFIX + field.upper()
        problems.append(f"{variable}={item.get('input')!r}: {item['msg']}")
    return ConfigError("agentpkg's settings are not valid: " + "; ".join(problems),
                       hint="Fix or unset the variable (see the Settings table in README.md); "
                            "switches take 1/0, true/false, yes/no.")


def get_settings(registry: str | None = None) -> Settings:
    """The settings from the environment now; `registry` (from `--registry`) wins over it.

    Registry order: `--registry`, `AGENTPKG_REGISTRY`, the default `agentpkg login URL` saved,
    `$AGENTPKG_HOME/registry`.
    """
    try:
        settings = Settings(registry=registry) if registry else Settings()
    except ValidationError as error:
        raise _config_error(error) from None
    if settings.registry:
        return settings
    chosen = default_registry(settings) or str(settings.home / "registry")
    return settings.model_copy(update={"registry": chosen})


class _DebugOnly(BaseSettings):
    model_config = SettingsConfigDict(env_prefix=ENV_PREFIX, env_ignore_empty=True, extra="ignore")

    debug: bool = False


def debug_enabled() -> bool:
    """`AGENTPKG_DEBUG`, for the error handler: never raises, even when other settings are bad."""
    try:
        return _DebugOnly().debug
    except ValidationError:
        return False

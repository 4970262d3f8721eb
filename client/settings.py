"""Every environment variable agentpkg reads, read in this one place (`Settings`).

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
The fields are read by small parsers of the standard library (switches take 1/0, true/false,
yes/no, on/off; numbers are finite and bounded), not by a settings library: every command and
every `agentpkg.load` reads them first, and start-up should cost nothing (`bench/bench_cold_start.py`).
`get_settings()` reads the environment at call time (not at import), so tests and subprocesses
can change it; `get_settings(registry=...)` is how `--registry` wins over the environment.
"""
from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from agentpkg.client.retry import DEFAULT_ATTEMPTS, DEFAULT_TOTAL_S, RetryPolicy
from agentpkg.manifests.errors import ConfigError

ENV_PREFIX = "AGENTPKG_"
# a registry answer above this is refused whatever its Content-Length says: a stalled or
# malicious registry cannot hold the client forever or fill its memory
CEILING_ARCHIVE_BYTES = 4 * 1024**3
_TRUE = ("1", "true", "t", "yes", "y", "on")
_FALSE = ("0", "false", "f", "no", "n", "off")


def _is_url(text: str) -> bool:
    return text.startswith(("http://", "https://"))


def _switch(value: Any) -> bool:
    if isinstance(value, bool):
        return value
    text = str(value).strip().lower()
    if text in _TRUE or text in _FALSE:
        return text in _TRUE
    raise ValueError("Input should be a valid boolean, unable to interpret input")


def _bounded(kind: type, low: float, high: float, low_open: bool = False) -> Callable[[Any], Any]:
    """A parser of an int or a finite float within [low, high] ((low, high] with `low_open`)."""
    def parse(value: Any) -> Any:
        try:
            number = kind(value) if not isinstance(value, bool) else None
        except (TypeError, ValueError):
            number = None
        if number is None or (kind is int and isinstance(value, float) and value != number):
            what = "integer, unable to parse string as an integer" if kind is int else \
                "number, unable to parse string as a number"
            raise ValueError(f"Input should be a valid {what}") from None
        if not math.isfinite(number):
            raise ValueError("Input should be a finite number")
        if (number <= low) if low_open else (number < low):
            raise ValueError(f"Input should be greater than {'' if low_open else 'or equal to '}{low:g}")
        if number > high:
            raise ValueError(f"Input should be less than or equal to {high:g}")
        return number
    return parse


def _home(value: Any) -> Path:
    return Path(value).expanduser()


def _registry(value: Any) -> str:
    text = str(value).strip()
    return text if not text or _is_url(text) else str(Path(text).expanduser())


def _path(value: Any) -> Path:
    return Path(value)


# each field: its parser, from a value given or from the environment variable AGENTPKG_<FIELD>
_PARSERS: dict[str, Callable[[Any], Any]] = {
    "home": _home,
    "registry": _registry,
    "token": str,
    "debug": _switch,
    "offline": _switch,
    "max_archive_bytes": _bounded(int, 1024, CEILING_ARCHIVE_BYTES),
    "read_timeout_s": _bounded(float, 0, 3600, low_open=True),
    "download_deadline_s": _bounded(float, 0, 24 * 3600, low_open=True),
    "retry_attempts": _bounded(int, 1, 100),
    "retry_total_s": _bounded(float, 0, 24 * 3600),
    "signing_key": _path,
    "trusted_keys": _path,
    "require_signed": _switch,
    "robots": _path,
}


@dataclasses.dataclass(frozen=True, init=False)
class Settings:
    """The settings: each field given here, else from its environment variable, else its default."""

    home: Path
    registry: str  # empty: `login`'s default registry, else `<home>/registry` (see get_settings)
    token: str | None
    debug: bool
    offline: bool
    # the registry's package limit governs installs; this ceiling holds whatever a registry announces
    max_archive_bytes: int
    read_timeout_s: float
    download_deadline_s: float
    # GET, HEAD and publish are sent again when a registry is busy (503) or drops them (client.retry)
    retry_attempts: int
    retry_total_s: float
    signing_key: Path | None  # None: <home>/keys/signing.key (see signing_key_file)
    trusted_keys: Path | None  # None: <home>/trusted-keys.toml (see trusted_keys_file)
    require_signed: bool
    robots: Path | None  # robot descriptions by name, before <home>/robots (runtime.robots.models)

    def __init__(self, **given: Any):
        unknown = sorted(set(given) - set(_PARSERS))
        if unknown:
            raise TypeError(f"Settings has no field {unknown[0]!r}")
        defaults: dict[str, Any] = {
            "home": Path.home() / ".agentpkg", "registry": "", "token": None, "debug": False, "offline": False,
            "max_archive_bytes": CEILING_ARCHIVE_BYTES, "read_timeout_s": 30.0, "download_deadline_s": 600.0,
            "retry_attempts": DEFAULT_ATTEMPTS, "retry_total_s": DEFAULT_TOTAL_S, "signing_key": None,
            "trusted_keys": None, "require_signed": False, "robots": None}
        problems = []
        for name, parse in _PARSERS.items():
            variable = ENV_PREFIX + name.upper()
            raw = given[name] if name in given else os.environ.get(variable) or None  # empty: unset
            try:
                value = defaults[name] if raw is None else parse(raw)
            except ValueError as error:
                problems.append(f"{variable}={raw!r}: {error}")
                continue
            object.__setattr__(self, name, value)
        if problems:
            raise ConfigError("agentpkg's settings are not valid: " + "; ".join(problems),
                              hint="Fix or unset the variable (see the Settings table in README.md); "
                                   "switches take 1/0, true/false, yes/no.")

    def replaced(self, **changes: Any) -> Settings:
        """A copy with `changes`; every other field as it is here."""
        return Settings(**{**{f.name: getattr(self, f.name) for f in dataclasses.fields(self)}, **changes})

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


def get_settings(registry: str | None = None) -> Settings:
    """The settings from the environment now; `registry` (from `--registry`) wins over it.

    Registry order: `--registry`, `AGENTPKG_REGISTRY`, the default `agentpkg login URL` saved,
    `$AGENTPKG_HOME/registry`.
    """
    settings = Settings(registry=registry) if registry else Settings()
    if settings.registry:
        return settings
    from agentpkg.client.credentials import default_registry  # reads the credentials file (pydantic)

    chosen = default_registry(settings) or str(settings.home / "registry")
    return settings.replaced(registry=chosen)


def debug_enabled() -> bool:
    """`AGENTPKG_DEBUG`, for the error handler: never raises, even when other settings are bad."""
    try:
        return _switch(os.environ.get(ENV_PREFIX + "DEBUG") or "0")
    except ValueError:
        return False

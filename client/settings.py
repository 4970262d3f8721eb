"""Every environment variable agentpkg reads, read in this one place.

| variable            | meaning                                                    | default          |
|---------------------|------------------------------------------------------------|------------------|
| `AGENTPKG_HOME`     | where installed agents, the cache and credentials live      | `~/.agentpkg`    |
| `AGENTPKG_REGISTRY` | a registry folder (embedded) or an `http(s)://` URL         | `$HOME/registry` |
| `AGENTPKG_TOKEN`    | the token used to publish / yank (overrides `login`)        | none             |
| `AGENTPKG_DEBUG`    | `1` shows tracebacks for user errors                        | off              |
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Settings:
    home: Path
    registry: str
    token: str | None
    debug: bool

    @property
    def registry_is_remote(self) -> bool:
        return self.registry.startswith(("http://", "https://"))

    @property
    def store_dir(self) -> Path:
        """Installed agents: `<home>/agents/<name>/<version>/`."""
        return self.home / "agents"

    @property
    def cache_dir(self) -> Path:
        """Downloaded archives by sha256: `<home>/cache/<sha256>`."""
        return self.home / "cache"

    @property
    def credentials_file(self) -> Path:
        return self.home / "credentials.json"


def get_settings() -> Settings:
    """Reads the environment now (not at import), so tests and subprocesses can change it."""
    home = Path(os.environ.get("AGENTPKG_HOME") or Path.home() / ".agentpkg").expanduser()
    registry = os.environ.get("AGENTPKG_REGISTRY") or str(home / "registry")
    if not registry.startswith(("http://", "https://")):
        registry = str(Path(registry).expanduser())
    return Settings(
        home=home,
        registry=registry,
        token=os.environ.get("AGENTPKG_TOKEN") or None,
        debug=os.environ.get("AGENTPKG_DEBUG", "") not in ("", "0", "false", "no"),
    )

"""The local agent store: installed agents in `settings.store_dir/<name>/<version>/`.

Each installed folder holds the package's files and `.agentpkg-installed.json` (name, version,
archive sha256, when), written in the same atomic rename as the files, so a folder with a marker
is always a complete install. The runtime finds agents here:

    from client.store import installed_path, list_installed
    installed_path("low_reach_ur5e", "1.2.0")   # Path or None
    list_installed()                             # [InstalledAgent(name, version, sha256, path), ...]
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import semantic_version

from client.package import extract_files
from client.settings import Settings, get_settings
from manifests.semver import Requirement

MARKER = ".agentpkg-installed.json"


@dataclass(frozen=True)
class InstalledAgent:
    name: str
    version: str
    sha256: str
    path: Path

    def to_dict(self) -> dict:
        return {"name": self.name, "version": self.version, "sha256": self.sha256, "path": str(self.path)}


def _read(folder: Path) -> InstalledAgent | None:
    try:
        data = json.loads((folder / MARKER).read_text())
        return InstalledAgent(data["name"], data["version"], data["sha256"], folder)
    except (OSError, ValueError, KeyError):
        return None


def installed(name: str, version: str, settings: Settings | None = None) -> InstalledAgent | None:
    settings = settings or get_settings()
    return _read(settings.store_dir / name / version)


def installed_path(name: str, version: str, settings: Settings | None = None) -> Path | None:
    """The folder of an installed agent, or None when that version is not installed."""
    found = installed(name, version, settings)
    return found.path if found else None


def list_installed(settings: Settings | None = None) -> list[InstalledAgent]:
    """Every complete install, sorted by name then version."""
    settings = settings or get_settings()
    if not settings.store_dir.is_dir():
        return []
    found = [agent for folder in settings.store_dir.glob("*/*") if (agent := _read(folder))]
    return sorted(found, key=lambda a: (a.name, semantic_version.Version(a.version)))


def best_installed(requirement: Requirement, settings: Settings | None = None) -> InstalledAgent | None:
    """The highest installed version matching `requirement` (for working offline)."""
    versions = {a.version: a for a in list_installed(settings) if a.name == requirement.name}
    best = requirement.best(list(versions))
    return versions[best] if best else None


def install_files(name: str, version: str, sha256: str, files: dict[str, bytes],
                  settings: Settings | None = None) -> InstalledAgent:
    settings = settings or get_settings()
    marker = {"name": name, "version": version, "sha256": sha256,
              "installed_at": datetime.now(timezone.utc).isoformat(timespec="seconds")}
    target = settings.store_dir / name / version
    extract_files({**files, MARKER: json.dumps(marker, indent=2).encode()}, target)
    return InstalledAgent(name, version, sha256, target)
